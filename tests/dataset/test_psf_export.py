"""The dataset job writes OUT/psf (per-channel PSF map of the thin-plate lens) and recon's baselines use it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from simcapture.dataset import job
from simcapture.dataset.config import content_sha256, load_config
from simcapture.dataset.inspection import verify
from simcapture.dataset.psf_export import PSF_RECORD, PSF_TMP_PREFIX

from .conftest import write_config

ROOT = Path(__file__).resolve().parents[2]
LENS = "peng2019_3mm_folded"


def _config(tmp_path, image_dir, name="cfg.toml", out="out"):
    return write_config(tmp_path / name, sources=[str(image_dir)], out=str(tmp_path / out), method="trace",
                        width=36, height=24, spp=1, lens=LENS, variations=False,
                        extra_defines={"bands": "450:650:3", "gt_spp": "1"},
                        scenes=[str(ROOT / "scenes" / "lcd.xml")])


def _digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.is_file() and p.name != PSF_RECORD}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """One tiny trace dataset of the 3 mm folded lens (4 images, 36x24 film, 3 bands, spp 1)."""
    from .conftest import SKIMAGE_DATA
    import imageio.v3 as iio

    tmp = tmp_path_factory.mktemp("psfjob")
    images = tmp / "images"
    images.mkdir()
    for n in ("astronaut.png", "chelsea.png", "coffee.png", "rocket.jpg"):
        iio.imwrite(images / (Path(n).stem + ".png"), np.ascontiguousarray(iio.imread(SKIMAGE_DATA / n)[::8, ::8]))
    cfg = _config(tmp, images)
    summary = job.generate(cfg, workers=1, progress=False, base=ROOT)
    assert summary.fatal is None and summary.psf_error is None, summary.format()
    return tmp, images, cfg, summary


def test_job_writes_psf_map_with_record(dataset):
    from recon.psfmap import read_psf_map

    tmp, _, _, summary = dataset
    out = tmp / "out"
    assert summary.done == 4
    folder = out / "psf"
    rec = json.loads((folder / PSF_RECORD).read_text())
    assert set(rec["files"]) == {"psf_map.json"} | {f"psf_{k:02d}.exr" for k in range(8)}
    assert rec["configuration"]["lens"] == LENS and rec["space"] == "capture_rgb"
    m = read_psf_map(out)
    # the capture grid: 36x24, optical centre at the film centre, radii up to the corner
    assert m.centre_xy_px == (17.5, 11.5)
    assert m.field_radius_px[0] == 0.0
    assert m.field_radius_px[-1] == pytest.approx(np.hypot(17.5, 11.5), rel=0.02)
    assert np.allclose(m.psfs.sum(axis=(2, 3)), 1.0, atol=1e-5)
    # the kernel: as large as recon's reflect padding allows (2R + 1 < 24); the tail beyond is reported
    assert m.psfs.shape[-1] == 23
    ce = np.asarray(rec["captured_energy"])
    assert ce.shape == (8, 3) and np.all(ce > 0.9) and np.all(ce <= 1.0 + 1e-9)
    # on axis the thin plate's PSF is centred (rotational symmetry): centroid within 0.5 px of (h//2, w//2)
    psf = m.psfs[0]
    c = psf.shape[-1] // 2
    yy, xx = np.mgrid[0:psf.shape[-2], 0:psf.shape[-1]] - c
    for ch in range(3):
        assert abs((psf[ch] * xx).sum()) < 0.5 and abs((psf[ch] * yy).sum()) < 0.5
    # the ISP's calibration went into the record (mix of capture_rgb = M diag(g))
    M = np.asarray(rec["inputs"]["colour_matrix"])
    assert M.shape == (3, 3) and np.allclose(M.sum(axis=1), 1.0, atol=0.1)
    assert verify(out).ok


def test_rerun_reuses_and_worker_count_does_not_change_bytes(dataset):
    tmp, images, cfg, _ = dataset
    out = tmp / "out"
    before = _digests(out / "psf")
    mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "psf").iterdir()}
    (out / f"{PSF_TMP_PREFIX}stale").mkdir()
    again = job.generate(cfg, workers=1, progress=False, base=ROOT)
    assert again.psf[0]["reused"] is True and again.run_done == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "psf").iterdir()} == mtimes
    assert not list(out.glob(f"{PSF_TMP_PREFIX}*"))
    # another OUT, two workers, one sample: the same PSF files, byte for byte
    other = job.generate(cfg, out=tmp / "out2", workers=2, progress=False, base=ROOT, limit=1)
    assert other.psf[0]["reused"] is False
    assert _digests(tmp / "out2" / "psf") == before


def test_verify_catches_a_changed_psf_file_and_incomplete_map_is_rebuilt(dataset, tmp_path):
    _, images, cfg, _ = dataset
    out = tmp_path / "out"                           # its own OUT: no other test's folder
    job.generate(cfg, out=out, workers=1, progress=False, base=ROOT, limit=1)
    f = out / "psf" / "psf_01.exr"
    good = f.read_bytes()
    f.write_bytes(good[:-8] + b"\0" * 8)
    rep = verify(out)
    assert not rep.ok and any("psf/psf_01.exr" in p for p in rep.problems)
    f.write_bytes(good[:-8])                         # wrong size: not reusable, rebuilt by the next run
    s = job.generate(cfg, out=out, workers=1, progress=False, base=ROOT, limit=0)
    assert s.psf[0]["reused"] is False
    assert f.read_bytes() == good and verify(out).ok


def test_psf_key_default_keeps_content_hash(tmp_path, image_dir):
    """``render.psf = true`` is the default and leaves the content hash of older datasets unchanged;
    ``psf = false`` writes no map."""
    cfg = _config(tmp_path, image_dir)
    text = cfg.read_text()
    a = load_config(cfg)
    cfg.write_text(text.replace("[sensor]", "[sensor]", 1).replace('film_height_px', 'psf = true\nfilm_height_px', 1))
    b = load_config(cfg)
    assert b.render.psf is True and content_sha256(a) == content_sha256(b)
    cfg.write_text(text.replace('film_height_px', 'psf = false\nfilm_height_px', 1))
    c = load_config(cfg)
    assert c.render.psf is False and content_sha256(c) != content_sha256(a)
    s = job.generate(c, workers=1, progress=False, base=ROOT, limit=0)
    assert s.psf == [] and not (Path(s.out) / "psf").exists()


def test_recon_eval_baselines_run_on_the_job_output(dataset):
    """python -m recon.eval --data OUT --method wiener (and tv) on the real job's output."""
    from recon.eval import main

    tmp, _, _, _ = dataset
    out = tmp / "out"
    assert main(["--data", str(out), "--method", "wiener,tv", "--tv-iters", "5", "--out", str(tmp / "eval")]) == 0
    res = sorted((tmp / "eval").glob("*.json"))
    assert res, "recon.eval wrote no tables"
    text = " ".join(p.read_text() for p in res)
    assert "wiener" in text and "tv" in text


