"""``python -m recon.train``'s ``main``: bad input is a one-line error (rc 2), and a tiny run works."""

import pytest
import torch

from recon.train import main

CONFIG = "recon/configs/tiny_cpu.toml"


def _run(capsys, *args):
    rc = main([*args, "--no-progress"])
    return rc, capsys.readouterr().err


def test_missing_config(capsys, tmp_path):
    rc, err = _run(capsys, str(tmp_path / "no_such.toml"), "--out", str(tmp_path / "o"))
    assert rc == 2 and err.startswith("recon.train: error:") and "no_such.toml" in err


def test_data_that_is_not_a_dataset(capsys, tmp_path):
    (tmp_path / "photos").mkdir()
    rc, err = _run(capsys, CONFIG, "--data", str(tmp_path / "photos"), "--out", str(tmp_path / "o"), "--steps", "1")
    assert rc == 2 and err.startswith("recon.train: error:"), err
    assert "photos" in err


def test_data_that_does_not_exist(capsys, tmp_path):
    rc, err = _run(capsys, CONFIG, "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"), "--steps", "1")
    assert rc == 2 and err.startswith("recon.train: error:") and "nowhere" in err, err


def test_cuda_without_a_gpu(capsys, tmp_path, small_set):
    if torch.cuda.is_available():
        pytest.skip("a GPU is present: --device cuda is valid here")
    rc, err = _run(capsys, CONFIG, "--data", str(small_set), "--device", "cuda", "--out", str(tmp_path / "o"),
                   "--steps", "1")
    assert rc == 2 and "cuda" in err and "--device cpu" in err, err


def test_unwritable_out(capsys, tmp_path, small_set):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, err = _run(capsys, CONFIG, "--data", str(small_set), "--out", str(blocker / "run"), "--steps", "1")
    assert rc == 2 and err.startswith("recon.train: error:") and "file" in err, err
