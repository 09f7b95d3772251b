"""The dataset job's driver: plan, resume, dispatch, commit, report.

Safety rules (what makes ``kill -9`` at any moment harmless):

1. A sample is rendered into ``OUT/samples/.tmp-<id>-<random>/``; nothing under that name ever counts.
2. The driver fsyncs the files, renames the folder to ``OUT/samples/<id>`` (atomic), fsyncs the
   parent folder, and only then appends the sample's manifest record (fsynced).
3. On (re)start, leftover ``.tmp-*`` folders are deleted; a sample counts as finished only when its
   last record says ``done`` and its files exist with the recorded sizes (or says ``failed``; those
   are redone with ``--retry-failed``). A folder without a ``done`` record is rendered again.
4. The job is tied to its content: ``OUT/job.json`` stores the config's content hash and the plan's
   hash; a rerun with another config or a changed source set is refused (new samples go to a new OUT).

Output errors (disk full, permission denied, read-only) stop the job with a clear message (exit 3)
and leave the manifest consistent; a bad source or a failing render records a failed sample and
the job goes on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import hashlib
import json
import os
import shutil
import sys
import time
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path

from simcapture import io

from .config import ConfigError, DatasetConfig, content_dict, content_sha256, load_config
from .executors import WorkerCrashed, check_run_options, default_workers, run_tasks
from .ray_executor import WorkerEnvironmentError
from .manifest import (MANIFEST_NAME, SCHEMA_VERSION, Manifest, files_have_recorded_sizes, latest_records, mean_of,
                       read_manifest)
from .plan import SampleSpec, plan_samples
from .sources import discover_sources
from .worker import TMP_PREFIX, FatalOutputError, RendererSetupError, fatal_output_error, data_digest, is_fatal_output_error

__all__ = ["JobError", "JobSummary", "resolve_config", "prepare_output", "generate", "sample_finished",
           "disk_usage_bytes", "spec_task"]


class JobError(RuntimeError):
    """The job cannot start or continue (config mismatch with OUT, changed sources, output errors)."""


@dataclass
class JobSummary:
    """What a :func:`generate` run did, and the dataset's state after it."""

    out: str
    planned: int = 0
    done: int = 0                 # dataset totals after the run
    failed: int = 0
    pending: int = 0
    run_done: int = 0             # this run
    run_failed: int = 0
    skipped: int = 0              # already finished before this run
    retried: int = 0              # resubmissions of samples whose worker or node was lost (Ray)
    wall_s: float = 0.0
    sample_s: float = 0.0         # sum of per-sample worker times (this run)
    render_s: float = 0.0         # sum of time inside renderer.capture (this run)
    load_s: float = 0.0           # sum of renderer creation (scene load) times (this run)
    commit_s: float = 0.0         # driver: fsync, rename, manifest append (this run)
    mean_mc_rel_error: float | None = None
    mean_total_rel_error: float | None = None
    disk_bytes: int = 0
    workers: int = 0
    executor: str = ""
    fatal: str | None = None
    failures: list = field(default_factory=list)   # (sample_id, reason) of this run
    psf: list = field(default_factory=list)        # PSF maps written or reused (simcapture.dataset.psf_export)
    psf_error: str | None = None                   # why a PSF map could not be made (the samples go on)

    @property
    def samples_per_hour(self) -> float:
        n = self.run_done + self.run_failed
        return 3600.0 * n / self.wall_s if self.wall_s > 0 else 0.0

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["samples_per_hour"] = self.samples_per_hour
        return d

    def format(self) -> str:
        err = "n/a" if self.mean_mc_rel_error is None else f"{100 * self.mean_mc_rel_error:.2f} %"
        if self.mean_total_rel_error is not None:
            err += f" (total with every estimated bias: {100 * self.mean_total_rel_error:.2f} %)"
        lines = [
            f"dataset {self.out}: {self.done} done, {self.failed} failed, {self.pending} pending of {self.planned} planned",
            f"this run: {self.run_done} done, {self.run_failed} failed, {self.skipped} already finished; "
            f"{self.wall_s:.1f} s wall ({self.samples_per_hour:.0f} samples/h, "
            f"{self.workers or 'one per cluster CPU,'} {self.executor} worker(s))",
            f"mean MC relative error (done samples): {err}; disk used by samples: {self.disk_bytes / 2**20:.1f} MiB",
        ]
        if self.retried:
            lines.append(f"lost workers: {self.retried} sample run(s) resubmitted (manifest: attempts, retries)")
        for sid, reason in self.failures[:10]:
            lines.append(f"  failed {sid}: {reason}")
        if len(self.failures) > 10:
            lines.append(f"  ... and {len(self.failures) - 10} more failures (see the manifest)")
        for p in self.psf:
            if p.get("folder"):
                rec = p.get("record") or {}
                lines.append(f"psf map {p['folder']} ({'reused' if p.get('reused') else 'written'}): captured energy "
                             f">= {rec.get('captured_energy_min', float('nan')):.4f} in {rec.get('half_px', 0) * 2 + 1} px kernels")
            else:
                lines.append(f"psf map skipped: {p.get('skipped')}")
        if self.psf_error:
            lines.append(f"psf map FAILED: {self.psf_error}")
        if self.fatal:
            lines.append(f"STOPPED: {self.fatal}")
        return "\n".join(lines)


