"""Spatially varying convolution: PSFs interpolated on polar rings, compressed to eigen-PSFs.

Image formation with a field-dependent PSF is the superposition

    E(x) = sum_j S(x_j) h(x - x_j ; x_j)                                   (1)

(``S``: source on the film grid, already mapped through distortion and scaled by the relative
illumination; ``h(. ; x_j)``: the PSF of a source at ``x_j``, a kernel on the pixel grid whose sum is
the energy it captures). Evaluated literally, (1) costs one kernel per pixel
(:func:`brute_force_sv_convolution`, the reference of the tests).

Choice and why
--------------
The lens is rotationally symmetric: the PSF depends on the field radius ``r`` and turns with the
azimuth ``phi``. We therefore interpolate PSFs on **polar rings** (Nagy & O'Leary 1998,
"Restoring images degraded by spatially variant blur", SIAM J. Sci. Comput. 19(4)):
nodes ``n`` sit on rings ``r_i`` (the traced field radii) at ``n_i ~ 2 pi r_i / arc`` azimuths,
each with the PSF of its ring *rotated to its azimuth*; a pixel's PSF is the blend of its (at most 4)
neighbouring nodes with piecewise-linear weights ``w_n(x)`` (hat in ``r`` times periodic hat in
``phi``). The weights are continuous and sum to one everywhere, so there are no seams, a constant
image through a shift-invariant PSF is reproduced exactly, and energy is conserved exactly
(``sum_x E = sum_j S_j * captured energy``). Then

    E = sum_n h_n * (w_n . S).                                             (2)

The node kernels are strongly correlated (rotations and slow radial change of one family), so (2)
is compressed by an SVD of the node-kernel bank ``h_n ~ sum_k a_nk u_k`` (eigen-PSFs,
Flicker & Rigaut 2005, JOSA A 22(3)):

    E = sum_k u_k * (c_k . S),   c_k(x) = sum_n a_nk w_n(x)                 (3)

which costs ``K`` FFT convolutions instead of ``n_nodes``; the truncation's relative Frobenius
residual is reported. Overlap-add patches would need the same blending to avoid seams and cost
more; a purely radial (unwrapped-ring) scheme resamples the image twice.

Pixel convention: array ``[row, col]``; position ``x = col - cx``, ``y = cy - row`` (y up, the
upright film read-out); azimuth ``phi = atan2(y, x)``. A kernel ``K[a, b]`` holds the energy that a
source pixel sends to the pixel ``(row + a - R, col + b - R)`` (scatter convention, i.e. ordinary
convolution ``E = S * K``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.fft as sfft
import scipy.sparse as sp

__all__ = [
    "PolarNodes",
    "polar_nodes",
    "node_weights",
    "LowRankSVPSF",
    "low_rank_operator",
    "brute_force_sv_convolution",
    "pixel_polar",
    "bin_kernels",
    "SplitSVPSF",
    "split_operator",
    "core_tail_window",
]


def pixel_polar(shape: tuple[int, int], center_px: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Radius (px) and azimuth (rad, y up) of every pixel centre of a ``shape`` grid.

    ``center_px`` is ``(cx, cy)``: the column and row (fractional) of the optical axis.
    """
    h, w = (int(s) for s in shape)
    cx, cy = center_px
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    x = cols - cx
    y = cy - rows
    return np.hypot(x, y), np.arctan2(y, x)


@dataclass(frozen=True)
class PolarNodes:
    """Interpolation nodes on polar rings.

    Attributes
    ----------
    ring_radii_px : (R,) increasing ring radii in pixels, ``ring_radii_px[0] == 0``.
    sectors : (R,) number of azimuths on each ring (1 on the axis ring).
    ring_of_node, angle_of_node : (N,) ring index and azimuth (rad) of each node.
    """

    ring_radii_px: np.ndarray
    sectors: np.ndarray
    ring_of_node: np.ndarray
    angle_of_node: np.ndarray

    @property
    def n_nodes(self) -> int:
        return int(self.ring_of_node.size)

    def first_node(self, ring: int) -> int:
        return int(np.sum(self.sectors[:ring]))


