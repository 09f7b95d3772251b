"""The default lens is the prototype (issue "The lens as the prototype was").

Measured on the PSF peak (simcapture.optics.peak) of the default scene's lens and film, with pupil
rays independent of the ones the focus solver used (another seed), at the calibration's 550 nm.
"""

from pathlib import Path

import numpy as np
import pytest

from simcapture.optics import get_lens
from simcapture.optics.calibration import PROTOTYPE, crop_points_px, evaluate_configuration, prototype_distortion_pct
from simcapture.optics.peak import (SCALE_FIELDS_DEG, field_peak_focus, peak_from_points, peak_scale_mm, psf_peak,
                                    scale_focus)
from simcapture.render.params import resolve_params
from simcapture.render.scene import _focus

SCENE = Path(__file__).resolve().parents[2] / "scenes" / "lcd.xml"


@pytest.fixture(scope="module")
def default_film():
    p = resolve_params(SCENE)
    lens = get_lens(p.lens)
    z, info = _focus(lens, p)
    return lens, z, info


def test_default_is_table1_literal_focused_by_the_prototype_scale(default_film):
    lens, z, info = default_film
    assert lens.name == "peng2019_3mm_folded" and lens.orientation == "literal"
    assert [s.name for s in lens.surfaces] == ["front", "back"]       # flat side toward the scene
    assert info["criterion"] == "scale" and info["requested"] == "auto"
    assert 45.8 < z < 46.6                                            # measured 46.28 mm


def test_default_scale_and_distortion_match_the_prototype(default_film):
    lens, z, _ = default_film
    fields = SCALE_FIELDS_DEG + (20.0, 25.0)
    pk = {f: psf_peak(lens, f, z, wavelength_nm=550.0, n_pupil=100_000, seed=70 + k) for k, f in enumerate(fields)}
    pitch = PROTOTYPE.pixel_pitch_um * 1e-3
    scale = peak_scale_mm(SCALE_FIELDS_DEG, [pk[f].y_mm for f in SCALE_FIELDS_DEG])
    assert scale / pitch == pytest.approx(PROTOTYPE.mean_f_px, rel=0.005)    # 7294 px +- 0.5 %
    for f in (20.0, 25.0):
        ours = abs(pk[f].y_mm) / (scale * np.tan(np.deg2rad(f))) - 1.0
        proto = (1 + prototype_distortion_pct(f) / 100) / (1 + prototype_distortion_pct(5.0) / 100) - 1.0
        assert ours < 0 and abs(ours / proto - 1.0) < 0.15, (f, ours, proto)


def test_default_keeps_a_peak_at_every_field(default_film):
    lens, z, _ = default_film
    e = {f: psf_peak(lens, f, z, wavelength_nm=550.0, n_pupil=150_000, seed=11) for f in (0.0, 20.0, 25.0)}
    assert all(r.has_peak for r in e.values())
    assert e[20.0].energy >= e[0.0].energy / 8 and e[25.0].energy >= e[0.0].energy / 8
    # turned around, the peak is gone off axis: the lens the default replaces
    turned = get_lens("peng2019_3mm_folded_turned")
    zt = 45.56
    on, off = (psf_peak(turned, f, zt, wavelength_nm=550.0, n_pupil=100_000, seed=11) for f in (0.0, 20.0))
    assert off.energy < on.energy / 100


def test_peak_estimator_recovers_a_known_peak_on_a_wide_tail():
    # a synthetic dual-mixture PSF: 3 % of the energy in a 2 um Gaussian at (0.010, -3.000) mm on a
    # uniform 1.5 mm disc tail centred 0.4 mm away; the peak, not the median, must come out
    rng = np.random.default_rng(0)
    n = 400_000
    k = int(0.03 * n)
    core = rng.normal([0.010, -3.000], 0.002, size=(k, 2))
    r = 1.5 * np.sqrt(rng.random(n - k))
    a = 2 * np.pi * rng.random(n - k)
    tail = np.column_stack([r * np.cos(a), -3.4 + r * np.sin(a)])
    pk = peak_from_points(np.vstack([core, tail]), np.ones(n), float(n))
    assert pk.has_peak
    assert abs(pk.x_mm - 0.010) < 0.3e-3 and abs(pk.y_mm + 3.000) < 0.3e-3    # < 0.05 px
    assert abs(pk.median_y_mm + 3.4) < 0.05                                    # the median sits on the tail
    # 5x5 px holds the whole core plus the tail's share of 29.85^2 um^2 of a 1.5 mm disc
    assert pk.energy == pytest.approx(0.03 + 0.97 * (5 * 5.97e-3) ** 2 / (np.pi * 1.5 ** 2), rel=0.03)
    # a tail alone has no peak: the fallback is the median, and it says so
    flat = peak_from_points(tail, np.ones(len(tail)), float(n))
    assert not flat.has_peak and flat.y_mm == flat.median_y_mm


def test_scale_focus_hits_its_target_and_refuses_an_unreachable_one():
    lens = get_lens("peng2019_10mm_folded")
    r = scale_focus(lens, PROTOTYPE.mean_f_mm, n_pupil=100_000)
    assert r.criterion == "scale" and r.details["scale_px"] == pytest.approx(PROTOTYPE.mean_f_px, rel=2e-3)
    with pytest.raises(ValueError, match="never reaches target_scale_mm"):
        scale_focus(lens, 60.0, n_pupil=20_000)


def test_field_peak_focus_lies_behind_the_scale_focus_for_b():
    # the field-peak criterion (equal weights 0-25 deg) prefers a film ~1.4 mm farther back than the
    # prototype's scale: there the scale is ~2 % too large (measured 47.5-47.8 mm)
    lens = get_lens("peng2019_3mm_folded")
    fp = field_peak_focus(lens, n_pupil=30_000, step_mm=0.1)
    assert fp.criterion == "field_peak" and 47.0 < fp.sensor_z_mm < 48.3
    assert set(fp.details["energy_by_field"]) == {0.0, 5.0, 10.0, 15.0, 20.0, 25.0}


def test_calibration_report_of_the_default(default_film):
    lens, z, _ = default_film
    r = evaluate_configuration(lens, sensor_z_mm=z, n_pupil=40_000,
                               fields_deg=(0.0, 5.0, 10.0, 15.0, 17.5, 20.0, 25.0, 26.5))
    assert abs(r["scale_err_pct"]) < 0.6
    assert set(r["crop_residual_px"]) == set(crop_points_px())
    # the crop corner is at ~17 deg: residual of a few ten pixels at most against the prototype
    assert r["crop_residual_rms_px"] < 25
    assert 2.5 < r["peak_zone"]["f_number"] < 6.0
