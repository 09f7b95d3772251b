"""The analytic renderer's closed-form physics, and the manifest's append/read rules."""

from __future__ import annotations

import errno
import json
import os

import numpy as np
import pytest

from simcapture import io
from simcapture.dataset.analytic import AnalyticRenderer, srgb_decode
from simcapture.dataset.manifest import Manifest, comparable_record, latest_records, read_manifest
from simcapture.dataset.renderers import CAPTURE_FILES


def _renderer(resolution="32x24", **defines):
    base = {"resolution": resolution, "psf_sigma_px": "0"}
    return AnalyticRenderer("scene.xml", {**base, **{k: str(v) for k, v in defines.items()}})


class TestAnalyticRenderer:
    def test_identity_geometry_and_srgb(self):
        """A source of exactly the film size at the nominal pose maps pixel to pixel (sRGB-decoded)."""
        rng = np.random.default_rng(0)
        img = rng.integers(0, 256, size=(24, 32, 3), dtype=np.uint8)
        gt = _renderer().ground_truth(img, {})
        np.testing.assert_allclose(gt, srgb_decode(img / 255.0), atol=1e-12)
        assert srgb_decode(np.array(0.5)) == pytest.approx(0.21404, abs=1e-5)   # IEC 61966-2-1

    def test_shift_moves_by_footprint(self):
        """A display shift of one film-pixel footprint times 1/m moves the image by one pixel."""
        r = _renderer(display_width_mm=32.0, object_distance_mm=1000.0)
        img = np.zeros((24, 32, 3), np.uint8)
        img[10, 12] = 255
        gt = r.ground_truth(img, {"display_shift_mm": [1.0, 0.0]})          # footprint 1 mm per film px
        assert np.unravel_index(gt[..., 0].argmax(), gt.shape[:2]) == (10, 13)
        assert gt[10, 13, 0] == pytest.approx(1.0)
        # 950 mm farther: chief-ray magnification 1000/1950 (film fixed); the block keeps its radiance
        r = _renderer(resolution="320x240", display_width_mm=320.0, object_distance_mm=1000.0)
        img = np.zeros((240, 320, 3), np.uint8)
        img[40:200, 80:240] = 255
        gt = r.ground_truth(img, {"display_distance_offset_mm": 950.0})[..., 0]
        assert (gt[120] > 0.5).sum() == pytest.approx(160 * 1000 / 1950, abs=1.5)
        assert (gt[:, 160] > 0.5).sum() == pytest.approx(160 * 1000 / 1950, abs=1.5)
        assert gt.max() == pytest.approx(1.0)

    def test_yaw_foreshortens(self):
        """Yawing the display by 60 deg about +y halves the width of a central bar (cos 60), keeps its height."""
        r = _renderer(resolution="200x100", display_width_mm=200.0, object_distance_mm=5000.0)
        img = np.zeros((100, 200, 3), np.uint8)
        img[30:70, 80:120] = 255
        flat = r.ground_truth(img, {})[..., 1]
        yawed = r.ground_truth(img, {"display_yaw_deg": 60.0})[..., 1]
        assert flat[50].sum() == pytest.approx(40.0, abs=0.5)
        assert yawed[50].sum() == pytest.approx(20.0, abs=0.5)
        assert yawed[:, 100].sum() == pytest.approx(40.0, abs=0.8)

    def test_noise_free_isp_recovers_irradiance(self, tmp_path):
        """Sensor gain and ISP invert each other: noise-free capture = blurred ground truth (up to DN rounding)."""
        r = _renderer(psf_sigma_px=1.5)
        img = np.full((24, 32, 3), 128, np.uint8)
        img[:, 16:] = 230
        rec = r.capture(img, tmp_path, seed=1, overrides={"noise": False, "exposure_s": 1 / 30, "iso": 100})
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(CAPTURE_FILES)
        rgb = io.read_exr(tmp_path / "capture_rgb.exr")["RGB"]
        raw = io.read_exr(tmp_path / "capture_raw.exr")["Y"]
        blurred = r.lens(r.ground_truth(img, {}))
        dn_step = 1.0 / (rec["gain_dn_per_e"] * rec["electrons_white"])   # one DN in display-white units
        # at each CFA site the raw value is that channel's irradiance, to half a DN
        lin = (raw - 512.0) * dn_step
        for c, (y, x) in ((0, (0, 0)), (1, (0, 1)), (1, (1, 0)), (2, (1, 1))):
            assert np.abs(lin[y::2, x::2] - blurred[y::2, x::2, c]).max() <= 0.5 * dn_step + 1e-6
        # where the scene is flat the demosaiced RGB is exact too (bilinear interpolation of a constant)
        flat = (slice(2, -2), np.r_[2:9, 24:30])
        assert np.abs(rgb[flat] - blurred[flat]).max() <= 0.5 * dn_step + 1e-6
        assert raw.min() >= 512 and np.all(raw == np.round(raw))
        assert rec["mc_rel_error"] == 0.0 and rec["total_rel_error"] == 0.0

    def test_shot_noise_is_poisson(self):
        """Flat field: raw variance in electrons = mean electrons + read noise^2."""
        r = _renderer(resolution="128x128", read_noise_e=3.0)
        irr = np.full((128, 128, 3), 0.2)
        raw, gain, e_white = r.sensor(irr, seed=5, overrides={"exposure_s": 1 / 30, "iso": 100})
        e = (raw - 512.0) / gain
        mean_e = 0.2 * e_white
        assert e.mean() == pytest.approx(mean_e, rel=0.01)
        assert e.var() == pytest.approx(mean_e + 9.0, rel=0.05)
        again, _, _ = r.sensor(irr, seed=5, overrides={"exposure_s": 1 / 30, "iso": 100})
        np.testing.assert_array_equal(raw, again)

    def test_bad_input(self):
        with pytest.raises(ValueError, match="unknown define 'fov'"):
            AnalyticRenderer("s.xml", {"fov": "40"})
        with pytest.raises(ValueError, match="unknown override"):
            _renderer().capture(np.zeros((24, 32, 3), np.uint8), "/nonexistent", 0, {"gamma": 2})


