"""The dataset job end to end with the analytic renderer: failures, verify, determinism, resume, stops."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from simcapture import io
from simcapture.dataset import comparable_record, generate, latest_records, read_manifest, reproduce, status, verify
from simcapture.dataset.__main__ import main as cli
from simcapture.dataset.job import JobError

from .conftest import write_config

REPO = Path(__file__).resolve().parents[2]


def _latest(out: Path) -> dict:
    return latest_records(read_manifest(out / "manifest.jsonl")[0])


def _comparable(out: Path) -> dict:
    return {k: comparable_record(v) for k, v in sorted(_latest(out).items())}


def test_bad_sources_recorded_and_job_goes_on(tmp_path, bad_image_dir):
    cfg = write_config(tmp_path / "c.toml", sources=[str(bad_image_dir)], out=str(tmp_path / "out"))
    summary = generate(cfg, workers=1, progress=False)
    assert (summary.planned, summary.done, summary.failed, summary.pending) == (6, 4, 2, 0)
    recs = _latest(tmp_path / "out")
    failed = {Path(r["source"]["path"]).name: r["error"] for r in recs.values() if r["status"] == "failed"}
    assert set(failed) == {"corrupt.png", "tiny.png"}
    assert "cannot decode image" in failed["corrupt.png"] and "corrupt" in failed["corrupt.png"]
    assert "too small" in failed["tiny.png"] and "1x1 px" in failed["tiny.png"]
    for r in recs.values():
        folder = tmp_path / "out" / "samples" / r["sample_id"]
        assert folder.is_dir() == (r["status"] == "done")
    st = status(tmp_path / "out")
    assert (st["done"], st["failed"], st["pending"]) == (4, 2, 0)
    # a rerun skips finished and failed samples: no new record
    n = len(read_manifest(tmp_path / "out" / "manifest.jsonl")[0])
    again = generate(cfg, workers=1, progress=False)
    assert again.skipped == 6 and again.run_done == again.run_failed == 0
    assert len(read_manifest(tmp_path / "out" / "manifest.jsonl")[0]) == n


def test_verify_catches_a_flipped_byte_and_missing_file(tmp_path, image_dir, capsys):
    out = tmp_path / "out"
    generate(write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(out)), workers=1, progress=False)
    assert verify(out).ok and verify(out).checked_files == 4 * 6
    target = sorted((out / "samples").iterdir())[1] / "capture_rgb.exr"
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    rep = verify(out)
    assert not rep.ok and len(rep.problems) == 1
    assert str(target.relative_to(out)) in rep.problems[0] and "sha256" in rep.problems[0]
    assert cli(["verify", str(out)]) == 1
    assert "BAD" in capsys.readouterr().out
    # a rerun notices nothing (sizes match): verify is the check for content; a deleted file is redone
    (sorted((out / "samples").iterdir())[2] / "gt.png").unlink()
    assert any("missing" in p for p in verify(out).problems)
    summary = generate(tmp_path / "c.toml", workers=1, progress=False)
    assert summary.run_done == 1


def test_one_vs_two_workers_identical_and_reproducible(tmp_path, image_dir):
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "o1"), repeats=2)
    s1 = generate(cfg, workers=1, progress=False)
    s2 = generate(cfg, out=tmp_path / "o2", workers=2, progress=False)
    assert s1.done == s2.done == 8 and s2.executor == "pool"
    a, b = _comparable(tmp_path / "o1"), _comparable(tmp_path / "o2")
    assert a == b
    assert len({r["data_sha256"] for r in a.values()}) == 8          # every sample differs from the others
    assert {r["split"] for r in a.values()} == {"train", "val", "test"}
    # a sample rendered again from its record alone is bit-identical
    sid = sorted(a)[5]
    res = reproduce(tmp_path / "o1", sid, tmp_path / "rep")
    assert res["identical"] and res["crop_px_matches"], res


def test_cli_status_and_reproduce(tmp_path, bad_image_dir, capsys):
    import json

    out = tmp_path / "out"
    cfg = write_config(tmp_path / "c.toml", sources=[str(bad_image_dir)], out=str(out))
    assert cli(["generate", str(cfg), "--workers", "1", "--no-progress", "--limit", "5"]) == 0
    text = capsys.readouterr().out
    assert "of 6 planned" in text and "failed" in text
    assert cli(["status", str(out), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert (st["planned"], st["pending"], st["failed"]) == (6, 1, 1)
    assert sum(sum(v.values()) for v in st["by_split"].values()) == 5
    sid = next(k for k, r in _latest(out).items() if r["status"] == "done")
    assert cli(["reproduce", str(out), sid, "--dest", str(tmp_path / "rep")]) == 0
    assert json.loads(capsys.readouterr().out)["identical"] is True
    failed = next(k for k, r in _latest(out).items() if r["status"] == "failed")
    assert cli(["reproduce", str(out), failed]) == 2
    assert cli(["status", str(tmp_path)]) == 2                      # not a dataset folder


def test_rerun_with_other_config_is_refused(tmp_path, image_dir):
    out = tmp_path / "out"
    generate(write_config(tmp_path / "a.toml", sources=[str(image_dir)], out=str(out)), workers=1, progress=False)
    assert (out / "config.toml").read_text() == (tmp_path / "a.toml").read_text()
    with pytest.raises(JobError, match=r"different configuration \(differs in: job.seed\)"):
        generate(write_config(tmp_path / "b.toml", sources=[str(image_dir)], out=str(out), seed=5), workers=1,
                 progress=False)
    assert cli(["generate", str(tmp_path / "b.toml"), "--no-progress"]) == 2
    # the copy in OUT regenerates the same dataset (nothing left to do)
    assert generate(out / "config.toml", out=out, workers=1, progress=False).skipped == 4


@pytest.fixture
def small_disk(tmp_path):
    """A 96 KiB tmpfs (real ENOSPC) when this process may mount one (root, no container restriction)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    ok = os.geteuid() == 0 and subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mnt)],
                                              capture_output=True).returncode == 0
    if not ok:
        pytest.skip("cannot mount a small tmpfs here (needs root and mount rights)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_disk_full_stops_cleanly_and_resumes(tmp_path, image_dir, small_disk, capsys):
    """A real disk-full (small tmpfs): clear message, exit 3, consistent manifest; after growing it, resume."""
    out = small_disk / "out"
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(out), width=48, height=32, repeats=3)
    assert cli(["generate", str(cfg), "--workers", "1", "--no-progress"]) == 3
    text = capsys.readouterr().out
    assert "STOPPED" in text and "no space left on device (disk full)" in text
    st = status(out)
    assert 0 < st["done"] < 12 and st["failed"] == 0
    assert not list((out / "samples").glob(".tmp-*"))
    assert verify(out).ok
    subprocess.run(["mount", "-o", "remount,size=16m", str(small_disk)], check=True)
    summary = generate(cfg, workers=1, progress=False)
    assert (summary.done, summary.skipped) == (12, st["done"])
    assert verify(out).ok


