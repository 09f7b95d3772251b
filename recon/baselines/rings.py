"""Patch-based processing on radial rings (supplement Sec. 3, after Yue et al. 2015) and on tiles.

The blur of a rotationally symmetric lens depends on field radius, and off axis it is oriented
along the radial direction. Unwrapping a ring ``[r_a, r_b]`` to a polar patch (rows = radius, one
sample per pixel; columns = angle, one sample per pixel of arc at the ring's mid radius) makes the
blur nearly shift-invariant inside the patch: every PSF of the ring becomes the +x PSF with its x
axis along the rows (``psf.T``, see :mod:`recon.psfmap`). The central disc ``r < r_0`` is kept round:
it is processed as a Cartesian square patch (its blur barely varies) and cut out as a disc.

Steps (:func:`process_rings`):

1. layout: disc edge ``r_0`` and ring edges ``r_1 < ... < r_K`` (the last reaching the farthest
   corner); each region is extended by ``overlap_px`` into its neighbours for blending and by
   ``context_px`` more so that processing (e.g. deconvolution) sees the content around it. Given a
   PSF map, :func:`ring_layout` sizes the context from the PSFs' support (the radius holding 99 % of
   |psf|, :meth:`recon.psfmap.PSFMap.support_radius_px`), so a wide kernel sees all the content it
   blurred in; the angular wrap-around padding (``angular_pad_px``) is the same width;
2. unwrap each ring by cubic-spline interpolation (:func:`scipy.ndimage.map_coordinates`);
   the angular axis is periodic and processing sees it wrap-padded;
3. process each patch; 4. wrap back by cubic interpolation of the processed patch at every pixel's
   (r, θ); 5. stitch with raised-cosine radial weights that form a partition of unity over each
   overlap band (ring width >= 2·overlap keeps the bands apart), so the seams are smooth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["RingLayout", "ring_layout", "unwrap_ring", "wrap_ring", "ring_weights", "process_rings",
           "blend_tiles", "ANGULAR_PAD", "CONTEXT_ENERGY"]

#: default (and minimum) columns of wrap-around added on each side of a polar patch.
ANGULAR_PAD = 8
#: share of |psf| inside the radius that sizes the context of a layout made from a PSF map.
CONTEXT_ENERGY = 0.99


@dataclass(frozen=True)
class RingLayout:
    """Disc + rings of an image.

    Attributes
    ----------
    shape : (H, W)
    centre_xy_px : (cx, cy), pixel coordinates (x = column).
    edges_px : (r_0, ..., r_K), r_0 = disc radius, r_K >= distance to the farthest corner.
    overlap_px : half-width of each blending band.
    context_px : extra radial context around each region given to the processing.
    angular_pad_px : wrap-around columns on each side of a polar patch (default: context_px, >= 8).
    """

    shape: tuple[int, int]
    centre_xy_px: tuple[float, float]
    edges_px: tuple[float, ...]
    overlap_px: float = 6.0
    context_px: float = 12.0
    angular_pad_px: int | None = None

    def __post_init__(self):
        if self.angular_pad_px is None:
            object.__setattr__(self, "angular_pad_px", max(ANGULAR_PAD, int(math.ceil(self.context_px))))
        e = np.asarray(self.edges_px, dtype=np.float64)
        if e.ndim != 1 or len(e) < 2 or e[0] <= 0 or np.any(np.diff(e) <= 0):
            raise ValueError(f"RingLayout: edges_px must be positive and increasing with >= 2 entries, got {self.edges_px}")
        if self.overlap_px < 0 or self.context_px < 0:
            raise ValueError("RingLayout: overlap_px and context_px must be >= 0")
        if np.any(np.diff(e) < 2 * self.overlap_px):
            raise ValueError(f"RingLayout: every ring must be at least 2*overlap_px = {2 * self.overlap_px} wide, "
                             f"got widths {np.diff(e)}; use fewer rings or a smaller overlap")
        if e[0] < self.overlap_px:
            raise ValueError(f"RingLayout: disc radius {e[0]} must be >= overlap_px {self.overlap_px}")

    @property
    def n_rings(self) -> int:
        return len(self.edges_px) - 1

    def radius_grid(self) -> np.ndarray:
        H, W = self.shape
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
        return np.hypot(xx - self.centre_xy_px[0], yy - self.centre_xy_px[1])

    def ring_span(self, k: int) -> tuple[float, float]:
        """Radial span [r_a, r_b] of ring k (1-based) patch, overlap and context included."""
        a = self.edges_px[k - 1] - self.overlap_px - self.context_px
        b = self.edges_px[k] + self.overlap_px + self.context_px
        return max(a, 0.0), b

    def n_angles(self, k: int) -> int:
        """Angular samples of ring k: one per pixel of arc at the ring's mid radius."""
        rm = 0.5 * (self.edges_px[k - 1] + self.edges_px[k])
        return max(int(math.ceil(2 * math.pi * rm)), 16)


