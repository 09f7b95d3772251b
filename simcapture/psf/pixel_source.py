r"""Exact cell means of a texel image: the fast path's source integrated over its sub-grid cells.

The traced display is a texture of square texels read with ``filter_type=nearest`` (``scenes/lcd.xml``): the
radiance is constant on each texel. A film (sub-)pixel cell sees the texels under its preimage on the panel; the
fast path's convolution (:mod:`simcapture.psf.svconv`, kernels splatted with the sub-pixel tent of
:func:`~simcapture.psf.maps.splat_bilinear`) is exact for a source that is constant on each cell, when that
constant is the source's **mean over the cell** (the tent is the source cell's box convolved with the target
cell's box). Point samples of a bilinear interpolant are not that mean (an error of first order in the texel
contrast within a cell, ``supersample`` 2 -> 3 moved the 180x120 capture by 0.65 %); the mean is computed here
exactly.

Method: the integral image ``S(v, u) = ∫₀^v ∫₀^u f`` of a piecewise-constant image is bilinear within each texel,
so bilinear interpolation of ``S`` sampled at texel corners is exact anywhere, and a box's integral is the
difference of ``S`` at its four corners (Crow 1984, "Summed-area tables for texture mapping", SIGGRAPH).
A cell's preimage (a near-square quadrilateral under the lens' smooth inverse distortion) is replaced by the
axis-aligned box with its centre, its area and the aspect of its extents along the texel axes: exact for an
unrotated panel up to the distortion's curvature across one cell.

Units: texel coordinates ``u`` (columns, 0 at the left edge, ``w`` at the right) and ``v`` (rows, 0 at the top);
means are in the image's own unit.
"""

from __future__ import annotations

import numpy as np

__all__ = ["integral_image", "box_means", "cell_boxes", "box_taps", "tap_means"]


def integral_image(img: np.ndarray) -> np.ndarray:
    """``(h + 1, w + 1)`` summed-area table ``S[i, j] = img[:i, :j].sum()`` (float64) of an ``(h, w)`` image."""
    a = np.asarray(img, dtype=np.float64)
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"img: expected a non-empty (h, w) image, got shape {a.shape}")
    S = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    S[1:, 1:] = np.cumsum(np.cumsum(a, axis=0), axis=1)
    return S


