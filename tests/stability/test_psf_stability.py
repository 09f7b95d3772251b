"""Stability of the PSF map and the fast path: tail-dominated PSFs, a pinhole (delta), 1 ray,
zero and saturating images, wavelengths at the ends of PMMA's range, TIR."""

import math

import numpy as np
import pytest
from analytic_lenses import ThinLens, ThinTrace

from simcapture.psf.fast import FastRenderer, FastSettings, FilmGrid, PanelGeometry
from simcapture.psf.maps import compute_psf_map

D = 1200.0
#: energy bookkeeping of a deterministic linear operator (float64 FFTs): relative tolerance
ENERGY_RTOL = 1e-9


class TailLens(ThinLens):
    """Central zone (r < 0.4 mm, 1 % of the area) focused; the rest strongly defocused: ~99 % tail."""

    def trace(self, lens, origins, directions, wavelength_nm):
        tr = super().trace(lens, origins, directions, wavelength_nm)
        p = tr.positions
        outer = np.hypot(p[:, 0], p[:, 1]) > 0.4
        d = tr.directions.copy()
        d[outer, 0] -= 0.004 * p[outer, 0]     # a much shorter focal length for the outer zone
        d[outer, 1] -= 0.004 * p[outer, 1]
        d /= np.linalg.norm(d, axis=1)[:, None]
        return ThinTrace(p, d, tr.weight, tr.alive, tr.tir, tr.clipped)


def _fast(lens, film, **kw):
    s = lens.conjugate_mm(D)
    return FastRenderer(lens, sensor_z_mm=s, object_distance_mm=D, film=film, wavelengths_nm=[550.0],
                        settings=FastSettings(n_rings=4, rays_per_psf=4096, supersample=1, **kw), tracer=lens.trace)


def test_tail_dominated_psf_keeps_its_tail_and_conserves_energy():
    lens = TailLens(44.0, 4.0)
    film = FilmGrid(72, 64, pixel_pitch_um=40.0)
    fr = _fast(lens, film, rank_tol=0.0, max_rank=None)
    mag = fr.axial_magnification
    panel = PanelGeometry(72 * 0.04 / mag, 64 * 0.04 / mag)
    fr.prepare(panel)
    m = fr.psf_map
    ee_peak = m.encircled_energy(0, 0, 1.0, pixel_pitch_um=40.0)
    assert 0.005 < ee_peak < 0.03                       # ~1 % in the sharp peak, the rest in the tail
    assert fr.captured_energy.min() >= 0.998            # the adaptive support keeps the wide tail
    assert fr.half_px >= 8
    # a small bright patch in the middle: all its energy is on the film (support << film)
    disp = np.zeros((64, 72))
    disp[30:34, 34:38] = 1.0
    img, info = fr.render_bands(disp[None], panel)
    src = fr.source(0, disp, panel)
    assert np.all(np.isfinite(img)) and img.min() >= 0.0
    # core (film grid) + tail (binned 3x3): energy conserved to 0.2 % (bilinear re-sampling of the tail)
    assert img.sum() == pytest.approx(src.sum() * fr.captured_energy[0, 0], rel=2e-3)
    assert fr.operators[0].tail is not None
    assert img.max() < 0.2 * src.max()                  # the peak holds little: the tail spreads it


def test_pinhole_psf_is_a_delta_and_the_fast_path_is_exact():
    from simcapture.optics import get_lens
    lens = get_lens("pinhole", diameter_mm=0.01, focal_length_mm=44.0)
    film = FilmGrid(32, 24, pixel_pitch_um=50.0)
    fr = FastRenderer(lens, sensor_z_mm=44.0, object_distance_mm=D, film=film, wavelengths_nm=[550.0],
                      settings=FastSettings(n_rings=3, rays_per_psf=1024, supersample=1),
                      panel=PanelGeometry(32 * 0.05 * D / 44.0, 24 * 0.05 * D / 44.0))
    m = fr.psf_map
    # the hole's geometric shadow on the film has radius a (1 + s/D) = 0.1 px: all energy within 0.2 px
    ee = [m.encircled_energy(0, f, 0.2, pixel_pitch_um=50.0) for f in range(3)]
    np.testing.assert_allclose(ee, 1.0, rtol=1e-6)  # float32 ray weights
    # ... and spread over that disc: within 0.02 px only ~(0.02/0.1)² = 4 % of it (not a point)
    assert all(m.encircled_energy(0, f, 0.02, pixel_pitch_um=50.0) < 0.2 for f in range(3))
    a = 0.005
    assert m.throughput_sr[0, 0] == pytest.approx(math.pi * a**2 / (a**2 + D**2), rel=1e-3)
    disp = np.random.default_rng(0).random((24, 32))
    panel = PanelGeometry(32 * 0.05 * D / 44.0, 24 * 0.05 * D / 44.0)
    img, _ = fr.render_bands(disp[None], panel)
    src = fr.source(0, disp, panel)[fr.pad_px:fr.pad_px + 24, fr.pad_px:fr.pad_px + 32]
    # a delta (the hole's disc is 0.1 px): the image is the mapped source, up to the pixel tent
    assert np.sqrt(np.mean((img[0] - src) ** 2) / np.mean(src**2)) < 0.05
    big = PanelGeometry(2 * panel.width_mm, 2 * panel.height_mm)   # uniform beyond the film's edge too
    flat, _ = fr.render_bands(np.ones((1, 24, 32)), big)
    flat_src = fr.source(0, np.ones((24, 32)), big)[fr.pad_px:fr.pad_px + 24, fr.pad_px:fr.pad_px + 32]
    np.testing.assert_allclose(flat[0], flat_src, rtol=3e-3)


