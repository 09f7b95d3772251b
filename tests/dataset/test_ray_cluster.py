"""The Ray executor on a real multi-node Ray on this machine (:mod:`simcapture.dataset.localcluster`).

The cluster: a head node without CPUs (as on a typical cluster) and a worker node with 2 CPUs that
cannot see the driver's folder (``unshare -rm`` mounts an empty tmpfs over it there): every input a
sample needs must be shipped to it, and its files must come back through the object store. The
kill tests ``kill -9`` a task's worker process and a node's raylet mid-run. Marked ``ray_cluster``
(``-m "not ray_cluster"`` leaves them out); all Ray processes are stopped by pid at the end.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from simcapture.dataset import generate, latest_records, read_manifest, verify
from simcapture.dataset.manifest import comparable_record

from .conftest import write_config
from .test_capture_session import TRACE, assert_same_trace_dataset

ray = pytest.importorskip("ray")
from simcapture.dataset.localcluster import LocalCluster, can_hide_folders  # noqa: E402
from simcapture.dataset.ray_executor import WORK_DIR_NAME, remove_stale_work  # noqa: E402

pytestmark = pytest.mark.ray_cluster
REPO = Path(__file__).resolve().parents[2]
SLOW = {"capture_delay_s": "0.8"}          # a sample takes 0.8 s: long enough to be killed mid-render


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    if not can_hide_folders():
        pytest.skip("needs 'unshare -rm' (user + mount namespaces) to give a node no access to the driver's files")
    root = tmp_path_factory.mktemp("raycluster")
    c = LocalCluster(root)
    c.driver = root / "driver"                     # the driver's inputs and OUT; empty on the worker nodes
    c.driver.mkdir()
    try:
        c.add_node(0, head=True)
        c.worker = c.add_node(2, hide=[c.driver])
        yield c
    finally:
        c.stop()


@pytest.fixture
def joined(cluster, monkeypatch):
    """This process' environment for joining the cluster (token authentication)."""
    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    yield cluster
    if ray.is_initialized():
        ray.shutdown()