def ring_layout(shape: tuple[int, int], n_rings: int = 3, disc_fraction: float = 0.25,
                centre_xy_px: tuple[float, float] | None = None, overlap_px: float = 6.0,
                context_px: float | None = None, psf_map=None) -> RingLayout:
    """Equal-width rings from a disc of ``disc_fraction`` x the corner radius out to the corner.

    ``context_px`` None: 12 px, or the PSF map's support radius (:data:`CONTEXT_ENERGY` of |psf|)
    when that is larger and ``psf_map`` is given."""
    if context_px is None:
        context_px = 12.0 if psf_map is None else max(float(math.ceil(psf_map.support_radius_px(CONTEXT_ENERGY))),
                                                      12.0)
    H, W = shape
    cx, cy = centre_xy_px if centre_xy_px is not None else ((W - 1) / 2.0, (H - 1) / 2.0)
    r_max = max(math.hypot(x - cx, y - cy) for x in (0, W - 1) for y in (0, H - 1)) + 1.0
    edges = tuple(np.linspace(disc_fraction * r_max, r_max, n_rings + 1).tolist())
    # small images: shrink the blending band so that each ring keeps >= 2 overlaps of width
    overlap_px = min(overlap_px, 0.5 * min(np.diff(edges).min(), edges[0]))
    return RingLayout((H, W), (cx, cy), edges, overlap_px, context_px)


def _spline(image: np.ndarray) -> np.ndarray:
    from scipy import ndimage

    return np.stack([ndimage.spline_filter(c, order=3, mode="mirror") for c in image])


def unwrap_ring(image: np.ndarray, layout: RingLayout, k: int, coeffs: np.ndarray | None = None) -> np.ndarray:
    """Polar patch (C, n_r, n_θ) of ring ``k`` (1-based): row i at radius r_a + i, column j at angle
    2πj/n_θ measured from +x toward +y (rows)."""
    from scipy import ndimage

    coeffs = _spline(image) if coeffs is None else coeffs
    ra, rb = layout.ring_span(k)
    r = ra + np.arange(int(math.ceil(rb - ra)) + 1, dtype=np.float64)
    th = 2 * np.pi * np.arange(layout.n_angles(k)) / layout.n_angles(k)
    R, T = np.meshgrid(r, th, indexing="ij")
    cx, cy = layout.centre_xy_px
    coords = np.stack([cy + R * np.sin(T), cx + R * np.cos(T)])
    return np.stack([ndimage.map_coordinates(c, coords, order=3, mode="mirror", prefilter=False) for c in coeffs])


def wrap_ring(patch: np.ndarray, layout: RingLayout, k: int, mask: np.ndarray) -> np.ndarray:
    """Resample polar ``patch`` (C, n_r, n_θ) of ring ``k`` back onto the pixels where ``mask``;
    returns (C, n_pixels)."""
    from scipy import ndimage

    H, W = layout.shape
    yy, xx = np.nonzero(mask)
    cx, cy = layout.centre_xy_px
    r = np.hypot(xx - cx, yy - cy)
    th = np.mod(np.arctan2(yy - cy, xx - cx), 2 * np.pi)
    ra, _ = layout.ring_span(k)
    n_t = patch.shape[-1]
    P = min(layout.angular_pad_px, n_t)
    padded = np.concatenate([patch[..., -P:], patch, patch[..., :P]], axis=-1)
    coords = np.stack([r - ra, th / (2 * np.pi) * n_t + P])
    return np.stack([ndimage.map_coordinates(c, coords, order=3, mode="mirror") for c in padded])


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * t)


def ring_weights(layout: RingLayout, radius: np.ndarray | None = None) -> list[np.ndarray]:
    """Blending weights [disc, ring 1, ..., ring K] at ``radius`` (default: every pixel).

    ``s_k(r)`` rises from 0 to 1 across ``[r_k - overlap, r_k + overlap]``; disc = 1 - s_0,
    ring k = s_{k-1} (1 - s_k), last ring = s_{K-1}: they sum to 1 exactly.
    """
    r = layout.radius_grid() if radius is None else np.asarray(radius, dtype=np.float64)
    ov = max(layout.overlap_px, 1e-9)
    e = layout.edges_px
    s = [_smoothstep((r - (e[k] - ov)) / (2 * ov)) for k in range(layout.n_rings)]
    w = [1.0 - s[0]]
    for k in range(1, layout.n_rings):
        w.append(s[k - 1] * (1.0 - s[k]))
    w.append(s[-1])
    return w


