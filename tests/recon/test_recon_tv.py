"""Cross-channel TV deconvolution (ADMM) against an independent solver; stiff weights."""

import numpy as np
import pytest
import torch

from recon.baselines import tv_deconvolve, tv_objective
from recon.baselines.wiener import psf2otf


def _grad(x):
    return np.stack([np.roll(x, -1, -1) - x, np.roll(x, -1, -2) - x], axis=-3)


def _grad_T(g):
    gx, gy = g[..., 0, :, :], g[..., 1, :, :]
    return (np.roll(gx, 1, -1) - gx) + (np.roll(gy, 1, -2) - gy)


def _otf(psf, shape):
    h, w = psf.shape[-2:]
    big = np.zeros(psf.shape[:-2] + shape)
    big[..., :h, :w] = psf
    return np.fft.fft2(np.roll(big, (-(h // 2), -(w // 2)), (-2, -1)))


def _objective(x, b, psf, mu, beta, gamma):
    r = np.fft.ifft2(_otf(psf, b.shape[1:]) * np.fft.fft2(x)).real - b
    g = _grad(x)
    v = 0.5 * mu * (r**2).sum() + beta * np.abs(g).sum()
    C = x.shape[0]
    return v + sum(gamma * np.abs(g[c] - g[l]).sum() for c in range(C) for l in range(C) if l != c)


def _pdhg(b, psf, mu, beta, gamma, iters):
    """Chambolle-Pock primal-dual (an independent algorithm and code) for eq. 1, numpy float64."""
    C, H, W = b.shape
    P = _otf(psf, (H, W))
    pairs = [(c, l) for c in range(C) for l in range(c + 1, C)]
    tau = sig = 0.99 / np.sqrt(8 * (1 + C))          # ||K||² <= 8 (1 + C)
    x, xb = b.copy(), b.copy()
    y1, y2 = np.zeros((C, 2, H, W)), np.zeros((len(pairs), 2, H, W))
    Bf = np.fft.fft2(b)
    for _ in range(iters):
        g = _grad(xb)
        y1 = np.clip(y1 + sig * g, -beta, beta)
        y2 = np.clip(y2 + sig * np.stack([g[c] - g[l] for c, l in pairs]), -2 * gamma, 2 * gamma)
        v = y1.copy()
        for p, (c, l) in enumerate(pairs):
            v[c] += y2[p]
            v[l] -= y2[p]
        v = x - tau * _grad_T(v)
        xn = np.fft.ifft2((np.fft.fft2(v) / tau + mu * np.conj(P) * Bf) / (1 / tau + mu * np.abs(P) ** 2)).real
        xb, x = 2 * xn - x, xn
    return x


def _problem():
    rng = np.random.default_rng(0)
    C, H, W = 3, 10, 10
    x0 = np.zeros((C, H, W))
    x0[:, 3:7, 2:8] = 1
    x0[1] *= 0.7
    x0[2] *= 0.4
    psf = np.ones((C, 3, 3)) / 9
    psf[:, 1, 1] += 0.5
    psf /= psf.sum((1, 2), keepdims=True)
    b = np.fft.ifft2(_otf(psf, (H, W)) * np.fft.fft2(x0)).real + 0.05 * rng.standard_normal((C, H, W))
    return b, psf


def test_matches_independent_primal_dual_solution():
    b, psf = _problem()
    mu, beta, gamma = 50.0, 0.3, 0.2
    ref = _pdhg(b, psf, mu, beta, gamma, 15000)
    f_ref = _objective(ref, b, psf, mu, beta, gamma)
    res = tv_deconvolve(torch.tensor(b), torch.tensor(psf), mu, beta, gamma, iters=4000, tol=1e-13, pad_mode="wrap")
    f = res.objective[-1]
    # ADMM reaches the primal-dual optimum (PDHG after 15000 iterations is within ~2e-7 of it)
    assert f <= f_ref * (1 + 1e-12) and (f_ref - f) / f_ref < 1e-6
    assert np.abs(res.image.numpy() - ref).max() < 1e-4
    # the package's objective is the same function as the independent one
    P = psf2otf(torch.tensor(psf), b.shape[1:])
    assert abs(tv_objective(res.image, torch.tensor(b), P, mu, beta, gamma) - _objective(res.image.numpy(), b, psf, mu, beta, gamma)) < 1e-9 * f
    # the cross-channel term matters: without it the solution differs
    res0 = tv_deconvolve(torch.tensor(b), torch.tensor(psf), mu, beta, 0.0, iters=2000, tol=1e-12, pad_mode="wrap")
    assert np.abs(res0.image.numpy() - ref).max() > 1e-2


def test_reports_objective_per_iteration_and_stops_at_tolerance():
    b, psf = _problem()
    res = tv_deconvolve(torch.tensor(b), torch.tensor(psf), 50.0, 0.3, 0.2, iters=500, tol=1e-4, pad_mode="wrap")
    assert res.converged and len(res.objective) == res.iterations == len(res.rel_change) == len(res.time_s)
    assert res.rel_change[-1] < 1e-4 and all(np.isfinite(res.objective))
    assert res.objective[-1] < res.objective_initial


@pytest.mark.parametrize("mu", [1e-6, 1e4])
@pytest.mark.parametrize("beta", [1e-6, 1e4])
@pytest.mark.parametrize("gamma", [1e-6, 1e4])
def test_stiff_weights_never_nan(mu, beta, gamma):
    b, psf = _problem()
    res = tv_deconvolve(torch.tensor(b), torch.tensor(psf), mu, beta, gamma, iters=300, tol=1e-4, pad_mode="reflect")
    assert torch.isfinite(res.image).all()
    assert all(np.isfinite(res.objective))
    assert min(res.objective) <= res.objective_initial


def test_bad_weights():
    b, psf = _problem()
    for kw in ({"mu": 0.0}, {"beta": -1.0}, {"gamma": float("nan")}):
        with pytest.raises(ValueError):
            tv_deconvolve(torch.tensor(b), torch.tensor(psf), **{"mu": 1.0, "beta": 1.0, "gamma": 1.0, **kw})
