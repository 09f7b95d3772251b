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


def test_watchdog_reports_and_stops_when_nothing_can_be_scheduled(tmp_path, image_dir, local_ray, capfd):
    """A sample that needs 3 CPUs on a 2-CPU Ray never starts: the watchdog says so, with the counts,
    and --stall-abort stops the job (nothing recorded, a rerun resumes)."""
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "o"))
    s = generate(cfg, executor="ray", workers=1, threads=3, progress=False,
                 ray_options={"stall_s": 1, "stall_abort_s": 3, "poll_s": 0.2})
    assert s.fatal and "watchdog" in s.fatal and s.pending == 4
    err = capfd.readouterr().err
    assert "watchdog: no sample started or finished" in err and "needs {'CPU': 3}" in err
    assert read_manifest(tmp_path / "o" / "manifest.jsonl")[0] == []
    assert not list((tmp_path / "o" / "samples").glob(".tmp-*"))


def test_errors_that_repeat_are_told_from_lost_workers(local_ray):
    from simcapture.dataset.ray_executor import classify_error

    @ray.remote(max_retries=0)
    def fails(exc):
        raise exc

    def remote_error(exc):
        try:
            ray.get(fails.remote(exc))
        except Exception as e:
            return e

    assert classify_error(remote_error(ModuleNotFoundError("No module named 'simcapture'"))) == "repeat"
    assert classify_error(remote_error(ValueError("a bug"))) == "task"
    assert classify_error(ray.exceptions.WorkerCrashedError()) == "lost"
    assert classify_error(ray.exceptions.NodeDiedError("n")) == "lost"


def test_ray_start_failure_is_one_line_and_exit_2(tmp_path, image_dir, monkeypatch, capsys):
    from simcapture.dataset.__main__ import main

    def refuse(*a, **k):
        raise ConnectionError("Failed to connect to Ray cluster at 10.0.0.1:6379\nsecond line of a traceback")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", refuse)
    monkeypatch.delenv("RAY_AUTH_MODE", raising=False)
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "o"))
    assert main(["generate", str(cfg), "--executor", "ray", "--address", "10.0.0.1:6379", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot join the Ray cluster at '10.0.0.1:6379'" in err
    assert "RAY_AUTH_MODE=token" in err
    assert main(["generate", str(cfg), "--retries", "2", "--no-progress"]) == 2     # a Ray option for the pool
    assert main(["generate", str(cfg), "--executor", "ray", "--runtime-env", "[1]", "--no-progress"]) == 2
    assert "--runtime-env: got list, expected a JSON object" in capsys.readouterr().err


def test_stale_node_folders_are_removed(tmp_path):
    import os
    import subprocess

    from simcapture.dataset.ray_executor import remove_stale_work

    host = os.uname().nodename
    gone = subprocess.Popen(["true"])
    gone.wait()
    root = tmp_path / "simcapture-work"
    live_job, dead_job, mine = root / "live", root / "dead", root / "mine"
    (live_job / f".tmp-000001-x-ab12cd34-{os.getpid()}@{host}").mkdir(parents=True)      # a live worker's
    (live_job / f".tmp-000002-x-ab12cd34-{gone.pid}@{host}").mkdir()                      # a killed worker's
    (dead_job / "inputs" / "scene").mkdir(parents=True)
    (dead_job / f".live-{gone.pid}@{host}").touch()
    (mine / "inputs").mkdir(parents=True)
    assert remove_stale_work(root, keep_job="mine") == 3
    assert sorted(p.name for p in root.iterdir()) == ["live", "mine"]
    assert [p.name for p in live_job.iterdir()] == [f".tmp-000001-x-ab12cd34-{os.getpid()}@{host}"]
    remove_stale_work(root, remove_job="mine")
    assert not mine.exists()


def test_manifest_without_attempts_still_resumes(tmp_path, image_dir):
    """Records written before attempts/retries existed read as one attempt: the job resumes on them."""
    import json

    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "o"))
    assert generate(cfg, workers=1, progress=False).done == 4
    m = tmp_path / "o" / "manifest.jsonl"
    lines = [json.loads(ln) for ln in m.read_text().splitlines()]
    assert all(r["attempts"] == 1 and "retries" not in r for r in lines)
    m.write_text("".join(json.dumps({k: v for k, v in r.items() if k != "attempts"}) + "\n" for r in lines))
    again = generate(cfg, workers=1, progress=False)
    assert (again.skipped, again.run_done, again.done) == (4, 0, 4)
    assert verify(tmp_path / "o").ok
