"""Evaluation: tables, per-field zones, worst patches, escaped viewer page driven in headless Chromium."""

import csv
import json
import shutil
import time

import numpy as np
import pytest

from recon.eval import EvalOptions, evaluate, main
from recon.metrics import field_zones, image_metrics

from recon_cdp import Browser, find_chromium

ODD_ID = "odd <name> & 'q' \"x\" #1 %20"


@pytest.fixture(scope="module")
def odd_set(small_set, tmp_path_factory):
    """The small set with one test sample renamed to an id full of HTML/URL metacharacters."""
    root = tmp_path_factory.mktemp("odd") / "data set"
    shutil.copytree(small_set, root)
    recs = [json.loads(ln) for ln in (root / "manifest.jsonl").read_text().splitlines()]
    for r in recs:
        if r["sample_id"] == "test_0000":
            (root / "samples" / "test_0000").rename(root / "samples" / ODD_ID)
            r["sample_id"] = ODD_ID
    (root / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return root


@pytest.fixture(scope="module")
def evaluated(odd_set, tmp_path_factory):
    out = tmp_path_factory.mktemp("ev") / "eval out"
    res = evaluate(odd_set, ["capture", "wiener", "wiener_rings", "tv_rings"], out=out,
                   opts=EvalOptions(tv_iters=40, worst_k=2, patch_px=16))
    return res, out


@pytest.mark.filterwarnings("ignore:divide by zero")  # PSNR of identical images is inf
def test_metrics_conventions():
    rng = np.random.default_rng(0)
    gt = rng.random((32, 32, 3))
    est = np.clip(gt + 0.01 * rng.standard_normal(gt.shape), 0, 1)
    m = image_metrics(est, gt)
    assert abs(m["psnr_linear"] - 10 * np.log10(1 / np.mean((est - gt) ** 2))) < 1e-9   # data_range 1
    assert m["ssim_linear"] < 1 and image_metrics(gt, gt)["ssim_srgb"] == pytest.approx(1.0)
    z = field_zones((30, 40))
    assert sum(int(v.sum()) for v in z.values()) == 30 * 40


def test_tables_and_files(evaluated, odd_set):
    res, out = evaluated
    s = res["summary"]
    assert set(s) == {"capture", "wiener", "wiener_rings", "tv_rings"}
    for m, d in s.items():
        assert d["n"] == 3 and all(k in d for k in ("psnr_linear", "ssim_srgb", "psnr_centre", "psnr_edge"))
    rows = list(csv.DictReader((out / "per_image.csv").open()))
    assert len(rows) == 4 * 3 and ODD_ID in {r["sample_id"] for r in rows}
    # mean ± std in the summary equal those of the per-image table
    w = [float(r["psnr_linear"]) for r in rows if r["method"] == "wiener"]
    assert s["wiener"]["psnr_linear"][0] == pytest.approx(np.mean(w), abs=1e-4)
    assert s["wiener"]["psnr_linear"][1] == pytest.approx(np.std(w), abs=1e-4)
    md = (out / "summary.md").read_text()
    assert "data_range = 1.0" in md and "| wiener |" in md
    # worst patches: the k lowest patch PSNRs per method, files written side by side (3 tiles x4)
    for m in s:
        assert len(res["worst"][m]) == 2
        assert res["worst"][m][0]["psnr_linear"] <= res["worst"][m][1]["psnr_linear"]
        from imageio.v3 import imread
        im = imread(out / res["worst"][m][0]["file"])
        assert im.shape == (16 * 4, (3 * 16 + 4) * 4, 3)


def test_viewer_escapes_names(evaluated):
    _, out = evaluated
    page = (out / "index.html").read_text()
    assert "<name>" not in page and "&lt;name&gt;" in page
    assert "%3Cname%3E" in page and "%23" in page             # quoted in URLs ('#' would cut the path)


@pytest.mark.skipif(find_chromium() is None, reason="chromium is not installed (scripts/setup.sh installs "
                    "Debian's chromium with the test extras; apt-get install -y chromium)")
def test_viewer_hover_in_headless_chromium(evaluated, tmp_path):
    _, out = evaluated
    with Browser(find_chromium()) as b:
        b.goto((out / "index.html").resolve().as_uri())
        # every image (odd names included) decoded from file://
        assert b.eval("Array.from(document.images).every(i => i.naturalWidth > 0)")
        n_cells = b.eval("document.querySelectorAll('figure.cell').length")
        assert n_cells == 3 * 4
        cell = "document.querySelector(\"figure.cell[data-method='wiener']\")"
        b.eval(f"{cell}.scrollIntoView()")
        rect = b.eval(f"(() => {{ const r = {cell}.querySelector('img').getBoundingClientRect(); "
                      f"return [r.left, r.top, r.width, r.height]; }})()")
        x0, y0, w, h = rect
        seen = {}
        for name, fx in (("capture", 0.15), ("recon", 0.5), ("gt", 0.85)):
            b.mouse_move(x0 + fx * w, y0 + 0.5 * h)
            # the swapped-in image loads asynchronously from file://: give it up to 5 s to decode
            for _ in range(50):
                state = b.eval(f"(() => {{ const c = {cell}; const i = c.querySelector('img'); return [c.dataset.showing, "
                               f"decodeURIComponent(i.getAttribute('src')), i.complete && i.naturalWidth > 0, "
                               f"c.querySelector('.which').textContent]; }})()")
                if state[2]:
                    break
                time.sleep(0.1)
            seen[name] = state
            assert state[0] == name and state[2]
        assert seen["capture"][1].startswith("images/capture/") and seen["gt"][1].startswith("images/gt/")
        assert seen["recon"][1].startswith("images/wiener/") and seen["gt"][3] == "ground truth"
        b.mouse_move(5, 5)                                     # leaving the cell shows the reconstruction
        assert b.eval(f"{cell}.dataset.showing") == "recon"
        shot = b.screenshot(tmp_path / "viewer.png")
        from imageio.v3 import imread
        img = imread(shot)
        assert img.shape[0] > 100 and img[..., :3].std() > 5        # a page with images, not blank


def test_cli_errors(tmp_path, small_set, capsys):
    assert main(["--data", str(tmp_path), "--method", "capture"]) == 2
    assert "no manifest.jsonl" in capsys.readouterr().err
    assert main(["--data", str(small_set), "--method", "nope"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert main(["--data", str(small_set), "--method", "model"]) == 2
    assert "needs --checkpoint" in capsys.readouterr().err
    bad = tmp_path / "x.pt"
    bad.write_bytes(b"junk")
    assert main(["--data", str(small_set), "--method", "capture", "--checkpoint", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "cannot be read" in capsys.readouterr().err


def test_cli_fit_samples_and_leak_warning(tmp_path, small_set, capsys):
    """--fit-samples (documented, missing from the CLI before issue 15) reaches the γ fit; a set
    whose splits share a source image is flagged in the summary."""
    import json
    import shutil

    import recon.eval as ev

    seen = {}
    orig = ev._fit_gamma

    def spy(root, records, psf_map, n, n_azimuths=None):
        seen["n"] = n
        return orig(root, records, psf_map, n, n_azimuths)

    ev._fit_gamma = spy
    try:
        assert main(["--data", str(small_set), "--method", "capture,wiener", "--fit-samples", "2",
                     "--out", str(tmp_path / "o"), "--worst-k", "1"]) == 0
    finally:
        ev._fit_gamma = orig
    assert seen["n"] == 2
    md = (tmp_path / "o" / "summary.md").read_text()
    assert "SSIM (G11)" in md and "fitted on train samples" in md and "leakage" not in md
    root = tmp_path / "leaky"
    shutil.copytree(small_set, root)
    recs = [json.loads(ln) for ln in (root / "manifest.jsonl").read_text().splitlines()]
    test_src = next(r["source"] for r in recs if r["split"] == "test")
    next(r for r in recs if r["split"] == "train")["source"] = test_src
    (root / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    assert main(["--data", str(root), "--method", "capture", "--out", str(tmp_path / "o2"), "--worst-k", "1"]) == 0
    assert "train/test leakage" in (tmp_path / "o2" / "summary.md").read_text()