def _utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")


def _sha256_file(path: Path) -> str | None:
    try:
        return io.sha256_file(path)
    except OSError:
        return None


def resolve_config(cfg: DatasetConfig, base: str | Path = ".") -> DatasetConfig:
    """Make the config's relative paths (scenes, source entries) absolute against ``base``."""
    base = Path(base).resolve()

    def absolute(p: str) -> str:
        q = Path(p).expanduser()
        return str(q if q.is_absolute() else base / q)

    images = tuple(e if e == "skimage" else absolute(e) for e in cfg.sources.images)
    scenes = tuple(absolute(s) for s in cfg.render.scenes)
    return dataclasses.replace(cfg, sources=dataclasses.replace(cfg.sources, images=images),
                               render=dataclasses.replace(cfg.render, scenes=scenes))


def spec_task(spec: SampleSpec, staging: Path) -> dict:
    return {"sample_id": spec.sample_id, "index": spec.index, "split": spec.split, "source": spec.source,
            "params": spec.params, "seed": spec.seed, "staging": str(staging)}


def _plan_digest(specs: list[SampleSpec]) -> str:
    h = hashlib.sha256()
    for s in specs:
        h.update(json.dumps([s.sample_id, s.split, s.source, s.params, s.seed], sort_keys=True).encode())
    return h.hexdigest()


def _plan(cfg: DatasetConfig) -> list[SampleSpec]:
    if cfg.render.method in ("trace", "fast"):
        for scene in cfg.render.scenes:
            if not Path(scene).is_file():
                raise ConfigError(f"render.scenes: scene file {scene!r} does not exist")
    sources = discover_sources(cfg.sources.images)
    scene_hashes = {s: _sha256_file(Path(s)) for s in cfg.render.scenes}
    return plan_samples(cfg, sources, scene_hashes)


