"""Radial ring patches: unwrap -> wrap identity, partition of unity, no seams."""

import numpy as np
import pytest
from skimage import data, transform

from recon.baselines import process_rings, ring_layout, wiener_rings
from recon.baselines.rings import RingLayout, blend_tiles, ring_weights, unwrap_ring


def _astronaut(n=128):
    return transform.resize(data.astronaut(), (n, n), anti_aliasing=True).transpose(2, 0, 1)


def _grad_energy(img):
    gy, gx = np.gradient(img, axis=(1, 2))
    return (gx**2 + gy**2).sum(0)


def test_weights_partition_of_unity():
    L = ring_layout((96, 120), n_rings=3, overlap_px=5)
    w = ring_weights(L)
    assert np.allclose(sum(w), 1.0, atol=1e-12)
    assert all((wk >= 0).all() for wk in w)


def test_unwrap_wrap_is_identity_to_interpolation_error():
    L = ring_layout((128, 128), n_rings=3)
    # a linear ramp: linear in r but not in θ, so only the angular cubic interpolation errs,
    # O(h⁴) with h ~ 1 px of arc: tiny away from the image border
    yy, xx = np.mgrid[0:128, 0:128].astype(float)
    ramp = np.stack([0.2 + 0.003 * xx + 0.002 * yy, 0.5 - 0.001 * xx, 0.1 + 0.004 * yy])
    out = process_rings(ramp, L)
    assert np.abs(out - ramp)[:, 4:-4, 4:-4].max() < 1e-4
    # a natural image: the round trip costs two cubic interpolations, nothing more
    img = _astronaut()
    err = np.abs(process_rings(img, L) - img)
    assert err.mean() < 0.006 and np.sqrt((err**2).mean()) < 0.012
    # and the error is interpolation error: it vanishes on a band-limited (smoothed) image
    from scipy.ndimage import gaussian_filter
    smooth = np.stack([gaussian_filter(c, 2.0) for c in img])
    assert np.abs(process_rings(smooth, L) - smooth)[:, 4:-4, 4:-4].max() < 0.01


def test_polar_patch_geometry():
    """Row i of ring k's patch lies at radius r_a + i; column j at angle 2πj/n from +x toward +y."""
    H = W = 101
    L = RingLayout((H, W), (50.0, 50.0), (10.0, 30.0, 72.0), overlap_px=3, context_px=2)
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    radius = np.hypot(xx - 50, yy - 50)
    patch = unwrap_ring(np.stack([radius, yy - 50, xx - 50]), L, 1)
    ra, _ = L.ring_span(1)
    i = 10
    assert np.allclose(patch[0, i, :], ra + i, atol=0.02)
    n = patch.shape[-1]
    j = n // 4                       # angle ~pi/2: +y (down the rows)
    th = 2 * np.pi * j / n
    assert abs(patch[1, i, j] - (ra + i) * np.sin(th)) < 0.02 and abs(patch[2, i, j] - (ra + i) * np.cos(th)) < 0.02


def test_no_seam_with_different_processing_per_ring():
    """Worst case for seams: each region multiplied by a different gain. Gradient energy (relative
    to the unprocessed image) in bands at the ring borders must not exceed the adjacent interiors'
    (the gain changes smoothly there); hard stitching fails the same check."""
    img = _astronaut(160)
    gains = [1.0, 1.1, 0.9, 1.15]
    e0 = _grad_energy(img)

    def ratios(overlap):
        L = ring_layout((160, 160), n_rings=3, overlap_px=overlap)
        out = process_rings(img, L, lambda p, k: p * gains[k])
        e, r = _grad_energy(out), L.radius_grid()
        edges = (0.0,) + tuple(L.edges_px)
        interior = [float(e[np.abs(r - 0.5 * (edges[k] + edges[k + 1])) < 2].mean() / e0[np.abs(r - 0.5 * (edges[k] + edges[k + 1])) < 2].mean())
                    for k in range(len(edges) - 1)]
        border = [float(e[np.abs(r - b) < 2].mean() / e0[np.abs(r - b) < 2].mean()) for b in L.edges_px[:-1]]
        return border, interior

    border, interior = ratios(6.0)
    for k, b in enumerate(border):
        assert b <= max(interior[k], interior[k + 1]) + 1e-9, (k, border, interior)
    border_hard, interior_hard = ratios(0.0)
    assert any(b > max(interior_hard[k], interior_hard[k + 1]) for k, b in enumerate(border_hard))
    # a flat image has no gradient but the seams': smooth blending keeps it ~10x below hard stitching
    flat = np.full((3, 160, 160), 0.3)
    g_soft = np.sqrt(_grad_energy(process_rings(flat, ring_layout((160, 160), 3, overlap_px=6.0), lambda p, k: p * gains[k]))).max()
    g_hard = np.sqrt(_grad_energy(process_rings(flat, ring_layout((160, 160), 3, overlap_px=0.0), lambda p, k: p * gains[k]))).max()
    assert g_soft < 0.2 * g_hard


