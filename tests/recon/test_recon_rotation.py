"""Must show (issue 15): the spatially varying baselines honour PSF rotation.

A PSF map whose off-axis PSF is strongly anisotropic (a 4:1 elliptical Gaussian along the radius,
the red channel displaced 3 px radially: lateral colour), a ground truth with 4-fold rotational
symmetry about the optical centre, and a capture blurred by the rotation-aware forward model
(:func:`recon.psfmap.apply_psf_map`). Wiener (per PSF and azimuth), per-tile Wiener and global TV
(PSF rotated per azimuth) are then equally good at 0°, 90°, 180° and 270° and better than the
capture at each; applying the +x PSF everywhere (``n_azimuths=1``, the old behaviour) is worse than
the capture away from +x. Measured (γ = 0.01, noise σ = 0.002, 96², mask r in (18, 32) px, ±30°):
capture 23.1 dB at every azimuth; Wiener 28.2; tiles 26.6-27.1; TV 26.9; +x-only Wiener 25.2 / 18.3
/ 21.3 / 18.2 dB.
"""

import numpy as np
import pytest
import torch

from recon.baselines import tv_psf_map, wiener_psf_map, wiener_rings, wiener_tiles
from recon.psfmap import PSFMap, anisotropy_px, apply_psf_map, rotate_psf

N = 96
C = (N - 1) / 2
AZIMUTHS = (0, 90, 180, 270)


def _gauss(sx, sy, dx=0.0, n=15):
    yy, xx = np.mgrid[0:n, 0:n] - n // 2
    g = np.exp(-((xx - dx) ** 2 / (2 * sx**2) + yy**2 / (2 * sy**2)))
    return g / g.sum()


@pytest.fixture(scope="module")
def scene():
    from scipy import ndimage

    on_axis = np.stack([_gauss(0.7, 0.7)] * 3)
    off_axis = np.stack([_gauss(2.0, 0.5, 3.0), _gauss(2.0, 0.5), _gauss(2.0, 0.5)])
    pm = PSFMap((C, C), np.array([0.0, 16.0, 70.0]), np.stack([on_axis, off_axis, off_axis]))
    rng = np.random.default_rng(0)
    a = ndimage.gaussian_filter(rng.random((3, N, N)), (0, 1.0, 1.0))
    gt = sum(np.rot90(a, k, axes=(1, 2)) for k in range(4))
    gt = (gt - gt.min()) / (gt.max() - gt.min()) * 0.8 + 0.1
    cap = np.moveaxis(apply_psf_map(np.moveaxis(gt, 0, -1), pm), -1, 0) + 0.002 * rng.standard_normal(gt.shape)
    yy, xx = np.mgrid[0:N, 0:N]
    r = np.hypot(xx - C, yy - C)
    th = np.arctan2(yy - C, xx - C)
    masks = {d: (r > 18) & (r < 32) & (np.abs(np.angle(np.exp(1j * (th - np.deg2rad(d))))) < np.deg2rad(30))
             for d in AZIMUTHS}
    return pm, gt, torch.tensor(cap), masks


def _psnrs(est, gt, masks):
    e = np.clip(np.asarray(est), 0, 1)
    return np.array([10 * np.log10(1 / np.mean((e[:, m] - gt[:, m]) ** 2)) for m in masks.values()])


def test_rotate_psf_quarter_turns_are_exact_and_keep_the_centre():
    rng = np.random.default_rng(1)
    p = rng.random((2, 7, 7))
    assert np.allclose(rotate_psf(p, np.pi / 2), np.rot90(p, -1, axes=(1, 2)), atol=1e-12)
    assert np.allclose(rotate_psf(p, np.pi), p[:, ::-1, ::-1], atol=1e-12)
    q = rng.random((1, 6, 6))                 # even size: centre pixel (3, 3), sums kept
    assert rotate_psf(q, 0.3).shape == (1, 6, 6) and np.isclose(rotate_psf(q, 0.3).sum(), q.sum())
    d = np.zeros((1, 9, 9))
    d[0, 4, 7] = 1.0                       # 3 px along +x
    assert np.argwhere(rotate_psf(d, np.pi / 2)[0] > 0.5).tolist() == [[7, 4]]   # -> 3 px along +y (rows)
    assert np.argwhere(rotate_psf(d, np.pi)[0] > 0.5).tolist() == [[4, 1]]       # -> -x


def test_anisotropy_and_azimuth_count(scene):
    pm = scene[0]
    assert anisotropy_px(pm.psfs[0]) < 1e-9                     # the round on-axis PSF
    assert 3.0 < anisotropy_px(pm.psfs[1]) < 5.5                 # 3 px centroid + sqrt(4 - 0.25)
    assert pm.n_azimuths() % 4 == 0 and pm.n_azimuths() >= 12
    w = pm.pieces((N, N))
    assert np.allclose(sum(x for x, _ in w), 1.0)               # a partition of unity over (r, θ)


@pytest.mark.parametrize("method", ["wiener", "tiles", "tv", "rings"])
def test_baselines_equal_at_every_azimuth_and_beat_the_capture(scene, method):
    pm, gt, cap, masks = scene
    fns = {
        "wiener": lambda: wiener_psf_map(cap, pm, 1e-2),
        "tiles": lambda: wiener_tiles(cap, pm, 1e-2, tile_px=24, overlap_px=8),
        "tv": lambda: tv_psf_map(cap, pm, mu=2000, beta=1.0, gamma=0.5, iters=40, tol=0),
        "rings": lambda: wiener_rings(cap, pm, 1e-2),
    }
    base = _psnrs(cap, gt, masks)
    got = _psnrs(fns[method](), gt, masks)
    print(method, got.round(2), "capture", base.round(2))
    assert np.ptp(got) < 0.5 if method != "tiles" else np.ptp(got) < 1.0, got   # tiles: square tiles are not
    assert np.all(got > base + 2.0), (got, base)                                 # rotation-equivariant


def test_the_x_axis_psf_everywhere_is_worse_than_the_capture_off_x(scene):
    """The old behaviour (n_azimuths = 1 applies the +x PSF at every azimuth), as the issue measured."""
    pm, gt, cap, masks = scene
    got = _psnrs(wiener_psf_map(cap, pm, 1e-2, n_azimuths=1), gt, masks)
    base = _psnrs(cap, gt, masks)
    assert got[0] > base[0] and got[1] < base[1] and got[3] < base[3], (got, base)