def prepare_output(cfg: DatasetConfig, out: Path, config_text: str | None, specs: list[SampleSpec]) -> dict:
    """Create or re-open OUT; refuse a different config or plan. Returns the ``job.json`` content."""
    try:
        io.ensure_writable_dir(out / "samples")
    except OSError as exc:
        raise FatalOutputError(getattr(exc, "errno", None), str(exc)) from None
    job_file = out / "job.json"
    info = {"config_sha256": content_sha256(cfg), "plan_sha256": _plan_digest(specs), "samples": len(specs),
            "content": content_dict(cfg), "schema": SCHEMA_VERSION}
    if job_file.exists():
        old = io.read_json(job_file)
        if old.get("config_sha256") != info["config_sha256"]:
            diff = sorted(f"{t}.{k}" for t in info["content"] for k in info["content"][t]
                          if old.get("content", {}).get(t, {}).get(k) != info["content"][t][k])
            raise JobError(f"{out} was generated with a different configuration (differs in: {', '.join(diff) or '?'}); "
                           "use a new output folder, or rerun with the original config (a copy is OUT/config.toml)")
        if old.get("plan_sha256") != info["plan_sha256"]:
            raise JobError(f"{out}: the source images or scene files changed since the dataset was started "
                           f"({old.get('samples')} samples planned then, {len(specs)} now, or changed files); "
                           "use a new output folder")
        return old
    try:
        if config_text is not None:
            with io.atomic_path(out / "config.toml") as tmp:
                tmp.write_text(config_text)
        io.write_json(job_file, dict(info, created_utc=_utc_now()))
    except OSError as exc:
        raise fatal_output_error(exc, f"cannot write into {out}") from None
    return info


def sample_finished(rec: dict | None, samples_dir: Path, retry_failed: bool = False) -> bool:
    """Whether a sample's last record makes it finished (see the module docstring, rule 3)."""
    if rec is None:
        return False
    if rec.get("status") == "failed":
        return not retry_failed
    if rec.get("status") != "done":
        return False
    folder = samples_dir / rec["sample_id"]
    return files_have_recorded_sizes(folder, rec.get("files", {}))


def disk_usage_bytes(folder: Path) -> int:
    total = 0
    for root, _, files in os.walk(folder):
        for name in files:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(root, name)).st_size
    return total


def _clean_tmp(samples_dir: Path) -> int:
    n = 0
    for p in samples_dir.glob(f"{TMP_PREFIX}*"):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        n += 1
    return n


def _commit_files(result: dict, samples_dir: Path) -> None:
    """Put a done sample's files under ``samples/<id>`` atomically (rule 2)."""
    sid = result["sample_id"]
    tmp = Path(result["tmp_dir"])
    for name in result["files"]:
        with open(tmp / name, "rb") as fh:
            os.fsync(fh.fileno())
    io.fsync_dir(tmp)
    final = samples_dir / sid
    if final.exists():
        shutil.rmtree(final)   # a folder without a done record: a previous, unrecorded attempt
    os.rename(tmp, final)
    io.fsync_dir(samples_dir)


def _record(spec: SampleSpec, result: dict, config_sha: str) -> dict:
    params = dict(spec.params, crop=dict(spec.params["crop"], px=result.get("crop_px")))
    files = result.get("files") or {}
    done = result["status"] == "done"
    return {
        "schema": SCHEMA_VERSION, "sample_id": spec.sample_id, "index": spec.index, "split": spec.split,
        "status": result["status"], "error": result.get("error"), "source": spec.source, "params": params,
        "seed": spec.seed, "files": files if done else {}, "data_sha256": data_digest(files) if done else None,
        "mc_rel_error": result.get("mc_rel_error"), "total_rel_error": result.get("total_rel_error"),
        "time_s": result.get("time_s"),
        "render_time_s": result.get("render_time_s"), "load_time_s": result.get("load_time_s"),
        "worker": result.get("worker"), "finished_utc": _utc_now(), "config_sha256": config_sha,
        "attempts": result.get("attempts", 1), **({"retries": result["retries"]} if result.get("retries") else {}),
    }


def _dataset_state(specs: list[SampleSpec], latest: dict, samples_dir: Path, summary: JobSummary) -> None:
    ids = {s.sample_id for s in specs}
    recs = [latest[i] for i in ids if i in latest]
    done = [r for r in recs if r.get("status") == "done" and sample_finished(r, samples_dir)]
    summary.planned = len(specs)
    summary.done = len(done)
    summary.failed = sum(r.get("status") == "failed" for r in recs)
    summary.pending = summary.planned - summary.done - summary.failed
    summary.mean_mc_rel_error = mean_of(done, "mc_rel_error")
    summary.mean_total_rel_error = mean_of(done, "total_rel_error")
    summary.disk_bytes = disk_usage_bytes(samples_dir)


