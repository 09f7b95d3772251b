"""PSNR / SSIM of reconstructions (scikit-image metrics), on linear and on sRGB-encoded images.

Conventions (stated in every table):

- images are (H, W, 3) float; the estimate is clipped to [0, 1] first (a camera image cannot leave
  that range; clipping is also what a PNG export does); the ground truth is in [0, 1];
- ``data_range = 1.0`` for both linear and sRGB-encoded images;
- SSIM: :func:`skimage.metrics.structural_similarity` with ``channel_axis=-1``, K1 = 0.01,
  K2 = 0.03, reported twice: ``ssim_*`` with skimage's default 7x7 uniform window (sample
  covariance), ``ssim_*_gauss`` with the 11x11 Gaussian window, σ = 1.5, of the released code's
  metric (``Train/util/metrics.py``; ``gaussian_weights=True, sigma=1.5,
  use_sample_covariance=False``). Per-zone SSIM uses the 7x7 window;
- per field zone (:func:`field_zones`): PSNR from the zone's MSE, SSIM as the mean of the SSIM map
  over the zone's pixels. Zones are annuli of normalised field radius ρ = r / r_corner.
"""

from __future__ import annotations

import numpy as np
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from .color import srgb_encode

__all__ = ["DATA_RANGE", "image_metrics", "ssim_gaussian", "field_zones", "zone_metrics", "psnr", "DEFAULT_ZONES"]

DATA_RANGE = 1.0
#: zone edges in normalised field radius: centre [0, 1/3), mid [1/3, 2/3), edge [2/3, 1].
DEFAULT_ZONES = {"centre": (0.0, 1 / 3), "mid": (1 / 3, 2 / 3), "edge": (2 / 3, 1.0 + 1e-9)}


def _prep(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"estimate has shape {pred.shape} but ground truth {gt.shape}; they must match")
    if not np.all(np.isfinite(pred)):
        raise ValueError("estimate contains NaN/inf")
    return np.clip(pred, 0.0, 1.0), np.clip(gt, 0.0, 1.0)


def psnr(pred, gt) -> float:
    p, g = _prep(pred, gt)
    return float(peak_signal_noise_ratio(g, p, data_range=DATA_RANGE))


def image_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """``psnr_*, ssim_*, ssim_*_gauss`` (``*`` = linear, srgb) of ``pred`` vs ``gt`` (H, W, 3)."""
    p, g = _prep(pred, gt)
    out = {}
    for space, (a, b) in (("linear", (p, g)), ("srgb", (srgb_encode(p), srgb_encode(g)))):
        out[f"psnr_{space}"] = float(peak_signal_noise_ratio(b, a, data_range=DATA_RANGE))
        out[f"ssim_{space}"] = float(structural_similarity(b, a, data_range=DATA_RANGE, channel_axis=-1))
        out[f"ssim_{space}_gauss"] = ssim_gaussian(a, b)
    return out


def ssim_gaussian(pred, gt) -> float:
    """SSIM with the released code's window: Gaussian 11x11 (skimage truncates at 3.5σ: 2·⌊3.5·1.5+0.5⌋+1
    = 11), σ = 1.5, population covariance; inputs already clipped, data_range 1."""
    return float(structural_similarity(gt, pred, data_range=DATA_RANGE, channel_axis=-1, gaussian_weights=True,
                                       sigma=1.5, use_sample_covariance=False))


def field_zones(shape: tuple[int, int], centre_xy_px=None, zones=DEFAULT_ZONES) -> dict[str, np.ndarray]:
    """Boolean masks of the field zones (normalised radius annuli) of an (H, W) image."""
    H, W = shape
    cx, cy = centre_xy_px if centre_xy_px is not None else ((W - 1) / 2, (H - 1) / 2)
    yy, xx = np.mgrid[0:H, 0:W]
    r = np.hypot(xx - cx, yy - cy)
    rho = r / max(np.hypot(x - cx, y - cy) for x in (0, W - 1) for y in (0, H - 1))
    return {name: (rho >= a) & (rho < b) for name, (a, b) in zones.items()}


def zone_metrics(pred, gt, masks: dict[str, np.ndarray], space: str = "linear") -> dict[str, float]:
    """Per zone ``psnr_<zone>`` and ``ssim_<zone>`` in ``space`` ("linear" or "srgb")."""
    p, g = _prep(pred, gt)
    if space == "srgb":
        p, g = srgb_encode(p), srgb_encode(g)
    _, smap = structural_similarity(g, p, data_range=DATA_RANGE, channel_axis=-1, full=True)
    smap = smap.mean(axis=-1)
    out = {}
    for name, m in masks.items():
        if not m.any():
            continue
        mse = float(np.mean((p[m] - g[m]) ** 2))
        out[f"psnr_{name}"] = float(10 * np.log10(DATA_RANGE**2 / max(mse, 1e-30)))
        out[f"ssim_{name}"] = float(smap[m].mean())
    return out
