"""Fast image formation with the analytic thin lens: orientation, absolute irradiance, blur."""

import math

import numpy as np
import pytest
from scipy.signal import fftconvolve

from simcapture.psf.fast import FastRenderer, FastSettings, FilmGrid, PanelGeometry

D = 1200.0
FILM = FilmGrid(40, 32, pixel_pitch_um=60.0)


def make(thin_lens, defocus_mm=0.0, **kw):
    s = thin_lens.conjugate_mm(D) + defocus_mm
    return FastRenderer(thin_lens, sensor_z_mm=s, object_distance_mm=D, film=FILM, wavelengths_nm=[550.0],
                        settings=FastSettings(n_rings=5, rays_per_psf=4096, supersample=1, **kw), tracer=thin_lens.trace), s


def panel_for(fr, s, shape):
    """A panel whose pixels map one-to-one onto film pixels (magnification s'/D)."""
    m = fr.axial_magnification
    return PanelGeometry(shape[1] * FILM.pitch_mm / m, shape[0] * FILM.pitch_mm / m)


def test_uniform_display_gives_the_analytic_image_irradiance(thin_lens):
    fr, s = make(thin_lens)
    img, info = fr.render_bands(np.ones((1, 64, 64)), PanelGeometry(4000.0, 4000.0))
    a = thin_lens.aperture_radius_mm
    s_conj = thin_lens.conjugate_mm(D)
    # E = L P(0) / J(0), P = π a²/(a²+d²), J = (s'/d)²
    e0 = math.pi * a**2 / (a**2 + D**2) / (s_conj / D) ** 2
    assert img[0, 15:17, 19:21].mean() == pytest.approx(e0, rel=5e-4)
    assert np.all(np.isfinite(img)) and info["negative_energy_fraction"] < 1e-6
    # the corner is darker by the relative illumination (~cos^4 of the field angle)
    r = math.hypot(20, 16) * FILM.pitch_mm
    cos4 = (s_conj / math.hypot(s_conj, r)) ** 4
    assert img[0, 0, 0] / e0 == pytest.approx(cos4, rel=2e-2)


def test_orientation_is_upright_and_unmirrored(thin_lens):
    fr, s = make(thin_lens)
    disp = np.zeros((32, 40))
    disp[4:8, 30:36] = 1.0            # upper right of the displayed image
    img, _ = fr.render_bands(disp[None], panel_for(fr, s, disp.shape))
    rows, cols = np.nonzero(img[0] > 0.5 * img[0].max())
    assert rows.min() >= 3 and rows.max() <= 8 and cols.min() >= 29 and cols.max() <= 36


def test_defocus_blur_equals_disc_convolution_and_conserves_energy(thin_lens):
    from scipy.ndimage import gaussian_filter
    from simcapture.psf.maps import splat_bilinear
    fr0, s0 = make(thin_lens)
    fr, s = make(thin_lens, defocus_mm=1.0)
    panel = panel_for(fr0, s0, (32, 40))
    disp = np.zeros((32, 40))
    disp[8:24, 10:30] = gaussian_filter(np.random.default_rng(0).random((16, 20)), 1.0)
    img, _ = fr.render_bands(disp[None], panel)
    sharp, _ = fr0.render_bands(disp[None], panel)
    # energy: the same display power reaches the film in and out of focus (content far from the edge)
    assert img[0].sum() == pytest.approx(sharp[0].sum(), rel=2e-3)
    # blur: the geometric disc of radius a |s - s'| / s', splatted with the pixel tent, on the source
    r_px = thin_lens.aperture_radius_mm * (s - s0) / s0 / FILM.pitch_mm
    g = (np.arange(-64, 65) + 0.5) / 32.0 * r_px
    gx, gy = np.meshgrid(g, g)
    inside = np.hypot(gx, gy) <= r_px
    disc = splat_bilinear(gx[inside], gy[inside], np.full(inside.sum(), 1.0 / inside.sum()), fr.half_px)
    pad = fr.pad_px
    ref = fftconvolve(fr.source(0, disp, panel), disc, mode="same")[pad:-pad, pad:-pad]
    err = np.sqrt(np.mean((img[0] - ref) ** 2)) / np.sqrt(np.mean(ref**2))
    assert err < 5e-3, err
    # and the blur is really there: the in-focus image differs by far more
    assert np.sqrt(np.mean((sharp[0] - ref) ** 2)) / np.sqrt(np.mean(ref**2)) > 10 * err


def test_bad_inputs(thin_lens):
    fr, s = make(thin_lens)
    with pytest.raises(ValueError, match="radiance_bands"):
        fr.render_bands(np.ones((2, 8, 8)), PanelGeometry(10.0, 10.0))
    with pytest.raises(ValueError, match="non-negative"):
        fr.render_bands(-np.ones((1, 8, 8)), PanelGeometry(10.0, 10.0))
    with pytest.raises(ValueError, match="width_mm"):
        PanelGeometry(0.0, 1.0)
    with pytest.raises(ValueError, match="n_rings"):
        FastSettings(n_rings=1)


def test_ring_power_places_the_traced_fields_on_film_radii_to_that_power(thin_lens):
    fr, s = make(thin_lens, ring_power=0.5)
    fr.prepare(PanelGeometry(4000.0, 4000.0))
    g = fr.psf_map.image_heights_mm[0] / fr.psf_map.image_heights_mm[0, -1]
    # the fields' reference points at r_max sqrt(i / 4) (r_max: the padded film's corner; placed through the
    # pilot's distortion, 1024 rays); equally spaced ones would be at i / 4
    assert g == pytest.approx(np.sqrt(np.arange(5) / 4.0), abs=2e-3)
    with pytest.raises(ValueError, match="ring_power"):
        FastSettings(ring_power=0.0)