def generate(config: str | Path | DatasetConfig, *, out: str | Path | None = None, workers: int | None = None,
             executor: str = "pool", address: str | None = None, retry_failed: bool = False,
             limit: int | None = None, progress: bool = True, base: str | Path = ".",
             threads: int | None = None, ray_options: dict | None = None) -> JobSummary:
    """Run (or resume) a dataset job. Returns the :class:`JobSummary`; ``summary.fatal`` is set when an
    output error stopped it (the manifest is consistent and a rerun resumes).

    Parameters
    ----------
    config
        A TOML config path or a :class:`DatasetConfig`.
    out
        Output folder (default: the config's ``job.output``).
    workers, executor, address
        How to run: ``executor="pool"`` (local processes; ``workers=1`` runs in this process) or
        ``"ray"`` (``address`` of the cluster; ``None``/``"local"`` starts a local Ray).
    retry_failed
        Render samples whose last record is ``failed`` again.
    limit
        Render at most this many of the unfinished samples (in plan order).
    threads
        Render threads per worker (see :func:`simcapture.dataset.executors.run_tasks`).
    ray_options
        Ray only: ``retries`` (resubmissions of a sample whose worker or node is lost, default 3),
        ``runtime_env`` (for nodes without the package), ``stall_s`` (watchdog report after this
        many seconds without progress, default 300), ``stall_abort_s`` (stop then; default never);
        see :mod:`simcapture.dataset.ray_executor`.
    """
    t0 = time.perf_counter()
    check_run_options(executor, workers, threads)  # before anything is written (OUT, its PSF map)
    config_text = None
    if isinstance(config, DatasetConfig):
        cfg = config.validate()
    else:
        config_text = Path(config).read_text() if Path(config).is_file() else None
        cfg = load_config(config)
    cfg = resolve_config(cfg, base)
    out = Path(out if out is not None else cfg.job.output)
    out = (out if out.is_absolute() else Path(base) / out).resolve()
    specs = _plan(cfg)
    info = prepare_output(cfg, out, config_text, specs)
    with _exclusive(out), _psf_map_cache(out):
        return _run(cfg, out, info, specs, workers=workers, executor=executor, address=address,
                    retry_failed=retry_failed, limit=limit, progress=progress, t0=t0, threads=threads,
                    ray_options=ray_options)


@contextlib.contextmanager
def _psf_map_cache(out: Path):
    """The fast path's PSF-map cache of the job (``psf_cache=auto``) is ``OUT/psf/maps`` unless the user set
    ``$SIMCAPTURE_PSF_CACHE``: workers started by the job inherit it, a resumed job reuses its maps."""
    from simcapture.psf.cache import ENV_VAR

    if os.environ.get(ENV_VAR):
        yield
        return
    os.environ[ENV_VAR] = str(out / "psf" / "maps")
    try:
        yield
    finally:
        os.environ.pop(ENV_VAR, None)


@contextlib.contextmanager
def _exclusive(out: Path):
    """One job per OUT at a time (an advisory ``flock`` on ``OUT/.lock``, released if the job dies)."""
    import fcntl

    fh = open(out / ".lock", "a")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise JobError(f"another dataset job is running on {out}") from None
    try:
        yield
    finally:
        fh.close()


