"""Pool vs Ray: the same config gives the same manifest. One local Ray (slow to start) for the module."""

from __future__ import annotations

import pytest

from simcapture.dataset import comparable_record, generate, latest_records, read_manifest, verify

from .conftest import write_config
from .test_capture_session import TRACE, assert_same_trace_dataset

ray = pytest.importorskip("ray")


def _comparable(out):
    return [comparable_record(r) for _, r in sorted(latest_records(read_manifest(out / "manifest.jsonl")[0]).items())]


@pytest.fixture(scope="module")
def local_ray():
    ray.init("local", num_cpus=2, include_dashboard=False, log_to_driver=False)   # never a running cluster
    yield
    ray.shutdown()


def test_pool_and_ray_give_identical_manifests(tmp_path, bad_image_dir, local_ray):
    """Analytic renderer, with two bad sources among the images: same records, same failures."""
    cfg = write_config(tmp_path / "c.toml", sources=[str(bad_image_dir)], out=str(tmp_path / "pool"), repeats=2)
    pool = generate(cfg, workers=2, progress=False)
    on_ray = generate(cfg, out=tmp_path / "ray", workers=2, executor="ray", progress=False)
    assert ray.is_initialized()                          # a running Ray is used, not restarted or shut down
    assert (pool.done, pool.failed) == (on_ray.done, on_ray.failed) == (8, 4)
    assert _comparable(tmp_path / "pool") == _comparable(tmp_path / "ray")
    assert verify(tmp_path / "ray").ok
    workers = {r["worker"] for r in latest_records(read_manifest(tmp_path / "ray" / "manifest.jsonl")[0]).values()
               if r["status"] == "done"}
    assert len(workers) == 2                             # both CPUs rendered


def test_ray_trace_matches_serial(tmp_path, image_dir, local_ray):
    """The real simulator on two Ray CPUs (the scene shipped to them) reproduces the serial run (see TRACE_RTOL)."""
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "serial"), **TRACE)
    serial = generate(cfg, workers=1, progress=False)
    on_ray = generate(cfg, out=tmp_path / "ray", workers=2, executor="ray", progress=False)
    assert serial.done == on_ray.done == 4
    assert_same_trace_dataset(tmp_path / "serial", tmp_path / "ray")
