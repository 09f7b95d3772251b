"""The streamed band loop's tile kernels (issue 12 speed): single-precision FFTs and the active-node scatter."""

import dataclasses

import numpy as np
import pytest

from simcapture.psf.svconv import brute_force_sv_convolution, low_rank_operator, PolarWeights, polar_nodes

from test_svconv import CENTER, RMAX, SHAPE, gauss_kernel


def _operator(keep_nodes=True):
    nodes = polar_nodes(np.linspace(0, RMAX, 6), arc_spacing_px=8.0)
    kern = np.stack([gauss_kernel(nodes.ring_radii_px[i], a) for i, a in zip(nodes.ring_of_node, nodes.angle_of_node)])
    op = low_rank_operator(kern, PolarWeights(nodes, SHAPE, CENTER), SHAPE, rel_tol=0.0)
    op.tile_px = 16                                     # 16-px tiles: each sees a few nodes (the per-node path)
    return op if keep_nodes else dataclasses.replace(op, node_kernels=None)


def _image(zero_half=False):
    img = np.random.default_rng(1).random(SHAPE)
    if zero_half:
        img[:, : SHAPE[1] // 2] = 0.0                   # tiles (and nodes) without light
    return img


def _apply(op, img, fft_dtype):
    out = np.zeros(SHAPE)
    dtypes = set()
    for r0, r1, c0, c1, block in op.apply_tiles(lambda a, b, c, d: img[a:b, c:d], (0, SHAPE[0]), (0, SHAPE[1]),
                                                fft_dtype=fft_dtype):
        out[r0:r1, c0:c1] = block
        dtypes.add(block.dtype)
    return out, dtypes


@pytest.mark.parametrize("zero_half", [False, True])
def test_per_node_tiles_equal_the_exact_sum_and_brute_force(zero_half):
    img = _image(zero_half)
    op = _operator()
    by_node, _ = _apply(op, img, np.float64)
    assert 0 < op.stats["node_tiles"] == op.stats["tiles"]
    eigen, _ = _apply(_operator(keep_nodes=False), img, np.float64)      # full rank: the same operator
    np.testing.assert_allclose(by_node, eigen, rtol=1e-9, atol=1e-12 * eigen.max())
    if zero_half:
        assert np.all(by_node[:, : SHAPE[1] // 2 - 2 * op.half_px] == 0.0)
    # eq. (2) with every node kernel against the literal per-pixel superposition (1)
    ref = brute_force_sv_convolution(img, gauss_kernel, CENTER)
    rel = np.sqrt(np.mean((by_node - ref) ** 2) / np.mean(ref**2))
    assert rel < 2e-2, rel                             # interpolation error of 6 rings only


@pytest.mark.parametrize("keep_nodes", [True, False])
def test_single_precision_ffts_agree_to_float32_rounding(keep_nodes):
    img = _image()
    op = _operator(keep_nodes)
    d64, t64 = _apply(op, img, np.float64)
    d32, t32 = _apply(op, img, np.float32)
    assert t64 == {np.dtype(np.float64)} and t32 == {np.dtype(np.float32)}
    err = np.abs(d32 - d64).max() / d64.max()
    assert 1e-9 < err < 2e-6, err                      # single precision (not float64), at its rounding level
    assert abs(d32.sum() / d64.sum() - 1) < 1e-6        # energy


def test_bad_fft_dtype_is_rejected():
    with pytest.raises(ValueError, match="fft_dtype"):
        _apply(_operator(), _image(), np.int32)


def test_tile_cost_has_its_minimum_between_halo_and_node_count():
    """6000x4000 grid, 10 rings 400 px apart, 25-px kernels (the full-resolution capture's core): a 1024-px tile
    touches ~40 nodes (one FFT each), a 64-px one pays its 24-px halo; without node kernels every tile runs the rank
    and a large tile is cheapest (the halo amortised; FFT size x log2 grows a little)."""
    shape, center = (4000, 6000), (2999.5, 1999.5)
    nodes = polar_nodes(np.linspace(0, 3606.0, 10), arc_spacing_px=400.0)
    kern = np.random.default_rng(0).random((nodes.n_nodes, 25, 25))               # unrelated kernels: rank 96
    op = low_rank_operator(kern, PolarWeights(nodes, shape, center), shape, rel_tol=0.0, max_rank=96)
    assert op.rank == 96
    cost = {t: op.tile_cost(t) for t in (64, 128, 256, 512, 1024)}
    best = min(cost, key=cost.get)
    assert best in (128, 256) and cost[1024] > 2 * cost[best] and cost[64] > cost[best], cost
    eig = dataclasses.replace(op, node_kernels=None)
    c2 = {t: eig.tile_cost(t) for t in (64, 128, 256, 512, 1024)}
    assert min(c2, key=c2.get) >= 256 and c2[64] > 1.15 * min(c2.values()), c2


def test_tile_major_bands_and_threads_give_each_operators_own_result():
    """apply_tiles_bands: two operators of one layout (node weights shared per tile), per node and by eigen-PSFs,
    tile-major and in 2 threads, equal each operator applied alone; a different layout is refused."""
    from simcapture.psf.svconv import apply_tiles_bands

    ops = [_operator(), _operator(keep_nodes=False)]
    ops[1].node_coeffs = ops[1].node_coeffs * 0.5                        # another band: half the light
    imgs = [_image(), _image(zero_half=True)]
    alone = [_apply(op, img, np.float64)[0] for op, img in zip(ops, imgs)]
    for threads in (1, 2):
        out = np.zeros((2, *SHAPE))
        order = []
        for b, r0, r1, c0, c1, block in apply_tiles_bands(ops, lambda b, r0, r1, c0, c1: imgs[b][r0:r1, c0:c1],
                                                          (0, SHAPE[0]), (0, SHAPE[1]), threads=threads):
            out[b, r0:r1, c0:c1] = block
            order.append((r0, c0, b))
        assert order == sorted(order)                                     # tile-major, bands in order, any threads
        np.testing.assert_allclose(out, np.stack(alone), rtol=1e-12, atol=1e-14 * alone[0].max())
    assert ops[0].stats["node_tiles"] == ops[0].stats["tiles"] > 0 and ops[1].stats["node_tiles"] == 0
    moved = dataclasses.replace(ops[0], weights=PolarWeights(ops[0].weights.nodes, SHAPE, (CENTER[0] + 1, CENTER[1])))
    with pytest.raises(ValueError, match="share"):
        next(apply_tiles_bands([ops[0], moved], lambda b, *a: imgs[0][a[0]:a[1], a[2]:a[3]], (0, 8), (0, 8)))