def test_several_lens_configurations_get_one_map_each(tmp_path, image_dir):
    """Two lenses: OUT/psf/<scene>-<lens>-<hash>/ each (no top-level map: it would be wrong for one of them);
    verify checks both; the folded and the unfolded 3 mm lens give different PSFs."""
    cfg = write_config(tmp_path / "two.toml", sources=[str(image_dir)], out=str(tmp_path / "two"), method="trace",
                       width=36, height=24, spp=1, lens=f'{LENS}", "peng2019_3mm', variations=False,
                       extra_defines={"bands": "450:650:3"}, scenes=[str(ROOT / "scenes" / "lcd.xml")])
    s = job.generate(cfg, workers=1, progress=False, base=ROOT, limit=0)
    assert s.psf_error is None and len(s.psf) == 2
    folders = sorted(Path(p["folder"]) for p in s.psf)
    assert [f.parent.name for f in folders] == ["psf", "psf"] and folders[0] != folders[1]
    assert not (tmp_path / "two" / "psf" / "psf_map.json").exists()
    maps = [read_psf_map_dir(f) for f in folders]
    peaks = [m.psfs[:, :, m.psfs.shape[2] // 2, m.psfs.shape[3] // 2] for m in maps]
    assert np.abs(peaks[0] - peaks[1]).max() > 1e-2
    rep = verify(tmp_path / "two")
    assert rep.ok and rep.checked_files == 2 * 9


def read_psf_map_dir(folder: Path):
    """recon.psfmap.read_psf_map reads ROOT/psf; a configuration folder is read through a link."""
    from recon.psfmap import read_psf_map

    link_root = folder.parent.parent / f".read-{folder.name}"
    link_root.mkdir(exist_ok=True)
    link = link_root / "psf"
    if not link.exists():
        link.symlink_to(folder, target_is_directory=True)
    return read_psf_map(link_root)