def polar_nodes(ring_radii_px, arc_spacing_px: float) -> PolarNodes:
    """Place ``max(1, ceil(2 pi r / arc_spacing_px))`` equally spaced azimuths on each ring.

    Parameters
    ----------
    ring_radii_px
        Strictly increasing ring radii in pixels, starting at 0 (the axis).
    arc_spacing_px
        Largest arc length between neighbouring nodes on a ring (pixels, > 0).
    """
    r = np.asarray(ring_radii_px, dtype=np.float64).ravel()
    if r.size < 1 or r[0] != 0.0 or np.any(np.diff(r) <= 0) or not np.all(np.isfinite(r)):
        raise ValueError(f"ring_radii_px must be finite, strictly increasing and start at 0, got {r.tolist()}")
    if not (np.isfinite(arc_spacing_px) and arc_spacing_px > 0):
        raise ValueError(f"arc_spacing_px must be a positive number of pixels, got {arc_spacing_px!r}")
    sectors = np.maximum(1, np.ceil(2.0 * np.pi * r / arc_spacing_px - 1e-9)).astype(np.int64)
    sectors[0] = 1
    ring_of_node = np.repeat(np.arange(r.size), sectors)
    angle_of_node = np.concatenate([2.0 * np.pi * np.arange(n) / n for n in sectors])
    return PolarNodes(r, sectors, ring_of_node, angle_of_node)


def node_weights(nodes: PolarNodes, shape: tuple[int, int], center_px: tuple[float, float]) -> sp.csr_matrix:
    """Sparse ``(H*W, N)`` partition-of-unity weights of the pixels on the nodes.

    Radial hat between neighbouring rings (clamped to the last ring beyond it) times a periodic hat
    in azimuth between the neighbouring nodes of each ring. Every row sums to 1.
    """
    rad, phi = pixel_polar(shape, center_px)
    rad = rad.ravel()
    phi = np.mod(phi.ravel(), 2.0 * np.pi)
    npix = rad.size
    rr = nodes.ring_radii_px
    nring = rr.size
    if nring == 1:
        i0 = np.zeros(npix, dtype=np.int64)
        t = np.zeros(npix)
    else:
        i0 = np.clip(np.searchsorted(rr, rad, side="right") - 1, 0, nring - 2)
        t = np.clip((rad - rr[i0]) / (rr[i0 + 1] - rr[i0]), 0.0, 1.0)
    first = np.concatenate([[0], np.cumsum(nodes.sectors)[:-1]])
    rows, cols, vals = [], [], []
    pix = np.arange(npix)
    for ring_idx, wr in ((i0, 1.0 - t), (np.minimum(i0 + 1, nring - 1), t)):
        n = nodes.sectors[ring_idx]
        s = phi * n / (2.0 * np.pi)
        j0 = np.floor(s).astype(np.int64) % n
        f = s - np.floor(s)
        j1 = (j0 + 1) % n
        single = n == 1
        for j, wa in ((j0, np.where(single, 1.0, 1.0 - f)), (j1, np.where(single, 0.0, f))):
            rows.append(pix)
            cols.append(first[ring_idx] + j)
            vals.append(wr * wa)
    w = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(npix, nodes.n_nodes))
    w.sum_duplicates()
    w.eliminate_zeros()
    return w


