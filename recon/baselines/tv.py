"""Cross-channel TV deconvolution (supplement eq. 1) by ADMM with shrinkage.

Problem, for the latent image ``i`` (C, H, W) of a blurry ``b`` with per-channel PSFs ``p_c``::

    min_i  Σ_c μ/2 ||b_c - p_c * i_c||²  +  β Σ_c ||D i_c||₁  +  γ Σ_c Σ_{l≠c} ||D i_c - D i_l||₁

``D`` = forward differences along x and y (anisotropic TV). Each unordered channel pair appears
twice in the double sum, so it carries weight 2γ below. Boundaries are periodic (circular
convolution and differences) on the image padded by ``pad_px`` mirrored pixels; the padding is
cropped from the result, and the reported objective is that of the padded periodic problem.

ADMM (Boyd et al. 2011, scaled form) with split variables ``z_1 = D i`` (all channels) and
``z_2 = D(i_c - i_l)`` (channel pairs):

- x-update: ``(μ PᴴP + ρ DᴴD (I_C + L)) i = μ Pᴴ b + ρ Dᴴ(z_1 - u_1) + ρ Σ_pairs (e_c - e_l) Dᴴ(z_2 - u_2)``
  where ``L = C I - 1 1ᵀ`` is the complete graph's Laplacian. In Fourier space this is, per
  frequency, a C x C system ``diag(a) - s 1 1ᵀ`` with ``a_c = μ|P_c|² + s (1 + C)``, ``s = ρ|D|²``,
  solved exactly by Sherman–Morrison. With ``μ > 0`` and PSFs summing to 1 the denominators are
  >= min(μ, s) > 0 at every frequency: no division by zero for any weights.
- z-updates: soft thresholding (shrinkage) by β/ρ and 2γ/ρ.
- ρ is fixed at ``sqrt(μ max(β, 2γ))`` by default; over a sweep of μ, β, γ in [1e-6, 1e4] this
  converged as fast as, and more reliably than, residual balancing (Boyd et al. 2011, Sec. 3.4.1;
  ``adapt_rho=True``: factor 2 when one residual exceeds 10x the other, duals rescaled).

Stopping: relative objective change ``|f_k - f_{k-1}| / |f_k| < tol`` (after ``min_iters``) with
relative primal and dual residuals below ``res_tol``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .wiener import _check, crop_image, pad_image, psf2otf

__all__ = ["TVResult", "tv_objective", "tv_deconvolve", "tv_psf_map"]


@dataclass
class TVResult:
    """Result of :func:`tv_deconvolve`.

    ``objective[k]`` is the objective after iteration k+1 (``objective_initial`` at i = b);
    ``rel_change[k]`` its relative change; ``time_s[k]`` the elapsed time.
    """

    image: torch.Tensor
    objective: list = field(default_factory=list)
    rel_change: list = field(default_factory=list)
    time_s: list = field(default_factory=list)
    rho: list = field(default_factory=list)
    objective_initial: float = float("nan")
    iterations: int = 0
    converged: bool = False


def _grad(x: torch.Tensor) -> torch.Tensor:
    """Periodic forward differences: (..., C, H, W) -> (..., C, 2, H, W) [d/dx, d/dy]."""
    return torch.stack([torch.roll(x, -1, -1) - x, torch.roll(x, -1, -2) - x], dim=-3)


def _grad_T(g: torch.Tensor) -> torch.Tensor:
    """Adjoint of :func:`_grad`: (..., 2, H, W) -> (..., H, W)."""
    gx, gy = g[..., 0, :, :], g[..., 1, :, :]
    return (torch.roll(gx, 1, -1) - gx) + (torch.roll(gy, 1, -2) - gy)


def _K_T(v1: torch.Tensor, v2: torch.Tensor, pairs) -> torch.Tensor:
    """Adjoint of i -> (D i, [D(i_c - i_l)]_pairs)."""
    v = v1.clone()
    for p, (c, l) in enumerate(pairs):
        v[c] = v[c] + v2[p]
        v[l] = v[l] - v2[p]
    return _grad_T(v)


def _pairs(C: int) -> list[tuple[int, int]]:
    return [(c, l) for c in range(C) for l in range(c + 1, C)]


def tv_objective(i: torch.Tensor, b: torch.Tensor, otf: torch.Tensor, mu: float, beta: float, gamma: float) -> float:
    """Objective of eq. 1 (periodic model) at ``i`` (C, H, W), in float64."""
    r = torch.fft.ifft2(otf * torch.fft.fft2(i)).real - b
    g = _grad(i)
    val = 0.5 * mu * float((r**2).sum()) + beta * float(g.abs().sum())
    for c, l in _pairs(i.shape[-3]):
        val += 2.0 * gamma * float((g[c] - g[l]).abs().sum())
    return val


def _shrink(v: torch.Tensor, t: float) -> torch.Tensor:
    return torch.sign(v) * torch.clamp(v.abs() - t, min=0.0)


def tv_deconvolve(image, psf, mu: float = 2000.0, beta: float = 1.0, gamma: float = 1.0, iters: int = 300,
                  tol: float = 1e-4, min_iters: int = 5, res_tol: float = 1e-2, rho: float | None = None, adapt_rho: bool = False,
                  pad_px: int | None = None, pad_mode: str = "reflect") -> TVResult:
    """Cross-channel TV deconvolution of ``image`` (C, H, W) with ``psf`` (h, w) or (C, h, w).

    Parameters
    ----------
    mu, beta, gamma : float
        Weights of eq. 1: data term (> 0), TV (>= 0), cross-channel (>= 0).
    iters, tol, min_iters : stopping rule (see module notes); ``tol=0`` runs all ``iters``.
    res_tol : the primal and dual residuals must also be below ``res_tol`` times their scales
        (Boyd et al. 2011, Sec. 3.3.1, relative criterion) before the objective test may stop the
        run: an objective that stalls while x and z still disagree is not convergence.
    rho : initial ADMM penalty (default ``sqrt(μ max(β, 2γ))``, the geometric mean of the data and
        prior weights); ``adapt_rho`` enables residual balancing.

    Computation is in float64. Returns a :class:`TVResult` (image cropped back to (C, H, W)).

    The stages: :func:`_checked_tv_input`, :func:`_padded_problem` (the periodic problem in Fourier
    space), :func:`_initial_state`, then per iteration :func:`_admm_step` (x-, z- and dual updates),
    :func:`_residuals` (when the stopping rule or residual balancing needs them) and
    :func:`_rebalance_rho`.
    """
    image, psf = _checked_tv_input(image, psf, mu, beta, gamma, iters)
    t0 = time.perf_counter()
    b0, prob, pad = _padded_problem(image, psf, mu, beta, gamma, pad_px, pad_mode)
    st = _initial_state(prob, rho)
    res = TVResult(image=b0)
    res.objective_initial = prev = prob.objective(st.x)
    for k in range(iters):
        z1_old, z2_old, gp = _admm_step(prob, st)
        f = prob.objective(st.x)
        rel = abs(f - prev) / max(abs(f), 1e-300)
        objective_stalled = tol > 0 and k + 1 >= min_iters and rel < tol
        res_ok = False
        if adapt_rho or objective_stalled:
            r_p, r_d, res_ok = _residuals(prob, st, gp, z1_old, z2_old, res_tol)
        res.objective.append(f)
        res.rel_change.append(rel)
        res.time_s.append(time.perf_counter() - t0)
        res.rho.append(st.rho)
        prev = f
        res.iterations = k + 1
        if objective_stalled and res_ok:
            res.converged = True
            break
        if adapt_rho:
            _rebalance_rho(st, r_p, r_d)
    res.image = crop_image(st.x, pad).to(image.dtype)
    return res


def _checked_tv_input(image, psf, mu, beta, gamma, iters):
    """``image`` (C, H, W) and ``psf`` as tensors, after checking shapes, weights and ``iters``."""
    image, psf = _check(image, psf)
    if image.ndim != 3:
        raise ValueError(f"tv_deconvolve: image must be (C, H, W), got {tuple(image.shape)}")
    for name, v, lo in (("mu", mu, 0.0), ("beta", beta, 0.0), ("gamma", gamma, 0.0)):
        if not (math.isfinite(v) and (v > lo if name == "mu" else v >= lo)):
            raise ValueError(f"tv_deconvolve: {name} must be finite and {'> 0' if name == 'mu' else '>= 0'}, got {v}")
    if iters < 1:
        raise ValueError(f"tv_deconvolve: iters must be >= 1, got {iters}")
    return image, psf


@dataclass
class _TVProblem:
    """The padded periodic problem of :func:`tv_deconvolve` in Fourier space (all float64 / complex128)."""

    b: torch.Tensor            # (C, H, W) padded blurry image
    P: torch.Tensor            # (C, H, W) OTFs
    P2: torch.Tensor           # |P|²
    PHb: torch.Tensor          # Pᴴ b (spectrum)
    dx: torch.Tensor           # (H, W) transfer function of d/dx
    dy: torch.Tensor           # (H, W) transfer function of d/dy
    D2: torch.Tensor           # |D|², (H, W)
    pairs: list
    mu: float
    beta: float
    gamma: float

    def objective(self, x: torch.Tensor) -> float:
        return tv_objective(x, self.b, self.P, self.mu, self.beta, self.gamma)

    def solve(self, rhs: torch.Tensor, rho_: float) -> torch.Tensor:
        """The x-update's per-frequency C x C system ``diag(a) - s 1 1ᵀ``, by Sherman–Morrison."""
        C = self.b.shape[0]
        s = rho_ * self.D2
        a = self.mu * self.P2 + s * (1 + C)
        ra = rhs / a
        corr = s * ra.sum(0) / (1.0 - s * (1.0 / a).sum(0))
        return ra + corr / a

    def DH(self, v: torch.Tensor) -> torch.Tensor:
        """Adjoint of _grad in Fourier space: (..., 2, H, W) real -> (..., H, W) spectrum."""
        V = torch.fft.fft2(v)
        return torch.conj(self.dx) * V[..., 0, :, :] + torch.conj(self.dy) * V[..., 1, :, :]


