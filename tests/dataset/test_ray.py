"""Pool vs Ray: the same config gives the same manifest (one test: a local Ray takes ~10 s to start)."""

from __future__ import annotations

import pytest

from simcapture.dataset import comparable_record, generate, latest_records, read_manifest, verify

from .conftest import write_config

ray = pytest.importorskip("ray")


def test_pool_and_ray_give_identical_manifests(tmp_path, bad_image_dir):
    cfg = write_config(tmp_path / "c.toml", sources=[str(bad_image_dir)], out=str(tmp_path / "pool"), repeats=2)
    pool = generate(cfg, workers=2, progress=False)
    on_ray = generate(cfg, out=tmp_path / "ray", workers=2, executor="ray", address="local", progress=False)
    assert not ray.is_initialized()                      # the job shut down the Ray it started
    assert (pool.done, pool.failed) == (on_ray.done, on_ray.failed) == (8, 4)
    a, b = ([comparable_record(r) for _, r in sorted(latest_records(read_manifest(o / "manifest.jsonl")[0]).items())]
            for o in (tmp_path / "pool", tmp_path / "ray"))
    assert a == b
    assert verify(tmp_path / "ray").ok                   # files shipped back from the actors are intact
    workers = {r["worker"] for r in latest_records(read_manifest(tmp_path / "ray" / "manifest.jsonl")[0]).values()
               if r["status"] == "done"}
    assert len(workers) == 2                             # both actors rendered
