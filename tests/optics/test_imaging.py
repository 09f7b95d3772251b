import numpy as np
import pytest

from simcapture.optics import get_lens
from simcapture.optics.imaging import chief_ray, distortion, image_height, relative_illumination
from simcapture.optics.trace import trace_rays

F = np.array([0.0, 10.0, 20.0, 26.5])


def test_ideal_lens_rectilinear_and_cos4():
    lens = get_lens("ideal", focal_length_mm=44.0, aperture_mm=2.0)
    z = 1 / (1 / 44 - 1 / 1200)
    d = distortion(lens, F, z)
    np.testing.assert_allclose(d.distortion_pct, 0.0, atol=1e-9)
    assert d.paraxial_scale_mm == pytest.approx(-z, rel=1e-6)  # y = -v tan(theta)
    # a small aperture at the lens: natural vignetting cos^4(theta)
    ri = relative_illumination(lens, F, z, n_pupil=2000)
    np.testing.assert_allclose(ri, np.cos(np.deg2rad(F)) ** 4, rtol=1e-4)


def test_chief_ray_passes_the_stop_centre_inside_the_lens():
    lens = get_lens("peng2019_10mm").with_stop(z_mm=5.0, diameter_mm=10.0)
    o, d = chief_ray(lens, 15.0, 1200.0)
    part = lens.with_stop(diameter_mm=1e3)
    from dataclasses import replace

    front = replace(part, surfaces=part.surfaces[:1], focal_length_mm=1.0, prescription=None)
    tr = trace_rays(front, o[None], d[None], 587.56)
    y_at_stop = tr.positions[0, 1] + tr.directions[0, 1] * (5.0 - tr.positions[0, 2]) / tr.directions[0, 2]
    assert abs(y_at_stop) < 1e-9


def test_distortion_sign_and_size():
    lens = get_lens("peng2019_10mm_folded")
    d = distortion(lens, F, 48.2)
    assert d.distortion_pct[0] == 0.0
    assert all(x < 0 for x in d.distortion_pct[1:])  # barrel, stop at the lens
    assert -5 < d.distortion_pct[-1] < -0.5
    assert abs(d.paraxial_scale_mm) == pytest.approx(44.3, abs=0.5)
    y = image_height(lens, [26.5], 48.2)
    assert y[0] == pytest.approx(d.image_height_mm[-1])


def test_relative_illumination_below_cos4_for_a_real_lens():
    lens = get_lens("peng2019_10mm")
    ri = relative_illumination(lens, F, 48.4, n_pupil=1500)
    assert ri[0] == 1.0 and np.all(np.diff(ri) < 0)
    assert np.all(ri[1:] <= np.cos(np.deg2rad(F[1:])) ** 4 * 1.02)
    assert ri[-1] > 0.4