def _padded_problem(image, psf, mu, beta, gamma, pad_px, pad_mode):
    """``b0`` (the float64 input), the :class:`_TVProblem` on the padded image and the padding ``(ph, pw)``."""
    b0 = image.to(torch.float64)
    psf = psf.to(torch.float64)
    psf = psf / psf.sum(dim=(-2, -1), keepdim=True)
    h, w = psf.shape[-2:]
    pad = (0, 0) if pad_mode == "wrap" else ((pad_px if pad_px is not None else h), (pad_px if pad_px is not None else w))
    b = pad_image(b0, pad, pad_mode)
    C, H, W = b.shape
    P = psf2otf(psf, (H, W))                                         # (C, H, W)
    # transfer functions of the difference operators: FFT of their response to a delta at (0, 0)
    delta = torch.zeros((H, W), dtype=torch.float64)
    delta[0, 0] = 1.0
    dx, dy = torch.fft.fft2(_grad(delta))
    D2 = dx.abs() ** 2 + dy.abs() ** 2
    prob = _TVProblem(b=b, P=P, P2=P.abs() ** 2, PHb=torch.conj(P) * torch.fft.fft2(b), dx=dx, dy=dy, D2=D2,
                      pairs=_pairs(C), mu=mu, beta=beta, gamma=gamma)
    return b0, prob, pad