def _run(cfg, out, info, specs, *, workers, executor, address, retry_failed, limit, progress, t0,
         threads=None, ray_options=None) -> JobSummary:
    samples_dir = out / "samples"
    _clean_tmp(samples_dir)
    records, _ = read_manifest(out / MANIFEST_NAME)
    latest = latest_records(records)
    todo = [s for s in specs if not sample_finished(latest.get(s.sample_id), samples_dir, retry_failed)]
    serial = executor == "pool" and workers == 1
    summary = JobSummary(out=str(out), skipped=len(specs) - len(todo), executor="serial" if serial else executor)
    if cfg.render.psf and cfg.render.method in ("trace", "fast"):
        # once per lens/scene configuration, in the driver (seeded): the same bytes for any executor
        from .psf_export import export_psf_maps

        try:
            summary.psf = export_psf_maps(out, specs)
        except OSError as exc:
            if is_fatal_output_error(exc):
                summary.fatal = str(fatal_output_error(exc, f"cannot write the PSF map into {out}"))
                summary.wall_s = time.perf_counter() - t0
                _dataset_state(specs, latest, samples_dir, summary)
                return summary
            summary.psf_error = f"{type(exc).__name__}: {exc}"
        except Exception as exc:      # a lens the map cannot be traced for: report it, render the samples
            summary.psf_error = f"{type(exc).__name__}: {exc}"
    if limit is not None:
        todo = todo[:max(0, limit)]
    by_id = {s.sample_id: s for s in todo}
    summary.workers = workers or (default_workers() if executor == "pool" else 0)   # 0: Ray, one task at a time per cluster CPU

    from tqdm import tqdm

    bar = tqdm(total=len(todo), unit="sample", desc="dataset", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    try:
        manifest = Manifest(out / MANIFEST_NAME)
    except OSError as exc:
        raise fatal_output_error(exc, f"cannot open {out / MANIFEST_NAME}") from None
    live = {"done": 0, "failed": 0}

    def on_progress(counts: dict) -> None:   # Ray: what the cluster is doing
        summary.retried = counts["retried"]
        bar.set_postfix(**live, running=counts["running"], pending=counts["pending"] + counts["queued"],
                        **({"retried": counts["retried"]} if counts["retried"] else {}), refresh=False)
        bar.refresh()

    def notify(msg: str) -> None:
        tqdm.write(msg, file=sys.stderr)

    ray_options = dict({"notify": notify, "on_progress": on_progress}, **(ray_options or {}))
    results = run_tasks([spec_task(s, samples_dir) for s in todo], executor=executor, workers=workers, address=address,
                        threads=threads, ray_options=ray_options if executor == "ray" else None)
    try:
        with manifest, closing(results):
            for result in results:
                spec = by_id[result["sample_id"]]
                tc = time.perf_counter()
                if result["status"] == "done":
                    try:
                        _commit_files(result, samples_dir)
                    except OSError as exc:
                        if is_fatal_output_error(exc):
                            raise fatal_output_error(exc, f"storing sample {spec.sample_id} failed") from None
                        raise
                elif result.get("tmp_dir"):
                    shutil.rmtree(result["tmp_dir"], ignore_errors=True)
                rec = _record(spec, result, info["config_sha256"])
                try:
                    manifest.append(rec)
                except OSError as exc:
                    raise fatal_output_error(exc, f"appending to {out / MANIFEST_NAME} failed") from None
                latest[spec.sample_id] = rec
                summary.commit_s += time.perf_counter() - tc
                summary.sample_s += result.get("time_s") or 0.0
                summary.render_s += result.get("render_time_s") or 0.0
                summary.load_s += result.get("load_time_s") or 0.0
                if result["status"] == "done":
                    summary.run_done += 1
                else:
                    summary.run_failed += 1
                    summary.failures.append((spec.sample_id, result.get("error")))
                live.update(done=summary.run_done, failed=summary.run_failed)
                if executor != "ray":
                    bar.set_postfix(**live, refresh=False)
                bar.update(1)
    except (FatalOutputError, WorkerCrashed, RendererSetupError, WorkerEnvironmentError) as exc:
        summary.fatal = str(exc)
    finally:
        bar.close()
        with contextlib.suppress(OSError):
            _clean_tmp(samples_dir)
    summary.wall_s = time.perf_counter() - t0
    _dataset_state(specs, latest, samples_dir, summary)
    if summary.fatal is None:
        with contextlib.suppress(OSError):
            io.write_json(out / "summary.json", summary.to_dict())
    return summary