def test_one_ray_per_psf_is_finite(thin_lens):
    m = compute_psf_map(thin_lens, sensor_z_mm=thin_lens.conjugate_mm(D), object_distance_mm=D,
                        field_heights_mm=[10.0], wavelengths_nm=[550.0], rays_per_psf=1, tracer=thin_lens.trace)
    assert m.info["rays_per_psf"] == 1
    for arr in (m.throughput_sr, m.image_heights_mm, m.radial_mm, m.weight):
        assert np.all(np.isfinite(arr))
    assert m.weight[0].sum(axis=-1) == pytest.approx([1.0, 1.0])


def test_zero_and_saturating_images(thin_lens):
    fr = _fast(thin_lens, FilmGrid(24, 20, pixel_pitch_um=60.0))
    panel = PanelGeometry(500.0, 400.0)
    zero, info = fr.render_bands(np.zeros((1, 20, 24)), panel)
    assert np.all(zero == 0.0) and info["negative_energy_fraction"] == 0.0
    base = np.random.default_rng(1).random((1, 20, 24))
    # far beyond any display: still linear and finite, exactly with float64 FFTs, to float32 rounding by default
    # (FFT rounding is relative to the image's largest value: float32's ~1e-7 x log2 of the transform size)
    for fft_dtype, rtol, atol in ((np.float64, ENERGY_RTOL, 1e-12), (None, 0.0, 2e-6)):
        one, _ = fr.render_bands(base, panel, fft_dtype=fft_dtype)
        big, _ = fr.render_bands(base * 1e12, panel, fft_dtype=fft_dtype)
        assert np.all(np.isfinite(big))
        np.testing.assert_allclose(big, one * 1e12, rtol=rtol, atol=atol * big.max())
    with pytest.raises(ValueError, match="finite"):
        fr.render_bands(np.full((1, 20, 24), np.nan), panel)


def test_wavelengths_at_the_ends_of_the_pmma_range():
    from simcapture.optics import WavelengthRangeError, get_lens
    from simcapture.optics.materials import get_material
    lens = get_lens("peng2019_3mm")
    lo, hi = get_material("PMMA").range_nm
    m = compute_psf_map(lens, sensor_z_mm=46.5, object_distance_mm=D, field_heights_mm=[300.0],
                        wavelengths_nm=[lo, 0.5 * (lo + hi), hi], rays_per_psf=2048)
    for arr in (m.throughput_sr, m.image_heights_mm, m.radial_mm, m.tangential_mm, m.weight):
        assert np.all(np.isfinite(arr))
    # dispersion: the blue end focuses shorter -> its image height differs; throughput within Fresnel %
    assert np.ptp(m.throughput_sr[:, 0]) / m.throughput_sr[1, 0] < 0.02
    with pytest.raises(WavelengthRangeError, match="nm"):
        compute_psf_map(lens, sensor_z_mm=46.5, object_distance_mm=D, field_heights_mm=[1.0],
                        wavelengths_nm=[hi + 50.0], rays_per_psf=16)


@pytest.mark.parametrize("orientation, field_deg", [("literal", 35.0), ("scene_asphere", 60.0)])
def test_tir_rays_are_counted_and_never_nan(orientation, field_deg):
    """Beyond the critical angle at the back asphere (literal) and at the back flat (scene_asphere)."""
    from simcapture.optics import get_lens
    lens = get_lens("peng2019_3mm", orientation=orientation)
    h = D * math.tan(math.radians(field_deg))
    m = compute_psf_map(lens, sensor_z_mm=46.5, object_distance_mm=D, field_heights_mm=[h],
                        wavelengths_nm=[450.0], rays_per_psf=4096)
    for arr in (m.radial_mm, m.tangential_mm, m.weight, m.throughput_sr, m.image_heights_mm):
        assert np.all(np.isfinite(arr))
    frac = m.n_tir[0, 1] / m.n_traced[0, 1]
    assert 0.01 < frac < 0.5                           # TIR happens, is counted, and removes light
    assert m.weight[0, 1].sum() == pytest.approx(1.0, rel=1e-5)
    assert m.n_alive[0, 1] + m.n_tir[0, 1] <= m.n_traced[0, 1]