@dataclass
class _ADMMState:
    """The ADMM iterate: latent ``x``, its gradient ``g``, splits ``z1, z2``, scaled duals ``u1, u2``, ``rho``."""

    x: torch.Tensor
    g: torch.Tensor
    z1: torch.Tensor
    u1: torch.Tensor
    z2: torch.Tensor
    u2: torch.Tensor
    rho: float


def _initial_state(prob: _TVProblem, rho: float | None) -> _ADMMState:
    """Start at ``x = b`` with ``z = K x`` and zero duals; ``rho`` default ``sqrt(μ max(β, 2γ))``."""
    mu, beta, gamma, pairs = prob.mu, prob.beta, prob.gamma, prob.pairs
    H, W = prob.b.shape[-2:]
    rho_ = float(rho) if rho is not None else math.sqrt(mu * max(beta, 2 * gamma, 1e-8 * mu))
    x = prob.b.clone()
    g = _grad(x)
    z2 = torch.stack([g[c] - g[l] for c, l in pairs]) if pairs else g.new_zeros((0, 2, H, W))
    return _ADMMState(x=x, g=g, z1=g.clone(), u1=torch.zeros_like(g), z2=z2, u2=torch.zeros_like(z2), rho=rho_)


def _admm_step(prob: _TVProblem, st: _ADMMState):
    """One ADMM iteration in place: exact x-update, shrinkage z-updates, dual updates.

    Returns the previous ``z1, z2`` and ``gp`` (the channel-pair gradient differences of the new x),
    which :func:`_residuals` needs.
    """
    rho_, pairs = st.rho, prob.pairs
    rhs = prob.mu * prob.PHb + rho_ * prob.DH(st.z1 - st.u1)
    if pairs:
        q = prob.DH(st.z2 - st.u2)                                 # (n_pairs, H, W) spectra
        for p_idx, (c, l) in enumerate(pairs):
            rhs[c] = rhs[c] + rho_ * q[p_idx]
            rhs[l] = rhs[l] - rho_ * q[p_idx]
    st.x = torch.fft.ifft2(prob.solve(rhs, rho_)).real
    st.g = g = _grad(st.x)
    z1_old, z2_old = st.z1, st.z2
    st.z1 = _shrink(g + st.u1, prob.beta / rho_)
    st.u1 = st.u1 + g - st.z1
    if pairs:
        gp = torch.stack([g[c] - g[l] for c, l in pairs])
        st.z2 = _shrink(gp + st.u2, 2 * prob.gamma / rho_)
        st.u2 = st.u2 + gp - st.z2
    else:
        gp = st.z2
    return z1_old, z2_old, gp


