"""Classical baselines of the supplement: Wiener and cross-channel TV deconvolution, globally, per
tile or per radial ring (:mod:`recon.baselines.rings`).

Ring variants: each ring's polar patch is deconvolved with the ring's mid-radius PSF transposed
(radial axis along the rows, see :mod:`recon.psfmap`); the disc with the PSF at half its radius.
"""

from __future__ import annotations

import numpy as np
import torch

from ..psfmap import PSFMap
from .rings import RingLayout, blend_tiles, process_rings, ring_layout, unwrap_ring, wrap_ring
from .tv import TVResult, tv_deconvolve, tv_objective, tv_psf_map
from .wiener import (WienerDeconvolution, fit_wiener_gamma, psf2otf, wiener_deconvolve, wiener_psf_map,
                     wiener_tiles)

__all__ = ["psf2otf", "wiener_deconvolve", "WienerDeconvolution", "wiener_psf_map", "wiener_tiles",
           "fit_wiener_gamma", "tv_deconvolve", "tv_psf_map", "tv_objective", "TVResult", "RingLayout", "ring_layout",
           "process_rings", "unwrap_ring", "wrap_ring", "blend_tiles", "ring_psfs", "wiener_rings", "tv_rings"]


def ring_psfs(psf_map: PSFMap, layout: RingLayout) -> list[np.ndarray]:
    """PSF per region: [the disc's PSF at half its radius, the mid-radius PSF transposed for each
    polar ring] (each region's PSF at the middle of its radial span)."""
    e = layout.edges_px
    out = [psf_map.psf_at(0.5 * e[0])]
    for k in range(1, layout.n_rings + 1):
        out.append(np.ascontiguousarray(np.swapaxes(psf_map.psf_at(0.5 * (e[k - 1] + e[k])), -1, -2)))
    return out


def _ring_fn(psf_map, layout, deconv):
    psfs = ring_psfs(psf_map, layout)

    def fn(patch, k):
        return deconv(torch.as_tensor(patch), torch.as_tensor(psfs[k])).numpy()

    return fn


def wiener_rings(image, psf_map: PSFMap, gamma=1e-3, layout: RingLayout | None = None) -> np.ndarray:
    """Wiener per radial ring. ``image`` (C, H, W); returns (C, H, W) float64."""
    img = np.asarray(image, dtype=np.float64)
    layout = layout or ring_layout(img.shape[1:], centre_xy_px=psf_map.centre_xy_px, psf_map=psf_map)
    return process_rings(img, layout, _ring_fn(psf_map, layout, lambda p, h: wiener_deconvolve(p, h, gamma)))


def tv_rings(image, psf_map: PSFMap, layout: RingLayout | None = None, **tv_kwargs) -> np.ndarray:
    """Cross-channel TV per radial ring (keyword arguments as :func:`tv_deconvolve`)."""
    img = np.asarray(image, dtype=np.float64)
    layout = layout or ring_layout(img.shape[1:], centre_xy_px=psf_map.centre_xy_px, psf_map=psf_map)
    return process_rings(img, layout, _ring_fn(psf_map, layout, lambda p, h: tv_deconvolve(p, h, **tv_kwargs).image))
