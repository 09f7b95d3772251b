"""Dataset generation: many captures, resumable, parallel on this machine (process pool) or a Ray cluster.

``python -m simcapture.dataset generate CONFIG`` | ``status OUT`` | ``verify OUT`` | ``reproduce OUT SAMPLE_ID``.

Layout (docs/ARCHITECTURE.md "Dataset layout")::

    OUT/config.toml          copy of the job's config        OUT/job.json      content + plan hashes
    OUT/manifest.jsonl       one record per line, last record of a sample_id wins
    OUT/samples/<sample_id>/ capture_raw.exr, capture_rgb.exr, gt_rgb.exr, capture.png, gt.png, capture.json
    OUT/summary.json         the last run's summary

Modules: :mod:`.config` (TOML -> dataclasses), :mod:`.sources` (discovery, checked decoding),
:mod:`.plan` (samples, splits, seeded variations), :mod:`.renderers` (registry: trace, fast,
analytic), :mod:`.worker` (one sample), :mod:`.executors` (serial, pool, Ray: :mod:`.ray_executor`), :mod:`.manifest`,
:mod:`.job` (driver), :mod:`.inspection` (status, verify, reproduce).
"""

from .config import ConfigError, DatasetConfig, config_from_dict, load_config
from .inspection import VerifyReport, reproduce, status, verify
from .job import JobError, JobSummary, generate
from .manifest import comparable_record, latest_records, read_manifest
from .plan import SPLITS, assign_splits, plan_samples
from .sources import SourceError, discover_sources, load_source

__all__ = ["ConfigError", "DatasetConfig", "config_from_dict", "load_config", "VerifyReport", "reproduce", "status",
           "verify", "JobError", "JobSummary", "generate", "comparable_record", "latest_records", "read_manifest",
           "SPLITS", "assign_splits", "plan_samples", "SourceError", "discover_sources", "load_source"]