@dataclass
class LowRankSVPSF:
    """A prepared spatially varying PSF operator ``E = sum_k u_k * (c_k . S)`` (eq. 3).

    Attributes
    ----------
    eigen_psfs : (K, 2R+1, 2R+1) float64 eigen-PSFs ``u_k``.
    coeff_maps : (K, H, W) float64 coefficient maps ``c_k``.
    rel_residual : relative Frobenius residual of the node-kernel bank after truncation to rank K.
    n_nodes : number of interpolation nodes.
    """

    eigen_psfs: np.ndarray
    coeff_maps: np.ndarray
    rel_residual: float
    n_nodes: int
    info: dict = field(default_factory=dict)
    _otf_cache: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def rank(self) -> int:
        return int(self.eigen_psfs.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.coeff_maps.shape[1:])

    @property
    def half_px(self) -> int:
        return (self.eigen_psfs.shape[-1] - 1) // 2

    def warm(self, *, workers: int | None = None) -> None:
        """Compute (and cache, if small enough) the eigen-PSF transforms ahead of the first image."""
        h, w = self.shape
        r = self.half_px
        self._otf(sfft.next_fast_len(h + 2 * r, real=True), sfft.next_fast_len(w + 2 * r, real=True), workers)

    def apply(self, source: np.ndarray, *, workers: int | None = None) -> np.ndarray:
        """Blur ``source`` (H, W); returns the (H, W) result (energy leaving the grid is lost).

        One real FFT per eigen-PSF and per coefficient-weighted source, accumulated in the
        frequency domain, and a single inverse FFT.
        """
        src = np.asarray(source, dtype=np.float64)
        if src.shape != self.shape:
            raise ValueError(f"source: expected shape {self.shape}, got {src.shape}")
        if not np.all(np.isfinite(src)):
            raise ValueError("source contains NaN or Inf values")
        h, w = self.shape
        r = self.half_px
        fh = sfft.next_fast_len(h + 2 * r, real=True)
        fw = sfft.next_fast_len(w + 2 * r, real=True)
        otf = self._otf(fh, fw, workers)
        acc = None
        for k in range(self.rank):
            a = sfft.rfft2(self.coeff_maps[k] * src, s=(fh, fw), workers=workers)
            b = otf[k] if otf is not None else sfft.rfft2(self.eigen_psfs[k], s=(fh, fw), workers=workers)
            acc = a * b if acc is None else acc + a * b
        full = sfft.irfft2(acc, s=(fh, fw), workers=workers)
        return full[r:r + h, r:r + w]

    #: eigen-PSF transforms are cached when they take at most this many bytes (complex128)
    OTF_CACHE_BYTES = 256 * 2**20

    def _otf(self, fh: int, fw: int, workers):
        """Cached transforms of the eigen-PSFs (``None`` when too large to keep)."""
        nbytes = self.rank * fh * (fw // 2 + 1) * 16
        if nbytes > self.OTF_CACHE_BYTES:
            return None
        key = (fh, fw)
        if self._otf_cache is None or self._otf_cache[0] != key:
            self._otf_cache = (key, sfft.rfft2(self.eigen_psfs, s=(fh, fw), axes=(-2, -1), workers=workers))
        return self._otf_cache[1]


def low_rank_operator(node_kernels: np.ndarray, weights: sp.csr_matrix, shape: tuple[int, int], *,
                      rel_tol: float = 1e-3, max_rank: int | None = None) -> LowRankSVPSF:
    """Compress a node-kernel bank by SVD and build the coefficient maps (eq. 3).

    Parameters
    ----------
    node_kernels
        ``(N, 2R+1, 2R+1)`` kernel of each node (scatter convention).
    weights
        ``(H*W, N)`` partition-of-unity weights from :func:`node_weights`.
    rel_tol
        Keep the smallest rank whose relative Frobenius residual is ``<= rel_tol`` (0: full rank).
    max_rank
        Upper bound on the rank (``None``: no bound).
    """
    kern = np.asarray(node_kernels, dtype=np.float64)
    if kern.ndim != 3 or kern.shape[1] != kern.shape[2] or kern.shape[1] % 2 != 1:
        raise ValueError(f"node_kernels: expected (N, 2R+1, 2R+1), got shape {kern.shape}")
    n = kern.shape[0]
    if weights.shape != (shape[0] * shape[1], n):
        raise ValueError(f"weights: expected shape {(shape[0] * shape[1], n)}, got {weights.shape}")
    if not np.all(np.isfinite(kern)):
        raise ValueError("node_kernels contain NaN or Inf values")
    if not (0.0 <= rel_tol < 1.0):
        raise ValueError(f"rel_tol must be in [0, 1), got {rel_tol!r}")
    bank = kern.reshape(n, -1)
    gram = bank @ bank.T
    lam, vec = np.linalg.eigh(gram)
    order = np.argsort(lam)[::-1]
    lam = np.clip(lam[order], 0.0, None)
    vec = vec[:, order]
    total = float(lam.sum())
    if total <= 0.0:
        raise ValueError("node_kernels are all zero: no energy reaches the film")
    # residual after rank k: sqrt(sum_{i >= k} lam_i / total)
    tail = np.concatenate([np.cumsum(lam[::-1])[::-1], [0.0]])
    resid = np.sqrt(np.clip(tail / total, 0.0, None))
    positive = int(np.sum(lam > lam[0] * 1e-13))
    k = int(np.argmax(resid <= rel_tol)) if np.any(resid <= rel_tol) else positive
    k = max(1, min(k, positive))
    if max_rank is not None:
        k = max(1, min(k, int(max_rank)))
    v = vec[:, :k]
    u = (v.T @ bank) / np.sqrt(lam[:k])[:, None]       # (K, S^2) orthonormal eigen-PSFs
    a = bank @ u.T                                      # (N, K) node coefficients
    coeff = np.asarray(weights @ a).T.reshape(k, *shape)
    return LowRankSVPSF(u.reshape(k, *kern.shape[1:]), coeff, float(resid[k]), n,
                        info={"eigenvalues": lam[: min(lam.size, 64)].tolist()})


def brute_force_sv_convolution(source: np.ndarray, kernel_at: Callable[[float, float], np.ndarray],
                               center_px: tuple[float, float]) -> np.ndarray:
    """Reference for eq. (1): every source pixel scatters its own kernel ``kernel_at(r_px, phi)``.

    Slow (one kernel per pixel); for tests on small images only.
    """
    src = np.asarray(source, dtype=np.float64)
    h, w = src.shape
    rad, phi = pixel_polar(src.shape, center_px)
    k0 = np.asarray(kernel_at(0.0, 0.0))
    rk = (k0.shape[0] - 1) // 2
    out = np.zeros((h + 2 * rk, w + 2 * rk))
    for i in range(h):
        for j in range(w):
            if src[i, j] == 0.0:
                continue
            out[i:i + 2 * rk + 1, j:j + 2 * rk + 1] += src[i, j] * kernel_at(rad[i, j], phi[i, j])
    return out[rk:rk + h, rk:rk + w]


def bin_kernels(kernels: np.ndarray, factor: int) -> np.ndarray:
    """Sum kernels into coarse offsets ``D = round(d / factor)`` (odd ``factor``): ``(N, 2Rc+1, 2Rc+1)``.

    Light from a coarse block's centre that lands at fine offset ``d`` is assigned to the block at
    coarse offset ``D``; energy is conserved exactly, positions to within half a coarse pixel.
    """
    f = int(factor)
    if f < 1 or f % 2 != 1:
        raise ValueError(f"factor must be an odd positive integer, got {factor!r}")
    n, size, _ = kernels.shape
    r = (size - 1) // 2
    rc = int(np.floor(r / f + 0.5))
    d = np.arange(-r, r + 1)
    idx = np.floor(d / f + 0.5).astype(np.int64) + rc              # coarse index of each fine offset
    m = np.zeros((2 * rc + 1, size))
    m[idx, np.arange(size)] = 1.0
    return np.einsum("ia,nab,jb->nij", m, kernels, m)


@dataclass
class SplitSVPSF:
    """Core + tail spatially varying PSF: sharp core at full resolution, smooth tail on a coarse grid.

    The thin-plate lens' PSF is a sharp peak (a few pixels) on a wide, slowly varying tail (hundreds
    of pixels). One full-resolution operator would need FFTs of the image padded by the tail's
    width for every eigen-PSF. Split with a smooth window ``w(r)`` (1 inside, linear to 0 at
    ``core_half_px``): the core ``w·h`` is applied at full resolution with small FFTs; the tail
    ``(1-w)·h`` is binned ``factor x factor`` (:func:`bin_kernels`), applied to the block-summed source
    on the coarse grid and interpolated back (bilinear, divided by ``factor²``). Both parts use the
    same polar-ring interpolation; the split itself is exact, the tail is blurred by about one
    coarse pixel (``factor`` px), which a smooth tail does not notice.
    """

    core: LowRankSVPSF
    tail: LowRankSVPSF | None
    factor: int
    shape: tuple[int, int]

    @property
    def rank(self) -> int:
        return self.core.rank + (self.tail.rank if self.tail is not None else 0)

    @property
    def rel_residual(self) -> float:
        return max(self.core.rel_residual, self.tail.rel_residual if self.tail is not None else 0.0)

    @property
    def n_nodes(self) -> int:
        return self.core.n_nodes

    @property
    def info(self) -> dict:
        return self.core.info

    def warm(self, *, workers: int | None = None) -> None:
        self.core.warm(workers=workers)
        if self.tail is not None:
            self.tail.warm(workers=workers)

    def apply(self, source: np.ndarray, *, workers: int | None = None) -> np.ndarray:
        out = self.core.apply(source, workers=workers)
        if self.tail is None:
            return out
        from scipy import ndimage

        f = self.factor
        h, w = self.shape
        hc, wc = self.tail.shape
        src = np.zeros((hc * f, wc * f))
        src[:h, :w] = source
        coarse = src.reshape(hc, f, wc, f).sum(axis=(1, 3))
        tail_c = self.tail.apply(coarse, workers=workers) / (f * f)
        rows = (np.arange(h) - (f - 1) / 2) / f
        cols = (np.arange(w) - (f - 1) / 2) / f
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        return out + ndimage.map_coordinates(tail_c, [rr, cc], order=1, mode="nearest")


def core_tail_window(radius_px, core_half_px: float, taper_px: float = 3.0):
    """The split window ``w(r)``: 1 inside ``core_half_px - taper_px``, linear to 0 at ``core_half_px``."""
    return np.clip((core_half_px - np.asarray(radius_px, dtype=np.float64)) / taper_px, 0.0, 1.0)


def split_operator(core_kernels: np.ndarray, tail_kernels: np.ndarray | None, nodes: PolarNodes,
                   shape: tuple[int, int], center_px: tuple[float, float], *, factor: int,
                   rel_tol: float = 1e-3, max_rank: int | None = None,
                   tail_max_rank: int | None = None) -> SplitSVPSF:
    """Build a :class:`SplitSVPSF` from a fine core bank and a coarse (``factor``) tail bank.

    ``core_kernels``: ``(N, 2c+1, 2c+1)`` on the film grid; ``tail_kernels``: ``(N, 2t+1, 2t+1)`` on the
    grid binned ``factor x factor`` (``None``: no tail). E.g. :func:`bin_kernels` of
    ``(1 - w) h`` and ``w h`` with :func:`core_tail_window`.
    """
    w_fine = node_weights(nodes, shape, center_px)
    core_op = low_rank_operator(core_kernels, w_fine, shape, rel_tol=rel_tol, max_rank=max_rank)
    if tail_kernels is None:
        return SplitSVPSF(core_op, None, 1, tuple(shape))
    f = int(factor)
    hc, wc = -(-shape[0] // f), -(-shape[1] // f)
    cc = ((center_px[0] - (f - 1) / 2) / f, (center_px[1] - (f - 1) / 2) / f)
    coarse_nodes = PolarNodes(nodes.ring_radii_px / f, nodes.sectors, nodes.ring_of_node, nodes.angle_of_node)
    w_coarse = node_weights(coarse_nodes, (hc, wc), cc)
    tail_op = low_rank_operator(tail_kernels, w_coarse, (hc, wc), rel_tol=rel_tol,
                                max_rank=tail_max_rank if tail_max_rank is not None else max_rank)
    return SplitSVPSF(core_op, tail_op, f, tuple(shape))