def _axis_cells(x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel index and fraction ``(i, x - i)`` of coordinates ``x`` along an axis of ``n`` texels (clipped to
    ``[0, n]``; the last texel holds ``x = n``)."""
    x = np.clip(x, 0.0, n)
    i = np.minimum(x.astype(np.int64), max(n - 1, 0))
    return i, x - i


def _integral_cells(S: np.ndarray, vi: tuple, uj: tuple) -> np.ndarray:
    """``S`` bilinear at the points of :func:`_axis_cells` ``vi = (i, fv)`` (rows) and ``uj = (j, fu)`` (columns)."""
    (i, fv), (j, fu) = vi, uj
    w = S.shape[1] - 1
    flat = S.ravel()
    k = i * (w + 1) + j                                       # flat index of the cell's top-left corner
    top = flat.take(k) * (1 - fu) + flat.take(k + 1) * fu
    bottom = flat.take(k + w + 1) * (1 - fu) + flat.take(k + w + 2) * fu
    return top + (bottom - top) * fv


def box_means(S: np.ndarray, u0, u1, v0, v1) -> np.ndarray:
    """Means of the image of integral image ``S`` (:func:`integral_image`) over the boxes ``[u0, u1] x [v0, v1]``
    (texel coordinates, ``u0 < u1``, ``v0 < v1``); the parts of a box outside the image count as 0."""
    u0, u1, v0, v1 = (np.asarray(x, dtype=np.float64) for x in (u0, u1, v0, v1))
    area = (u1 - u0) * (v1 - v0)
    if np.any(~(area > 0)):
        raise ValueError("box_means: every box needs u0 < u1 and v0 < v1 (finite texel coordinates)")
    h, w = S.shape[0] - 1, S.shape[1] - 1
    a0, a1, b0, b1 = _axis_cells(u0, w), _axis_cells(u1, w), _axis_cells(v0, h), _axis_cells(v1, h)  # each edge once
    tot = _integral_cells(S, b1, a1) - _integral_cells(S, b0, a1) - _integral_cells(S, b1, a0) + _integral_cells(S, b0, a0)
    return tot / area


def cell_boxes(u_corner: np.ndarray, v_corner: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned stand-ins ``(u0, u1, v0, v1)`` ``(n, m)`` for the cells of a ``(n + 1, m + 1)`` corner lattice.

    ``u_corner, v_corner``: texel coordinates of the cell corners (lattice ``[row, col]``). Each cell's box has the
    centre of its four corners, the area ``|a x b|`` of its mid-edge vectors ``a`` (along the lattice columns) and
    ``b`` (along the rows), and sides in the ratio of its extents ``|a_u| + |b_u|`` and ``|a_v| + |b_v|``: the
    cell itself when it is a texel-aligned rectangle, an equal-area square when it is turned by 45°.
    """
    u, v = np.asarray(u_corner, dtype=np.float64), np.asarray(v_corner, dtype=np.float64)
    if u.shape != v.shape or u.ndim != 2 or min(u.shape) < 2:
        raise ValueError(f"u_corner, v_corner: expected equal (n + 1, m + 1) lattices, got {u.shape} and {v.shape}")

    def parts(c):
        c00, c01, c10, c11 = c[:-1, :-1], c[:-1, 1:], c[1:, :-1], c[1:, 1:]
        return (c00 + c01 + c10 + c11) / 4, (c01 + c11 - c00 - c10) / 2, (c10 + c11 - c00 - c01) / 2

    uc, au, bu = parts(u)
    vc, av, bv = parts(v)
    area = np.abs(au * bv - av * bu)
    ext_u, ext_v = np.abs(au) + np.abs(bu), np.abs(av) + np.abs(bv)
    ratio = np.divide(ext_u, ext_v, out=np.ones_like(ext_u), where=ext_v > 0)
    half_u, half_v = np.sqrt(area * ratio) / 2, np.sqrt(area / ratio) / 2
    return uc - half_u, uc + half_u, vc - half_v, vc + half_v


def box_taps(u0, u1, v0, v1, shape: tuple[int, int], max_taps: int = 16) -> tuple[np.ndarray, np.ndarray] | None:
    """The texels under each box ``[u0, u1] x [v0, v1]`` (texel coordinates) of an ``(h, w)`` image and their
    shares of the box: ``(flat, share)``, each ``(T, n)``, such that the box's mean (:func:`box_means`, the parts
    outside the image counting 0) is ``sum_t share[t] * img.ravel()[flat[t]]`` (:func:`tap_means`).

    The direct form of the same integral (the overlap area of box and texel, divided by the box's area): ``T`` is
    the product of the most texels a box covers along each axis, e.g. 4 for boxes at most one texel wide. It needs
    no summed-area table, and the taps serve every image of the grid (e.g. each band's radiance). ``None`` when
    more than ``max_taps`` would be needed (boxes much larger than a texel: :func:`box_means` is then cheaper).
    """
    h, w = (int(v) for v in shape)
    u0, u1, v0, v1 = (np.asarray(x, dtype=np.float64).ravel() for x in (u0, u1, v0, v1))
    area = (u1 - u0) * (v1 - v0)
    if np.any(~(area > 0)):
        raise ValueError("box_taps: every box needs u0 < u1 and v0 < v1 (finite texel coordinates)")

    def axis(x0, x1, n, k):
        lo = np.floor(x0)
        idx, share = [], []
        for a in range(max(1, k)):
            t = lo + a                                          # texel t covers [t, t + 1)
            ov = np.clip(np.minimum(x1, t + 1.0) - np.maximum(x0, t), 0.0, None)
            ov[(t < 0) | (t > n - 1)] = 0.0
            idx.append(np.clip(t, 0, n - 1).astype(np.int64))
            share.append(ov)
        return idx, share

    nu = int(np.max(np.ceil(u1) - np.floor(u0))) if u0.size else 1
    nv = int(np.max(np.ceil(v1) - np.floor(v0))) if v0.size else 1
    if nu * nv > max_taps:
        return None
    ju, su = axis(u0, u1, w, nu)
    iv, sv = axis(v0, v1, h, nv)
    flat = np.empty((len(iv) * len(ju), u0.size), dtype=np.int64)
    share = np.empty((len(iv) * len(ju), u0.size))
    for b, (i, s_v) in enumerate(zip(iv, sv)):
        for a, (j, s_u) in enumerate(zip(ju, su)):
            np.add(i * w, j, out=flat[b * len(ju) + a])
            np.multiply(s_v, s_u, out=share[b * len(ju) + a])
    share /= area
    return flat, share


def tap_means(img: np.ndarray, flat: np.ndarray, share: np.ndarray) -> np.ndarray:
    """The box means ``sum_t share[t] * img.ravel()[flat[t]]`` of :func:`box_taps` (float64)."""
    src = np.asarray(img).ravel()
    out = share[0] * src.take(flat[0])
    for t in range(1, flat.shape[0]):
        out += share[t] * src.take(flat[t])
    return out