def test_permission_error_while_writing_stops_cleanly(tmp_path, image_dir, monkeypatch):
    """An EACCES inside the renderer's file writes (injected: tests run as root) stops the job; rerun completes."""
    out = tmp_path / "out"
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(out))
    real = io.write_png
    calls = {"n": 0}

    def flaky(path, image, **kw):
        calls["n"] += 1
        if calls["n"] == 5:      # the third sample's first PNG
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real(path, image, **kw)

    monkeypatch.setattr(io, "write_png", flaky)
    summary = generate(cfg, workers=1, progress=False)
    assert summary.fatal and "permission denied" in summary.fatal and "capture.png" in summary.fatal
    assert (summary.done, summary.pending) == (2, 2)
    assert not list((out / "samples").glob(".tmp-*")) and verify(out).ok
    monkeypatch.setattr(io, "write_png", real)
    assert generate(cfg, workers=1, progress=False).done == 4


def test_output_that_cannot_be_created(tmp_path, image_dir):
    out = tmp_path / "out"
    out.mkdir()
    (out / "samples").write_text("not a folder")
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(out))
    assert cli(["generate", str(cfg), "--no-progress"]) == 3


def _has_files(folder: Path) -> bool:
    """``folder`` holds something; False once the job has renamed or removed it (a race we expect)."""
    try:
        return any(folder.iterdir())
    except OSError:
        return False