Process = Callable[[np.ndarray, int], np.ndarray]


def process_rings(image, layout: RingLayout, fn: Process | None = None) -> np.ndarray:
    """Unwrap ``image`` (C, H, W) into disc + ring patches, apply ``fn(patch, region)`` (region 0 =
    Cartesian disc patch, k >= 1 = polar ring patch, wrap-padded by ``layout.angular_pad_px``
    columns on each side), wrap back and stitch. ``fn=None`` is the identity (unwrap -> wrap round trip)."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 3 or tuple(img.shape[1:]) != tuple(layout.shape):
        raise ValueError(f"process_rings: image must be (C, {layout.shape[0]}, {layout.shape[1]}), got {img.shape}")
    fn = fn or (lambda p, k: p)
    coeffs = _spline(img)
    weights = ring_weights(layout)
    out = np.zeros_like(img)
    H, W = layout.shape
    cx, cy = layout.centre_xy_px
    # disc: a Cartesian square around the centre
    half = layout.edges_px[0] + layout.overlap_px + layout.context_px
    y0, y1 = max(int(math.floor(cy - half)), 0), min(int(math.ceil(cy + half)) + 1, H)
    x0, x1 = max(int(math.floor(cx - half)), 0), min(int(math.ceil(cx + half)) + 1, W)
    disc = np.asarray(fn(img[:, y0:y1, x0:x1].copy(), 0), dtype=np.float64)
    out[:, y0:y1, x0:x1] += weights[0][y0:y1, x0:x1] * disc
    for k in range(1, layout.n_rings + 1):
        mask = weights[k] > 0
        if not mask.any():
            continue
        patch = unwrap_ring(img, layout, k, coeffs)
        P = min(layout.angular_pad_px, patch.shape[-1])
        padded = np.concatenate([patch[..., -P:], patch, patch[..., :P]], axis=-1)
        done = np.asarray(fn(padded, k), dtype=np.float64)[..., P:-P]
        out[:, mask] += weights[k][mask] * wrap_ring(done, layout, k, mask)
    return out


def _tile_starts(n: int, tile: int, step: int) -> list[int]:
    if n <= tile:
        return [0]
    starts = list(range(0, n - tile, step)) + [n - tile]
    return sorted(set(starts))


def _ramp(n: int, at_start: bool, at_end: bool, ov: int) -> np.ndarray:
    w = np.ones(n)
    if ov > 0:
        t = _smoothstep((np.arange(ov) + 0.5) / ov)
        if not at_start:
            w[:ov] = t
        if not at_end:
            w[-ov:] = t[::-1]
    return w


def blend_tiles(image, fn, tile_px: int = 64, overlap_px: int = 16):
    """Apply ``fn(tile, y0, x0)`` to overlapping square tiles of ``image`` (C, H, W) and blend them
    with raised-cosine ramps over the overlaps, normalised by the summed weights."""
    import torch

    is_t = torch.is_tensor(image)
    img = image if is_t else torch.as_tensor(np.asarray(image, dtype=np.float64))
    if not 0 <= overlap_px < tile_px:
        raise ValueError(f"blend_tiles: need 0 <= overlap_px < tile_px, got {overlap_px}, {tile_px}")
    H, W = img.shape[-2:]
    step = tile_px - overlap_px
    out = torch.zeros_like(img)
    wsum = torch.zeros((H, W), dtype=img.dtype)
    ys, xs = _tile_starts(H, tile_px, step), _tile_starts(W, tile_px, step)
    for y0 in ys:
        for x0 in xs:
            th, tw = min(tile_px, H - y0), min(tile_px, W - x0)
            wy = _ramp(th, y0 == 0, y0 + th >= H, min(overlap_px, th // 2))
            wx = _ramp(tw, x0 == 0, x0 + tw >= W, min(overlap_px, tw // 2))
            w = torch.as_tensor(np.outer(wy, wx), dtype=img.dtype)
            res = torch.as_tensor(fn(img[..., y0:y0 + th, x0:x0 + tw], y0, x0), dtype=img.dtype)
            out[..., y0:y0 + th, x0:x0 + tw] += w * res
            wsum[y0:y0 + th, x0:x0 + tw] += w
    out = out / wsum
    return out if is_t else out.numpy()