def _inputs(cluster, name: str, image_dir: Path, scene: bool = False) -> tuple[Path, Path]:
    """The test's images (and scene) in the driver's folder, which the worker node cannot see."""
    d = cluster.driver / name
    shutil.copytree(image_dir, d / "images")
    if scene:
        for rel in ("lcd.xml", "meshes/lens_buffers.ply", "textures/display_buffer.exr"):
            (d / "scenes" / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(REPO / "scenes" / rel, d / "scenes" / rel)
    return d, d / "out"


def _records(out: Path) -> list[dict]:
    return read_manifest(out / "manifest.jsonl")[0]


def _comparable(out: Path) -> list:
    return [comparable_record(r) for _, r in sorted(latest_records(_records(out)).items())]


def _generate_cli(cluster, cfg: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "simcapture.dataset", "generate", str(cfg), "--executor", "ray", "--no-progress", *extra]
    return subprocess.Popen(cmd, env=cluster.env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _kill_first_task(cluster, node, proc: subprocess.Popen, what: str = "worker") -> None:
    """Wait until ``node`` runs a sample, then ``kill -9`` that worker (or the node's raylet)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        pids = node.task_processes()
        if pids:
            time.sleep(0.2)                        # inside the render (a sample takes 0.8 s)
            cluster.kill(node, pids[0] if what == "worker" else None)
            return
        time.sleep(0.05)
    pytest.fail(f"no sample started on {node.name}: {proc.communicate()[0] if proc.poll() is not None else ''}")


def _no_temp_folders(out: Path, *nodes) -> None:
    assert not list((out / "samples").glob(".tmp-*"))
    for node in nodes:
        work = node.tmpdir / WORK_DIR_NAME
        assert not work.exists() or not list(work.iterdir()), list(work.rglob("*"))


def _assert_each_done_once(out: Path, n: int) -> list[dict]:
    recs = _records(out)
    done = Counter(r["sample_id"] for r in recs if r["status"] == "done")
    assert len(done) == n and set(done.values()) == {1}, done
    assert verify(out).ok
    return recs


def test_worker_killed_mid_run_is_retried(joined, image_dir, tmp_path):
    """kill -9 of a task's worker: the job finishes by itself, every sample is done once, the lost
    one says so (attempts 2, retries), the data equal a pool run's, and no temporary folder is left."""
    d, out = _inputs(joined, "kill_worker", image_dir)
    cfg = write_config(d / "c.toml", sources=[str(d / "images")], out=str(out), repeats=2, extra_defines=SLOW)
    proc = _generate_cli(joined, cfg, "--address", joined.address)
    _kill_first_task(joined, joined.worker, proc)
    log = proc.communicate(timeout=120)[0]
    assert proc.returncode == 0, log
    recs = _assert_each_done_once(out, 8)
    retried = [r for r in recs if r.get("attempts", 1) > 1]
    assert len(retried) == 1 and "attempt 1" in retried[0]["retries"][0], log
    assert "resubmitted" in log
    assert all(joined.worker.node_id()[:8] in r["worker"] for r in recs)      # rendered where the inputs are not
    _no_temp_folders(out, *joined.nodes)
    pool = generate(cfg, out=tmp_path / "pool", workers=2, progress=False)
    assert pool.done == 8 and _comparable(tmp_path / "pool") == _comparable(out)


def test_node_lost_mid_run_costs_only_its_samples(joined, image_dir):
    """kill -9 of a third node's raylet mid-run: its samples are redone on the other node, the job
    finishes, each sample is done once; the dead node's temporary folder goes at its next task."""
    extra = joined.add_node(1, hide=[joined.driver])
    try:
        d, out = _inputs(joined, "kill_node", image_dir)
        cfg = write_config(d / "c.toml", sources=[str(d / "images")], out=str(out), repeats=2, extra_defines=SLOW)
        proc = _generate_cli(joined, cfg, "--address", joined.address)
        _kill_first_task(joined, extra, proc, what="raylet")
        log = proc.communicate(timeout=180)[0]
        assert proc.returncode == 0, log
        recs = _assert_each_done_once(out, 8)
        assert any(r.get("attempts", 1) > 1 for r in recs), log
        _no_temp_folders(out, joined.nodes[0], joined.worker)
        remove_stale_work(extra.tmpdir / WORK_DIR_NAME)            # what the node's next task does first
        _no_temp_folders(out, extra)
    finally:
        joined.stop_node(extra)


def test_more_workers_than_cluster_cpus_finishes(joined, image_dir, capfd):
    """--workers 5 on 2 CPUs: samples queue for a CPU, nothing hangs; the files, streamed back in
    small pieces from the node without OUT, are intact."""
    d, out = _inputs(joined, "many_workers", image_dir)
    cfg = write_config(d / "c.toml", sources=[str(d / "images")], out=str(out))
    s = generate(cfg, executor="ray", address=joined.address, workers=5, progress=False,
                 ray_options={"stall_s": 30, "chunk_bytes": 3000})       # many pieces per file
    assert (s.done, s.failed, s.fatal) == (4, 0, None)
    assert "more than the cluster's 2 CPUs" in capfd.readouterr().err
    assert verify(out).ok


def test_trace_on_a_node_without_the_scene_or_sources(joined, image_dir, tmp_path):
    """The real simulator on the node that sees neither the scene nor the images: the scene with its
    buffers and the source bytes are shipped, and the result equals a serial run's."""
    d, out = _inputs(joined, "trace", image_dir, scene=True)
    for p in sorted((d / "images").iterdir())[1:]:
        p.unlink()
    cfg = write_config(d / "c.toml", sources=[str(d / "images")], out=str(out), scenes=[str(d / "scenes" / "lcd.xml")],
                       psf=False, **TRACE)          # the driver's PSF map is not what this test is about
    s = generate(cfg, executor="ray", address=joined.address, progress=False)
    assert (s.done, s.fatal) == (1, None), s.failures
    serial = generate(cfg, out=tmp_path / "serial", workers=1, progress=False)
    assert serial.done == 1
    assert_same_trace_dataset(tmp_path / "serial", out)
    assert all(joined.worker.node_id()[:8] in r["worker"] for r in _records(out))
    cj = json.loads((out / "samples" / _records(out)[0]["sample_id"] / "capture.json").read_text())
    assert cj["scene_file"] == str(d / "scenes" / "lcd.xml")      # the config's scene, not the node's copy


def test_no_address_starts_a_local_ray_even_with_a_cluster_running(joined, image_dir, tmp_path, monkeypatch):
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "local"))
    s = generate(cfg, executor="ray", workers=1, progress=False)
    assert (s.done, s.fatal) == (4, None)
    cluster_nodes = {n.node_id()[:8] for n in joined.nodes}
    assert not any(r["worker"].rsplit("@", 1)[1] in cluster_nodes for r in _records(tmp_path / "local"))
    # --address auto joins the running cluster (found through RAY_ADDRESS, as `ray start` tells one to set)
    d, out = _inputs(joined, "auto", image_dir)
    cfg = write_config(d / "c.toml", sources=[str(d / "images")], out=str(out))
    env = dict(joined.env(), RAY_ADDRESS=joined.address)
    res = subprocess.run([sys.executable, "-m", "simcapture.dataset", "generate", str(cfg), "--executor", "ray",
                          "--address", "auto", "--no-progress"], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert all(joined.worker.node_id()[:8] in r["worker"] for r in _records(out))
