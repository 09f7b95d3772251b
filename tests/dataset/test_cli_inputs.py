"""``python -m simcapture.dataset``: bad input is a one-line error (rc 2) that writes nothing, and the
``fast`` method runs through the job."""

from __future__ import annotations

import pytest

from simcapture.dataset import generate, latest_records, read_manifest, verify
from simcapture.dataset.__main__ import main as cli

from .conftest import write_config


@pytest.mark.parametrize("args, match", [
    (["--workers", "0"], "--workers: got 0"),
    (["--threads", "0"], "--threads: got 0"),
])
def test_generate_bad_run_options_write_nothing(tmp_path, image_dir, capsys, args, match):
    out = tmp_path / "out"
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(out))
    assert cli(["generate", str(cfg), "--no-progress", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and match in err, err
    assert not out.exists(), sorted(p.name for p in out.iterdir())


def test_generate_unknown_executor_is_refused_by_the_parser(tmp_path, image_dir):
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "out"))
    with pytest.raises(SystemExit) as exc:
        cli(["generate", str(cfg), "--executor", "slurm"])
    assert exc.value.code == 2 and not (tmp_path / "out").exists()


def test_verify_and_status_and_reproduce_of_a_folder_that_is_not_a_dataset(tmp_path, capsys):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "a.png").write_bytes(b"x")
    for cmd in (["verify"], ["reproduce"], ["status"]):
        extra = ["s0"] if cmd == ["reproduce"] else []
        assert cli([*cmd, str(tmp_path / "photos"), *extra]) == 2, cmd
        err = capsys.readouterr().err
        assert "is not a dataset folder" in err, (cmd, err)
    assert sorted(p.name for p in (tmp_path / "photos").iterdir()) == ["a.png"]


def test_reproduce_unknown_sample_id(tmp_path, image_dir, capsys):
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "out"))
    assert generate(cfg, workers=1, progress=False).done > 0
    assert cli(["reproduce", str(tmp_path / "out"), "no_such_sample"]) == 2
    err = capsys.readouterr().err
    assert "no_such_sample" in err and "has no record" in err


def test_fast_method_job(tmp_path, image_dir, mono_variant):
    """``method = "fast"`` (the PSF path of CaptureSession) through the job: done records, verified files."""
    out = tmp_path / "out"
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(out), method="fast",
                       width=24, height=16, variations=False, extra_defines={"bands": "rgb_3", "gt_spp": "1"})
    s = generate(cfg, workers=1, progress=False, limit=2)
    assert (s.done, s.failed) == (2, 0)
    recs = latest_records(read_manifest(out / "manifest.jsonl")[0])
    done = [r for r in recs.values() if r["status"] == "done"]
    assert len(done) == 2 and all(r["params"]["method"] == "fast" for r in done)
    assert all({"capture_raw.exr", "gt_rgb.exr", "capture_rgb.exr"} <= set(r["files"]) for r in done)
    assert verify(out).ok
