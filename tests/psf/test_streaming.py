"""Streamed (tiled, overlap-save) spatially varying convolution: exact against the whole-grid result,
memory bounded by the tile, not by the image (issue 12)."""

import math
import tracemalloc

import numpy as np
import pytest

from simcapture.psf.fast import FastRenderer, FastSettings, FilmGrid, PanelGeometry
from simcapture.psf.svconv import (PolarWeights, bin_kernels, brute_force_sv_convolution, low_rank_operator,
                                   node_weights, polar_nodes, split_operator)

D = 1200.0


def _coma_kernels(nodes, half, rmax):
    """A field-dependent, asymmetric kernel per node (turned to its azimuth), each summing to 1."""
    a = np.arange(-half, half + 1, dtype=np.float64)
    yy, xx = np.meshgrid(-a, a, indexing="ij")
    out = []
    for ring, phi in zip(nodes.ring_of_node, nodes.angle_of_node):
        q = nodes.ring_radii_px[ring] / rmax
        u = xx * math.cos(phi) + yy * math.sin(phi) - 2.0 * q
        v = -xx * math.sin(phi) + yy * math.cos(phi)
        k = np.exp(-0.5 * (u / (0.8 + 2.5 * q)) ** 2 - 0.5 * (v / (0.8 + q)) ** 2)
        out.append(k / k.sum())
    return np.stack(out)


def test_node_tiles_are_exact_equation_2_and_eigen_tiles_agree():
    """Tiles that touch fewer nodes than the rank convolve the node kernels: the literal superposition
    (brute force over interpolated kernels, eq. 2) to rounding; full-rank eigen tiles give the same."""
    shape, half = (60, 70), 5
    center = ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
    rmax = math.hypot(*center)
    nodes = polar_nodes(np.linspace(0, rmax, 4), arc_spacing_px=12.0)
    kern = _coma_kernels(nodes, half, rmax)
    img = np.random.default_rng(2).random(shape)
    w_dense = node_weights(nodes, shape, center).toarray().reshape(*shape, -1)
    rad_img, _ = np.mgrid[0:shape[0], 0:shape[1]]
    lookup = {}

    def kernel_at(r, phi):          # the pixel's blended kernel, looked up by its (r, phi)
        return lookup[(round(r, 9), round(phi, 9))]

    from simcapture.psf.svconv import pixel_polar
    rr, pp = pixel_polar(shape, center)
    for i in range(shape[0]):
        for j in range(shape[1]):
            lookup[(round(rr[i, j], 9), round(pp[i, j], 9))] = np.tensordot(w_dense[i, j], kern, axes=1)
    lookup[(0.0, 0.0)] = kern[0]                        # brute force asks for the size first
    ref = brute_force_sv_convolution(img, kernel_at, center)

    op = low_rank_operator(kern, PolarWeights(nodes, shape, center), shape, rel_tol=0.0)
    op.tile_px = 8                                      # 8x8 tiles: each sees a few of the 19 nodes
    node_path = op.apply(img)
    assert op.stats["node_tiles"] == op.stats["tiles"] > 50
    np.testing.assert_allclose(node_path, ref, rtol=0, atol=1e-12 * ref.max())
    op.node_kernels = None                              # force the eigen-PSF path, full rank
    op.release()
    np.testing.assert_allclose(op.apply(img), ref, rtol=0, atol=1e-9 * ref.max())
    assert op.stats["node_tiles"] == 0


@pytest.mark.parametrize("tile", [7, 16, 33])
def test_split_operator_tiles_equal_the_whole_grid(tile):
    """Overlap-save is exact: any tile size gives the one-tile (whole-grid) result, tail included."""
    shape, half, core, f = (50, 64), 12, 4, 3
    center = ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
    rmax = math.hypot(*center)
    nodes = polar_nodes(np.linspace(0, rmax, 5), arc_spacing_px=10.0)
    full = _coma_kernels(nodes, half, rmax)
    from simcapture.psf.svconv import core_tail_window
    a = np.arange(-half, half + 1)
    win = core_tail_window(np.hypot(*np.meshgrid(a, a, indexing="ij")), core)
    c = core + 0
    core_k = (full * win)[:, half - c:half + c + 1, half - c:half + c + 1]
    tail_k = bin_kernels(full * (1 - win), f)
    img = np.random.default_rng(5).random(shape)
    op = split_operator(core_k, tail_k, nodes, shape, center, factor=f, rel_tol=0.0)
    op.core.tile_px = 4096
    whole = op.apply(img)
    op.core.tile_px = tile
    op.core.release()
    np.testing.assert_allclose(op.apply(img), whole, rtol=0, atol=1e-10 * whole.max())
    # an inner rectangle (the film inside a padded grid): the tail still sums the source outside it
    rows, cols = (5, 41), (7, 50)
    inner = np.zeros(shape)
    for part, r0, r1, c0, c1, block in op.apply_tiles(lambda a, b, c, d: img[a:b, c:d], rows, cols, strip_rows=tile):
        inner[r0:r1, c0:c1] += block
    np.testing.assert_allclose(inner[5:41, 7:50], whole[5:41, 7:50], rtol=0, atol=1e-10 * whole.max())
    # the tail's block sums in bounded column chunks (SOURCE_CHUNK_CELLS): the same coarse source, calls that small
    calls = []

    def src(a, b, c, d):
        calls.append((b - a) * (d - c))
        return img[a:b, c:d]

    ref = op.coarse_source(lambda a, b, c, d: img[a:b, c:d], strip_rows=tile)
    op.SOURCE_CHUNK_CELLS = 3 * tile
    np.testing.assert_allclose(op.coarse_source(src, strip_rows=tile), ref, rtol=1e-13, atol=0)
    assert max(calls) <= max(3 * tile, tile * f) and len(calls) > shape[0] // tile


