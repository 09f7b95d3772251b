"""Exact cell means of texel images (simcapture.psf.pixel_source) and the fast path's box-filtered source."""

import math

import numpy as np
import pytest

from simcapture.psf.fast import FastRenderer, FastSettings, FilmGrid, PanelGeometry
from simcapture.psf.pixel_source import box_means, cell_boxes, integral_image


def exact_box_mean(img, u0, u1, v0, v1):
    """Independent reference: the texels' overlap lengths with the box along u and v (0 outside the image)."""
    h, w = img.shape
    ou = np.clip(np.minimum(u1, np.arange(1, w + 1)) - np.maximum(u0, np.arange(w)), 0, None)
    ov = np.clip(np.minimum(v1, np.arange(1, h + 1)) - np.maximum(v0, np.arange(h)), 0, None)
    return float(ov @ img @ ou / ((u1 - u0) * (v1 - v0)))


def test_box_means_are_the_texels_exact_means():
    rng = np.random.default_rng(1)
    img = rng.random((7, 9))
    S = integral_image(img)
    assert S[-1, -1] == pytest.approx(img.sum())
    boxes = [(0.0, 9.0, 0.0, 7.0), (1.3, 2.1, 0.2, 0.9), (3.5, 3.75, 5.01, 6.99), (-2.0, 1.5, 5.5, 9.0)]
    boxes += [tuple(np.sort(rng.uniform(-1, 10, 2))) + tuple(np.sort(rng.uniform(-1, 8, 2))) for _ in range(6)]
    got = box_means(S, *(np.array(c) for c in zip(*boxes)))
    want = [exact_box_mean(img, *b) for b in boxes]
    assert got == pytest.approx(want, rel=1e-12, abs=1e-14)
    assert got[0] == pytest.approx(img.mean(), rel=1e-12)
    assert got[1] == pytest.approx(img[0, 1] * (0.7 / 0.8) + img[0, 2] * (0.1 / 0.8), rel=1e-12)
    with pytest.raises(ValueError, match="u0 < u1"):
        box_means(S, [1.0], [1.0], [0.0], [1.0])


def test_cell_boxes_keep_centre_and_area():
    # an axis-aligned lattice: the boxes are the cells
    u, v = np.meshgrid(np.array([0.0, 0.5, 1.25]), np.array([2.0, 2.4]))
    u0, u1, v0, v1 = cell_boxes(u, v)
    assert u0[0] == pytest.approx([0.0, 0.5], abs=1e-12) and u1[0] == pytest.approx([0.5, 1.25])
    assert v0 == pytest.approx(2.0) and v1 == pytest.approx(2.4)
    # a lattice turned by 45°: an equal-area square on the cell's centre
    s = 0.6
    ii, jj = np.meshgrid(np.arange(3.0), np.arange(4.0), indexing="ij")
    c = math.sqrt(0.5)
    u, v = 5 + s * c * (jj - ii), 5 + s * c * (jj + ii)
    u0, u1, v0, v1 = cell_boxes(u, v)
    assert (u1 - u0) == pytest.approx(np.full((2, 3), s)) and (v1 - v0) == pytest.approx(np.full((2, 3), s))
    assert (u0 + u1)[0, 0] / 2 == pytest.approx(5 + s * c * (0.5 - 0.5))
    assert (v0 + v1)[0, 0] / 2 == pytest.approx(5 + s * c * (0.5 + 0.5))


def test_in_focus_fast_image_is_the_pixel_integral_of_the_texels(thin_lens):
    """A perfect lens in focus images the display's texels (0.7 film px, off the pixel grid) sharply: each film
    pixel is then the exact mean of the texels over its preimage times P/J. The box-filtered source gives that
    at supersample 1; the point-sampled bilinear one does not, even at supersample 3."""
    D, film = 1200.0, FilmGrid(24, 20, pixel_pitch_um=60.0)
    s = thin_lens.conjugate_mm(D)
    rng = np.random.default_rng(3)
    tex = rng.random((33, 41))          # 28.7 x 23.1 film px: it overfills the 24 x 20 film
    out = {}
    for ss, filt in ((1, "box"), (2, "box"), (1, "point"), (3, "point")):
        fr = FastRenderer(thin_lens, sensor_z_mm=s, object_distance_mm=D, film=film, wavelengths_nm=[550.0],
                          tracer=thin_lens.trace, settings=FastSettings(n_rings=4, rays_per_psf=1024, supersample=ss,
                                                                        source_filter=filt))
        m = fr.axial_magnification
        texel_mm = 0.7 * film.pitch_mm / m
        panel = PanelGeometry(41 * texel_mm, 33 * texel_mm, center_x_mm=0.31 * texel_mm, center_y_mm=-0.18 * texel_mm)
        img, _ = fr.render_bands(tex[None], panel, fft_dtype=np.float64)   # exactness: float64 FFTs
        flat, _ = fr.render_bands(np.ones((1, 33, 41)), panel, fft_dtype=np.float64)
        out[ss, filt] = img[0] / flat[0]                     # divide out P/J (smooth, cos^4)
    # reference: every film pixel's preimage (a box of pitch / m: the thin lens has no distortion), in texels
    x = (np.arange(film.width_px) - (film.width_px - 1) / 2) * film.pitch_mm / m
    y = ((film.height_px - 1) / 2 - np.arange(film.height_px)) * film.pitch_mm / m
    half = film.pitch_mm / m / 2 / texel_mm
    uc, vc = (x - 0.31 * texel_mm) / texel_mm + 41 / 2, 33 / 2 - (y + 0.18 * texel_mm) / texel_mm
    ref = np.array([[exact_box_mean(tex, a - half, a + half, b - half, b + half) for a in uc] for b in vc])
    inner = np.s_[:, :]
    err = {k: float(np.sqrt(np.mean((v[inner] - ref[inner]) ** 2)) / np.sqrt(np.mean(ref[inner] ** 2)))
           for k, v in out.items()}
    # measured: box 5e-14 (supersample 1), 3e-6 (2); point 12 % (1), 4.5 % (3)
    assert err[1, "box"] < 1e-9 and err[2, "box"] < 1e-4, err
    assert err[1, "point"] > 0.05 and err[3, "point"] > 0.02, err


def test_box_taps_give_the_exact_means_without_a_table():
    """The direct overlap form (box_taps / tap_means) against the reference and the summed-area table, boxes up to
    ~2.5 texels wide and partly off the image; too many taps -> None."""
    from simcapture.psf.pixel_source import box_taps, tap_means

    rng = np.random.default_rng(3)
    img = rng.random((7, 9)).astype(np.float32)
    lo_u, lo_v = rng.uniform(-1.5, 9.5, 40), rng.uniform(-1.5, 7.5, 40)
    boxes = np.stack([lo_u, lo_u + rng.uniform(0.05, 2.5, 40), lo_v, lo_v + rng.uniform(0.05, 1.0, 40)])
    flat, share = box_taps(*boxes, img.shape)
    assert flat.shape[0] == 4 * 2                         # <= 4 texels along u, <= 2 along v
    got = tap_means(img, flat, share)
    want = [exact_box_mean(img.astype(np.float64), *b) for b in boxes.T]
    assert got == pytest.approx(want, rel=1e-12, abs=1e-14)
    assert got == pytest.approx(box_means(integral_image(img), *boxes), rel=1e-10, abs=1e-13)
    assert box_taps(*boxes, img.shape, max_taps=4) is None
    with pytest.raises(ValueError, match="u0 < u1"):
        box_taps([1.0], [1.0], [0.0], [1.0], img.shape)
