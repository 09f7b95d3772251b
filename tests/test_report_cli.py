"""``python -m simcapture.report error-vs-time``: a tiny end-to-end run, and its bad-input errors."""

import json

import numpy as np
import pytest

from simcapture.report import main

TINY = ["scenes/lcd_ideal.xml", "-D", "resolution=24x16", "-D", "bands=rgb_3", "--ref-spp", "64",
        "--ref-batches", "4", "--trace-spp", "4,16", "--fast", "coarse"]


def test_error_vs_time_end_to_end(tmp_path, mono_variant, capsys):
    out = tmp_path / "report"
    assert main(["error-vs-time", *TINY, "--out", str(out)]) == 0
    res = json.loads((out / "error_vs_time.json").read_text())
    assert (out / "error_vs_time.png").stat().st_size > 0 and (out / "error_vs_time.txt").read_text().strip()
    img = res["images"]["skimage:astronaut"]
    assert [t["spp"] for t in img["trace"]] == [4, 16] and [f["preset"] for f in img["fast"]] == ["coarse"]
    e4, e16 = (t["metrics"]["all"]["all"]["rel_rmse"] for t in img["trace"])
    print("trace rel RMSE 4 / 16 spp:", e4, e16)
    # Monte Carlo: 4x the samples at most halves the error (1/sqrt(spp), less with any bias floor); it must
    # fall. Measured 0.64 here (24x16, 64-spp reference): a floor of ~5 % rel. RMSE, see the report
    assert 0.45 < e16 / e4 < 0.8
    assert res["ref_spp"] == 64 and res["resolution"] == [24, 16]


@pytest.mark.parametrize("args, match", [
    (["-D", "spp"], "expected name=value"),
    (["-D", "=3"], "empty parameter name"),
    (["-D", "lens=no_such_lens"], "unknown lens"),
    (["--trace-spp", "4,x"], "--trace-spp"),
    (["--trace-spp", "0"], ">= 1"),
    (["--ref-batches", "1"], "2 batches"),
    (["--fast", "warp"], "unknown fast presets"),
    (["--images", "skimage:no_such_sample"], "no sample image"),
])
def test_error_vs_time_bad_input_is_one_line(tmp_path, mono_variant, capsys, args, match):
    out = tmp_path / "report"
    assert main(["error-vs-time", *TINY, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("simcapture.report: error:") and match in err, err
    assert not (out / "error_vs_time.json").exists()


def test_error_vs_time_unwritable_out(tmp_path, mono_variant, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["error-vs-time", *TINY, "--out", str(blocker / "sub")]) == 2
    assert "simcapture.report: error:" in capsys.readouterr().err