def _running(pid: int) -> bool:
    """``pid`` exists and is not a zombie; a process that exits between the checks is not running."""
    try:
        return "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()
    except OSError:
        return False


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.mark.parametrize("workers", [1, 2])
def test_resume_after_kill_9_in_the_middle_of_a_sample(tmp_path, image_dir, workers):
    """kill -9 the job (serial, or the pool's driver) while a sample folder is being written; the rerun
    finishes with the reference's files, and orphaned pool workers exit by themselves."""
    big = dict(width=320, height=240, repeats=3)
    ref_cfg = write_config(tmp_path / "ref.toml", sources=[str(image_dir)], out=str(tmp_path / "ref"), **big)
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "out"), **big)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "simcapture.dataset", "generate", str(cfg), "--workers", str(workers),
                             "--no-progress"], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    killed_in_sample, orphans = None, []
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            manifest = out / "manifest.jsonl"
            n_done = manifest.read_text().count("\n") if manifest.exists() else 0
            tmps = list((out / "samples").glob(".tmp-*")) if (out / "samples").exists() else []
            if n_done >= 3 and tmps and _has_files(tmps[0]):
                orphans = _children(proc.pid)
                os.kill(proc.pid, signal.SIGKILL)
                killed_in_sample = tmps[0].name
                break
            time.sleep(0.002)
    finally:
        proc.wait(timeout=30)
    assert killed_in_sample, f"never caught the job inside a sample: {proc.stderr.read().decode()[-2000:]}"
    assert proc.returncode == -signal.SIGKILL
    for pid in orphans:                            # pool workers notice the dead driver and exit
        t_end = time.monotonic() + 60
        while _running(pid) and time.monotonic() < t_end:
            time.sleep(0.05)
        assert not _running(pid), f"pool worker {pid} outlived its killed driver"
    left = list((out / "samples").glob(".tmp-*"))
    assert left, "the killed sample's temporary folder should still be there"
    before = _latest(out)
    assert 3 <= len(before) < 12 and all(r["status"] == "done" for r in before.values())
    summary = generate(cfg, workers=workers, progress=False)
    assert (summary.done, summary.failed, summary.skipped) == (12, 0, len(before))
    assert not list((out / "samples").glob(".tmp-*"))
    assert verify(out).ok and read_manifest(out / "manifest.jsonl")[1] == []     # every line a whole record
    generate(ref_cfg, workers=2, progress=False)
    assert _comparable(out) == _comparable(tmp_path / "ref")


def test_changed_scene_or_sources_are_refused(tmp_path, image_dir):
    import shutil

    scene = tmp_path / "scene.xml"
    scene.write_text("<scene version='3.0.0'/>")
    out = tmp_path / "out"
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(out), scenes=[str(scene)])
    generate(cfg, workers=1, progress=False, limit=1)
    scene.write_text("<scene version='3.0.0'><!-- edited --></scene>")
    with pytest.raises(JobError, match="source images or scene files changed"):
        generate(cfg, workers=1, progress=False)
    scene.write_text("<scene version='3.0.0'/>")
    shutil.copy(image_dir / "coffee.png", image_dir / "coffee2.png")     # a new source shifts the plan
    with pytest.raises(JobError, match="4 samples planned then, 5 now"):
        generate(cfg, workers=1, progress=False)