def _renderer(thin_lens, film, memory_gb=None):
    s = thin_lens.conjugate_mm(D)
    return FastRenderer(thin_lens, sensor_z_mm=s, object_distance_mm=D, film=film, wavelengths_nm=[550.0],
                        settings=FastSettings(n_rings=5, rays_per_psf=2048, supersample=2, memory_gb=memory_gb),
                        tracer=thin_lens.trace)


def test_render_is_independent_of_the_tile_and_the_budget_is_checked(thin_lens):
    film = FilmGrid(96, 64, pixel_pitch_um=60.0)
    fr = _renderer(thin_lens, film)
    panel = PanelGeometry(900.0, 600.0)
    disp = np.random.default_rng(0).random((1, 40, 60))
    big, info = fr.render_bands(disp, panel)
    assert info["tile_px"] >= 256
    fr.settings = FastSettings(**{**fr.info["settings"], "memory_gb": 0.001})
    with pytest.raises(ValueError, match="memory_gb"):
        fr.render_bands(disp, panel)
    fr.settings = FastSettings(**{**fr.info["settings"], "memory_gb": None})
    plan = fr.plan_tiles
    fr.plan_tiles = lambda *a, **k: {**plan(*a, **k), "tile_px": 32}    # 16 film px: many tiles
    small, info = fr.render_bands(disp, panel, dtype=np.float32, fft_dtype=np.float64)
    assert small.dtype == np.float32 and info["tile_px"] == 32
    np.testing.assert_allclose(small, big, rtol=2e-6, atol=1e-7 * big.max())
    # a float32 result runs float32 FFTs by default: their rounding (~1e-7 of the peak), not more
    fast32, _ = fr.render_bands(disp, panel, dtype=np.float32)
    err = np.abs(fast32 - big)
    assert err.max() < 2e-6 * big.max() and err.max() > 0.0


def test_working_memory_does_not_grow_with_the_image(thin_lens):
    """Peak allocations of a render minus its output planes: the same for a 4x larger film (tile fixed)."""
    peaks = []
    for w, h in ((64, 48), (256, 192)):
        film = FilmGrid(w, h, pixel_pitch_um=60.0 * 64 / w)
        fr = _renderer(thin_lens, film)
        plan = fr.plan_tiles
        fr.plan_tiles = lambda *a, _p=plan, **k: {**_p(*a, **k), "tile_px": 64}
        disp = np.random.default_rng(1).random((1, 48, 64))
        panel = PanelGeometry(1200.0, 900.0)
        fr.render_bands(disp, panel)                 # warm caches
        tracemalloc.start()
        img, _ = fr.render_bands(disp, panel)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        peaks.append(peak - img.nbytes)
    small, large = peaks
    # the larger film has 16x the pixels; its working memory must not follow (coarse tail grid aside)
    assert large < 1.5 * small + 2e6, peaks


def test_region_equals_that_window_of_the_full_render(thin_lens):
    """A window rendered alone keeps the whole film's support, padding and tail: the full render's numbers
    there (the light from the display outside the window included), not those of a film cropped to it."""
    film = FilmGrid(96, 64, pixel_pitch_um=60.0)
    fr = _renderer(thin_lens, film)
    panel = PanelGeometry(900.0, 600.0)
    disp = np.random.default_rng(3).random((1, 40, 60))
    full, _ = fr.render_bands(disp, panel, fft_dtype=np.float64)   # the window logic, exactly
    win = (20, 41, 33, 70)
    part, _ = fr.render_bands(disp, panel, region=win, fft_dtype=np.float64)
    assert part.shape == (1, 21, 37)
    np.testing.assert_allclose(part, full[:, 20:41, 33:70], rtol=1e-9, atol=1e-12 * full.max())
    with pytest.raises(ValueError, match="region"):
        fr.render_bands(disp, panel, region=(0, 65, 0, 10))