def _residuals(prob: _TVProblem, st: _ADMMState, gp, z1_old, z2_old, res_tol: float) -> tuple[float, float, bool]:
    """Primal ``Kx - z`` and dual ``ρ Kᵀ(z - z_old)`` residual norms (Boyd et al. 2011, eq. 3.12-3.13),
    and whether both are below ``res_tol`` times their scales."""
    g, z1, z2, rho_ = st.g, st.z1, st.z2, st.rho
    r_p = math.sqrt(float(((g - z1) ** 2).sum() + ((gp - z2) ** 2).sum()))
    r_d = rho_ * float(torch.linalg.vector_norm(_K_T(z1 - z1_old, z2 - z2_old, prob.pairs)))
    scale_p = max(math.sqrt(float((g**2).sum() + (gp**2).sum())),
                  math.sqrt(float((z1**2).sum() + (z2**2).sum())), 1e-300)
    scale_d = max(rho_ * float(torch.linalg.vector_norm(_K_T(st.u1, st.u2, prob.pairs))), 1e-300)
    res_ok = r_p <= res_tol * scale_p + 1e-12 and r_d <= res_tol * scale_d + 1e-12
    return r_p, r_d, res_ok


def _rebalance_rho(st: _ADMMState, r_p: float, r_d: float) -> None:
    """Residual balancing (Boyd et al. 2011, Sec. 3.4.1): ρ x/÷ 2 when one residual exceeds 10x the other."""
    if r_p > 10 * r_d and st.rho < 1e12:
        st.rho *= 2.0
        st.u1, st.u2 = st.u1 / 2.0, st.u2 / 2.0
    elif r_d > 10 * r_p and st.rho > 1e-12:
        st.rho /= 2.0
        st.u1, st.u2 = st.u1 * 2.0, st.u2 * 2.0


def tv_psf_map(image, psf_map, radius_px: float | None = None, n_azimuths: int | None = None,
               **tv_kwargs) -> torch.Tensor:
    """Global cross-channel TV with the PSF at one field radius (default: half the corner radius),
    honouring its rotation: one TV solve per sampled azimuth θ_j with the PSF rotated to θ_j, the
    results blended with the periodic angular weights of :meth:`recon.psfmap.PSFMap.pieces`. For a
    rotationally symmetric map (``n_azimuths() == 1``) this is one plain :func:`tv_deconvolve`.
    ``image`` (C, H, W); keyword arguments as :func:`tv_deconvolve`."""
    from ..psfmap import angular_weight

    image, _ = _check(image, psf_map.psfs[0])
    H, W = image.shape[-2:]
    if radius_px is None:
        cx, cy = psf_map.centre_xy_px
        radius_px = 0.5 * max(math.hypot(x - cx, y - cy) for x in (0, W - 1) for y in (0, H - 1))
    n = psf_map.n_azimuths() if n_azimuths is None else int(n_azimuths)
    if n == 1:
        return tv_deconvolve(image, torch.as_tensor(psf_map.psf_at(radius_px)), **tv_kwargs).image
    theta = psf_map.azimuth_grid((H, W))
    out = torch.zeros_like(image)
    for j in range(n):
        psf = torch.as_tensor(psf_map.psf_at(radius_px, 2 * math.pi * j / n))
        w = torch.as_tensor(angular_weight(theta, j, n), dtype=image.dtype)
        out += w * tv_deconvolve(image, psf, **tv_kwargs).image
    return out