def test_wiener_rings_has_no_seams(small_set):
    """Real processing (per-ring Wiener on a synthetic capture): the estimate's gradient energy
    relative to the ground truth's is not higher at ring borders than inside the rings."""
    from recon.data import CaptureDataset
    from recon.psfmap import read_psf_map

    ds = CaptureDataset(small_set, "train", crop_px=None, augment=False)
    pm = read_psf_map(small_set)
    s = ds.sample(0)
    L = ring_layout((64, 64), n_rings=2, overlap_px=4, context_px=8)
    out = wiener_rings(s.capture.transpose(2, 0, 1), pm, 0.02, L)
    e, eg, r = _grad_energy(out), _grad_energy(s.gt.transpose(2, 0, 1).astype(float)), L.radius_grid()
    border = np.zeros_like(r, bool)
    for b in L.edges_px[:-1]:
        border |= np.abs(r - b) < 1.5
    inside = (~border) & (r < L.edges_px[-2] + 10)
    assert e[border].sum() / eg[border].sum() <= 1.1 * e[inside].sum() / eg[inside].sum()


def test_blend_tiles_identity_and_layout_errors():
    img = _astronaut(100)
    out = blend_tiles(img, lambda t, y, x: t, tile_px=40, overlap_px=10)
    assert np.allclose(out, img, atol=1e-12)
    with pytest.raises(ValueError, match="2\\*overlap"):
        RingLayout((64, 64), (32, 32), (10.0, 12.0, 40.0), overlap_px=4)


def test_context_and_angular_pad_follow_the_psf_support():
    """A wide kernel gets a context as wide as its support (issue 15: 12 px / 8 columns were fixed)."""
    from recon.psfmap import PSFMap, _disc

    d = _disc(30.0, 81)
    pm = PSFMap((63.5, 63.5), np.array([0.0]), np.stack([d / d.sum()] * 3)[None])
    L = ring_layout((128, 128), psf_map=pm)
    assert 29.0 <= L.context_px <= 31.0 and L.angular_pad_px == int(np.ceil(L.context_px))
    small = ring_layout((128, 128))
    assert small.context_px == 12.0 and small.angular_pad_px == 12
    # the round trip is as good with the wide pads as with the narrow ones
    from scipy import ndimage

    img = ndimage.gaussian_filter(np.random.default_rng(0).random((1, 128, 128)), (0, 2.0, 2.0))
    err = [np.abs(process_rings(img, lay) - img)[:, 8:-8, 8:-8].max() for lay in (L, small)]
    assert err[0] < 1e-2 and err[0] <= err[1] + 1e-3, err


@pytest.mark.parametrize("size", [21, 81])
def test_rings_match_global_wiener_on_a_shift_invariant_psf(size):
    """Issue 15 reported rings 1.9 dB (21 px PSF) and 2.9 dB (81 px) below global Wiener with the fixed
    12 px context (its setup is not recorded). Here (128², half the energy in a disc of radius
    size/2 - 1, σ 0.002 noise, γ 1e-3) rings with the support-sized context are not below global
    Wiener: 21 px: global 33.17, rings 35.12 dB; 81 px: 33.12, 35.30 dB (the fixed 12 px context gave
    35.12 / 35.13 dB in this setup: it does not reproduce the reported loss)."""
    import torch
    from scipy import ndimage

    from recon.baselines import wiener_deconvolve
    from recon.psfmap import PSFMap, _disc, apply_psf_map

    N, c = 128, 63.5
    rng = np.random.default_rng(0)
    gt = ndimage.gaussian_filter(rng.random((3, N, N)), (0, 1.5, 1.5))
    gt = (gt - gt.min()) / (gt.max() - gt.min()) * 0.8 + 0.1
    d = _disc(size / 2 - 1, size)
    yy, xx = np.mgrid[0:size, 0:size] - size // 2
    g = np.exp(-(xx**2 + yy**2) / (2 * 0.8**2))
    p = 0.5 * g / g.sum() + 0.5 * d / d.sum()
    pm = PSFMap((c, c), np.array([0.0]), np.stack([p] * 3)[None])
    cap = np.moveaxis(apply_psf_map(np.moveaxis(gt, 0, -1), pm), -1, 0) + 0.002 * rng.standard_normal(gt.shape)
    psnr = lambda e: 10 * np.log10(1 / np.mean((np.clip(e, 0, 1) - gt) ** 2))  # noqa: E731
    glob = psnr(wiener_deconvolve(torch.tensor(cap), torch.tensor(p), 1e-3).numpy())
    rings = psnr(wiener_rings(cap, pm, 1e-3))
    assert rings > glob - 0.5 and rings > psnr(cap) + 5, (rings, glob)