class TestManifest:
    def test_last_record_wins_and_torn_line(self, tmp_path):
        p = tmp_path / "manifest.jsonl"
        with Manifest(p) as m:
            m.append({"sample_id": "a", "status": "failed"})
            m.append({"sample_id": "b", "status": "done"})
            m.append({"sample_id": "a", "status": "done"})
        with open(p, "ab") as fh:                       # a kill -9 in the middle of an append
            fh.write(b'{"sample_id": "c", "sta')
        recs, problems = read_manifest(p)
        assert {k: v["status"] for k, v in latest_records(recs).items()} == {"a": "done", "b": "done"}
        assert len(problems) == 1 and problems[0].startswith("torn last line")
        with Manifest(p) as m:                          # reopening cuts the torn line off
            m.append({"sample_id": "c", "status": "done"})
        recs, problems = read_manifest(p)
        assert [r["sample_id"] for r in recs] == ["a", "b", "a", "c"] and problems == []
        assert all(json.loads(line) for line in p.read_text().splitlines())

    def test_failed_append_leaves_no_partial_record(self, tmp_path, monkeypatch):
        p = tmp_path / "manifest.jsonl"
        m = Manifest(p)
        m.append({"sample_id": "a", "status": "done"})
        size = p.stat().st_size
        real_fsync = os.fsync

        def full(fd):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(os, "fsync", full)
        with pytest.raises(OSError):
            m.append({"sample_id": "b", "status": "done", "pad": "x" * 1000})
        monkeypatch.setattr(os, "fsync", real_fsync)
        m.close()
        assert p.stat().st_size == size
        assert [r["sample_id"] for r in read_manifest(p)[0]] == ["a"]

    def test_comparable_record_drops_timings_only(self):
        rec = {"sample_id": "a", "time_s": 1.0, "finished_utc": "t", "worker": "h:1", "seed": 3,
               "files": {"capture.json": {"sha256": "1"}, "gt_rgb.exr": {"sha256": "2"}}}
        assert comparable_record(rec) == {"sample_id": "a", "seed": 3, "files": {"gt_rgb.exr": {"sha256": "2"}}}
        assert json.loads(json.dumps(comparable_record(rec))) == comparable_record(rec)
        assert rec["time_s"] == 1.0 and "worker" in rec  # the input record is left as it was
