import numpy as np
import pytest

from simcapture.optics import get_lens
from simcapture.optics.imaging import chief_ray, distortion, image_height, relative_illumination
from simcapture.optics.imaging import DESIGN_WAVELENGTH_NM
from simcapture.optics.trace import trace_rays

from closed_form import chief_ray_scale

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
    # literal orientation, stop at the lens, film near the prototype's scale (53 mm): chief-ray barrel
    # distortion grows with the field (-0.53 / -2.22 / -4.45 % at 10 / 20 / 26.5 deg measured); the
    # chief ray is not the PSF peak (simcapture.optics.peak), whose distortion is larger
    lens = get_lens("peng2019_10mm_folded", stop_z_mm=0.0, zone_depth_mm=0.2)
    d = distortion(lens, F, 53.0)
    assert d.distortion_pct[0] == 0.0
    assert all(x < 0 for x in d.distortion_pct[1:]) and np.all(np.diff(d.distortion_pct) < 0)
    assert -6 < d.distortion_pct[-1] < -3
    # the chief-ray mapping's paraxial scale: the closed-form paraxial chief ray through the stop centre
    # (y = 0 at the front vertex) traced to the film at 53 mm; the finite 1.2 m object changes nothing here
    # (the chief ray's angle is set at the stop). Agreement: 1e-6 (distortion() differentiates at a small field)
    assert abs(d.paraxial_scale_mm) == pytest.approx(abs(chief_ray_scale(lens, DESIGN_WAVELENGTH_NM, 53.0)), rel=1e-6)
    y = image_height(lens, [26.5], 53.0)
    assert y[0] == pytest.approx(d.image_height_mm[-1])
    # the calibrated default puts A's stop at its back vertex: the chief ray through a rear stop bends
    # outward (pincushion, +0.11 / +0.48 / +0.95 % measured), while its PSF peak stays barrel (-5.4 %
    # at 25 deg, benchmarks/results/lens_calibration.md): the chief ray is no image point here
    rear = distortion(get_lens("peng2019_10mm_folded"), F, 52.13)
    assert get_lens("peng2019_10mm_folded").stop.z_mm == 10.0
    assert all(x > 0 for x in rear.distortion_pct[1:]) and rear.distortion_pct[-1] < 2.0


def test_relative_illumination_below_distortion_corrected_cos4():
    # stop at the lens: RI = cos^4 x (axial / field area magnification) x vignetting x Fresnel. The
    # barrel distortion of the literal reading concentrates the flux (RI may exceed plain cos^4);
    # the 10 mm plate's back surface vignettes the oblique beams, so RI stays below the
    # distortion-corrected cos^4 law (measured 0.934 / 0.789 / 0.673 against 0.961 / 0.853 / 0.757)
    lens = get_lens("peng2019_10mm")
    s, z = 1200.0, 53.0
    ri = relative_illumination(lens, F, z, n_pupil=1500)

    def area_mag(th):
        ts = np.array([th - 1e-4, th, th + 1e-4]) if th > 0 else np.array([0.0, 1e-4, 2e-4])
        y, yo = image_height(lens, np.rad2deg(ts), z, s), s * np.tan(ts)
        return y[1] / yo[1] * (y[2] - y[0]) / (yo[2] - yo[0]) if th > 0 else ((y[1] - y[0]) / (yo[1] - yo[0])) ** 2

    law = np.array([np.cos(t) ** 4 * area_mag(0.0) / area_mag(t) for t in np.deg2rad(F)])
    assert ri[0] == 1.0 and np.all(np.diff(ri) < 0)
    assert np.all(ri[1:] <= law[1:] * 1.005)
    assert np.all(ri[1:] >= 0.8 * law[1:])  # vignetting costs at most ~11 % at 26.5 deg
