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

import math
import threading
from collections import OrderedDict, deque
from concurrent.futures import ThreadPoolExecutor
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
    "PolarWeights",
    "MatrixWeights",
    "low_rank_operator",
    "apply_tiles_bands",
    "split_apply_tiles_bands",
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
    x = np.arange(w, dtype=np.float64)[None, :] - cx
    y = cy - np.arange(h, dtype=np.float64)[:, None]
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


def _weight_entries(nodes: PolarNodes, rad: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node indices and weights ``(4, n)`` of pixels at radius ``rad`` (px) and azimuth ``phi`` (rad).

    Radial hat between neighbouring rings (clamped to the last ring beyond it) times a periodic hat
    in azimuth between the neighbouring nodes of each ring; the four weights of a pixel sum to 1.
    """
    rad = np.asarray(rad, dtype=np.float64).ravel()
    phi = np.mod(np.asarray(phi, dtype=np.float64).ravel(), 2.0 * np.pi)
    rr = nodes.ring_radii_px
    nring = rr.size
    if nring == 1:
        i0 = np.zeros(rad.size, dtype=np.int64)
        t = np.zeros(rad.size)
    else:
        i0 = np.clip(np.searchsorted(rr, rad, side="right") - 1, 0, nring - 2)
        t = np.clip((rad - rr[i0]) / (rr[i0 + 1] - rr[i0]), 0.0, 1.0)
    first = np.concatenate([[0], np.cumsum(nodes.sectors)[:-1]])
    cols = np.empty((4, rad.size), dtype=np.int64)
    vals = np.empty((4, rad.size))
    for q, (ring_idx, wr) in enumerate(((i0, 1.0 - t), (np.minimum(i0 + 1, nring - 1), t))):
        n = nodes.sectors[ring_idx]
        s = phi * n
        s /= 2.0 * np.pi
        fl = np.floor(s)
        j0 = fl.astype(np.int64)
        j0 %= n
        f = np.subtract(s, fl, out=s)
        single = n == 1
        base = first[ring_idx]
        np.add(base, j0, out=cols[2 * q])
        j0 += 1
        j0 %= n
        np.add(base, j0, out=cols[2 * q + 1])
        if single.any():
            np.multiply(wr, np.where(single, 1.0, 1.0 - f), out=vals[2 * q])
            np.multiply(wr, np.where(single, 0.0, f), out=vals[2 * q + 1])
        else:
            np.multiply(wr, 1.0 - f, out=vals[2 * q])
            np.multiply(wr, f, out=vals[2 * q + 1])
    return cols, vals


def node_weights(nodes: PolarNodes, shape: tuple[int, int], center_px: tuple[float, float]) -> sp.csr_matrix:
    """Sparse ``(H*W, N)`` partition-of-unity weights of the pixels on the nodes (see :func:`_weight_entries`).

    Every row sums to 1. Memory grows with the grid: large grids use :class:`PolarWeights` instead.
    """
    rad, phi = pixel_polar(shape, center_px)
    cols, vals = _weight_entries(nodes, rad, phi)
    pix = np.broadcast_to(np.arange(rad.size), cols.shape)
    w = sp.csr_matrix((vals.ravel(), (pix.ravel(), cols.ravel())), shape=(rad.size, nodes.n_nodes))
    w.sum_duplicates()
    w.eliminate_zeros()
    return w


class PolarWeights:
    """The weights of :func:`node_weights`, computed for any rectangle of the grid on demand.

    Nothing is stored per pixel: memory does not grow with the grid.
    """

    def __init__(self, nodes: PolarNodes, shape: tuple[int, int], center_px: tuple[float, float]):
        self.nodes = nodes
        self.shape = (int(shape[0]), int(shape[1]))
        self.center_px = (float(center_px[0]), float(center_px[1]))

    @property
    def n_nodes(self) -> int:
        return self.nodes.n_nodes

    def entries(self, r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray]:
        """``(idx, w)``, each ``(m, (r1-r0)*(c1-c0))``: the nodes and weights of the rectangle's pixels."""
        cx, cy = self.center_px
        rad, phi = pixel_polar((r1 - r0, c1 - c0), (cx - c0, cy - r0))
        return _weight_entries(self.nodes, rad, phi)


class MatrixWeights:
    """A ``(H*W, N)`` sparse weight matrix (e.g. :func:`node_weights`) in the form of :class:`PolarWeights`."""

    def __init__(self, matrix: sp.spmatrix, shape: tuple[int, int]):
        m = sp.csr_matrix(matrix)
        m.sort_indices()
        h, w = (int(v) for v in shape)
        if m.shape[0] != h * w:
            raise ValueError(f"weights: expected {h * w} rows for shape {shape}, got {m.shape[0]}")
        self.shape = (h, w)
        nnz = np.diff(m.indptr)
        width = max(1, int(nnz.max()) if nnz.size else 1)
        slot = np.arange(m.nnz) - np.repeat(m.indptr[:-1], nnz)
        row = np.repeat(np.arange(h * w), nnz)
        self._idx = np.zeros((width, h * w), dtype=np.int64)
        self._val = np.zeros((width, h * w))
        self._idx[slot, row] = m.indices
        self._val[slot, row] = m.data
        self._n = int(m.shape[1])

    @property
    def n_nodes(self) -> int:
        return self._n

    def entries(self, r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray]:
        w = self.shape[1]
        pix = (np.arange(r0, r1)[:, None] * w + np.arange(c0, c1)[None, :]).ravel()
        return self._idx[:, pix], self._val[:, pix]


@dataclass
class LowRankSVPSF:
    """A prepared spatially varying PSF operator ``E = sum_k u_k * (c_k . S)`` (eq. 3), applied by tiles.

    Overlap-save: each output tile is the circular convolution (FFT size ``tile + 2R``) of the source
    on the tile dilated by the kernel half-width ``R``; the ``c_k`` are gathered from the node
    coefficients for that rectangle only. Memory per tile is ``O(K tile²)`` (the cached eigen-PSF
    transforms), independent of the grid; the result equals the whole-grid linear convolution.

    Attributes
    ----------
    eigen_psfs : (K, 2R+1, 2R+1) float64 eigen-PSFs ``u_k``.
    node_coeffs : (N, K) coefficients ``a_nk`` of the node kernels on the eigen-PSFs.
    weights : :class:`PolarWeights` or :class:`MatrixWeights` (``.shape``, ``.entries(r0, r1, c0, c1)``).
    rel_residual : relative Frobenius residual of the node-kernel bank after truncation to rank K.
    n_nodes : number of interpolation nodes.
    tile_px : output tile edge (px) of :meth:`apply` (the memory knob; ``None``: :data:`DEFAULT_TILE_PX`).
    node_exact : every tile convolves the node kernels themselves (``node_kernels`` kept), however many nodes
        it touches (eq. 2, no truncation): a tail tier whose node kernels no low rank fits (:func:`split_operator`).
    """

    eigen_psfs: np.ndarray
    node_coeffs: np.ndarray
    weights: object
    rel_residual: float
    n_nodes: int
    info: dict = field(default_factory=dict)
    tile_px: int | None = None
    node_kernels: np.ndarray | None = field(default=None, repr=False)
    node_exact: bool = False
    stats: dict = field(default_factory=dict, repr=False, compare=False)
    _otf_cache: tuple | None = field(default=None, repr=False, compare=False)
    _node_otfs: tuple | None = field(default=None, repr=False, compare=False)

    #: default output tile edge (px): FFTs of ``tile + 2R``
    DEFAULT_TILE_PX = 512
    #: eigen-PSF transforms are cached when they take at most this many bytes (complex128)
    OTF_CACHE_BYTES = 256 * 2**20
    #: bytes of node-kernel transforms kept (least recently used dropped first)
    NODE_OTF_CACHE_BYTES = 128 * 2**20
    #: node kernels are kept (for the exact per-node tiles) when they take at most this many bytes
    NODE_KERNEL_BYTES = 32 * 2**20

    @property
    def rank(self) -> int:
        return int(self.eigen_psfs.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.weights.shape)

    @property
    def half_px(self) -> int:
        return (self.eigen_psfs.shape[-1] - 1) // 2

    @property
    def coeff_maps(self) -> np.ndarray:
        """(K, H, W) coefficient maps ``c_k`` of the whole grid (grows with the grid: small grids only)."""
        h, w = self.shape
        idx, wts = self.weights.entries(0, h, 0, w)
        return np.einsum("jn,jnk->kn", wts, self.node_coeffs[idx]).reshape(self.rank, h, w)

    def fft_shape(self, tile_px: int | None = None) -> tuple[int, int]:
        """FFT size of one tile: ``next_fast_len(min(tile, grid) + 2R)`` per axis."""
        t = int(tile_px or self.tile_px or self.DEFAULT_TILE_PX)
        r = self.half_px
        return tuple(sfft.next_fast_len(min(t, n) + 2 * r, real=True) for n in self.shape)

    def tile_bytes(self, tile_px: int) -> int:
        """Working memory (bytes) of one tile: the cached eigen-PSF transforms (or the node-kernel cache) and
        the FFT buffers."""
        fh, fw = self.fft_shape(tile_px)
        # + FFT buffers, the tile's weights (4 nodes per pixel) and up to ~16 nodes' weighted sources
        return max(self.rank * 16 * fh * (fw // 2 + 1), self.NODE_OTF_CACHE_BYTES) + 300 * fh * fw

    #: fixed work of one tile (Python and per-tile set-up) and the per-pixel work of its dilated rectangle (weights,
    #: source), in the units of :meth:`tile_cost` (FFT points x log2). Fitted to one band at 6000x4000 (2 cores,
    #: float32 FFTs): 64 / 128 / 256 / 512-px tiles took 35.1 / 26.3 / 26.7 / ~50 s
    TILE_OVERHEAD = 3.2e5
    PIXEL_COST = 40.0

    def tile_cost(self, tile_px: int) -> float:
        """Estimated work of covering the grid with ``tile_px`` tiles (FFT points x log2, summed over tiles).

        A tile runs one forward FFT per term and one inverse: the terms are the nodes its pixels touch (about
        ``(tile / s + 2)²`` for ring spacing ``s``; the per-node path) or the rank, whichever is fewer (all the rank
        without node kernels). Large tiles touch many nodes (and their transforms overflow the node cache), small
        ones pay the halo ``2R`` (:data:`PIXEL_COST` per pixel) and :data:`TILE_OVERHEAD`: the cost has a minimum in
        between.
        """
        fh, fw = self.fft_shape(tile_px)
        r = self.half_px
        th, tw = fh - 2 * r, fw - 2 * r
        h, w = self.shape
        n_tiles = -(-h // th) * -(-w // tw)
        terms = float(self.rank)
        rings = getattr(getattr(self.weights, "nodes", None), "ring_radii_px", None)
        if self.node_kernels is not None and rings is not None and rings.size > 1:
            s = float(np.mean(np.diff(rings)))
            terms = min(terms, float(self.n_nodes), (th / s + 2.0) * (tw / s + 2.0))
        return n_tiles * (((terms + 1.0) * np.log2(fh * fw) + self.PIXEL_COST) * fh * fw + self.TILE_OVERHEAD)

    def warm(self, *, workers: int | None = None) -> None:
        """Compute (and cache, if small enough) the eigen-PSF transforms ahead of the first image (none when
        ``node_exact``: its tiles use the node kernels)."""
        if not self.node_exact:
            self._otf(*self.fft_shape(), workers)

    def apply(self, source: np.ndarray, *, workers: int | None = None, fft_dtype=np.float64) -> np.ndarray:
        """Blur ``source`` (H, W); returns the (H, W) result (energy leaving the grid is lost; ``fft_dtype``:
        :func:`apply_tiles_bands`)."""
        src = np.asarray(source, dtype=np.float64)
        if src.shape != self.shape:
            raise ValueError(f"source: expected shape {self.shape}, got {src.shape}")
        if not np.all(np.isfinite(src)):
            raise ValueError("source contains NaN or Inf values")
        out = np.empty(self.shape)
        h, w = self.shape
        for r0, r1, c0, c1, block in self.apply_tiles(lambda a, b, c, d: src[a:b, c:d], (0, h), (0, w),
                                                      workers=workers, fft_dtype=fft_dtype):
            out[r0:r1, c0:c1] = block
        return out

    def apply_tiles(self, source_at: Callable[[int, int, int, int], np.ndarray], rows: tuple[int, int],
                    cols: tuple[int, int], *, workers: int | None = None, on_source=None, fft_dtype=np.float64):
        """Yield ``(r0, r1, c0, c1, block)``: the blurred image on tiles covering ``rows x cols``.

        ``source_at(r0, r1, c0, c1)`` returns the source on that rectangle of the grid (it is only
        asked for rectangles inside the grid); ``on_source(r0, r1, c0, c1, src)``, if given, receives
        the source on each output tile's own rectangle (tiles do not overlap there). The tile loop of
        :func:`apply_tiles_bands` with this one operator (its docstring: the terms, ``fft_dtype``).
        """
        hook = None if on_source is None else (lambda b, *a: on_source(*a))
        for _, r0, r1, c0, c1, block in apply_tiles_bands([self], lambda b, *a: source_at(*a), rows, cols,
                                                          workers=workers, on_source=hook, fft_dtype=fft_dtype):
            yield r0, r1, c0, c1, block

    def same_layout(self, other: "LowRankSVPSF") -> bool:
        """Whether ``other`` has this operator's grid, kernel width and interpolation weights (its tiles can share
        this one's pixel-to-node weights, :func:`apply_tiles_bands`)."""
        a, b = self.weights, other.weights
        if self.shape != other.shape or self.half_px != other.half_px or type(a) is not type(b):
            return False
        if a is b:
            return True
        if isinstance(a, PolarWeights):
            na, nb = a.nodes, b.nodes
            return (a.center_px == b.center_px and np.array_equal(na.ring_radii_px, nb.ring_radii_px)
                    and np.array_equal(na.sectors, nb.sectors))
        return False

    def _node_otf(self, n: int, fh: int, fw: int, workers, real=np.float64):
        """Transform of node ``n``'s kernel at FFT size ``(fh, fw)`` (complex of ``real``'s precision), from a
        least-recently-used cache."""
        with _CACHE_LOCK:                                    # tiles may run in threads (apply_tiles_bands)
            return self._node_otf_locked(n, fh, fw, workers, real)

    def _node_otf_locked(self, n: int, fh: int, fw: int, workers, real):
        key = (fh, fw, np.dtype(real).str)
        if self._node_otfs is None or self._node_otfs[0] != key:
            self._node_otfs = (key, OrderedDict())
        cache = self._node_otfs[1]
        if n in cache:
            cache.move_to_end(n)
            return cache[n]
        otf = sfft.rfft2(self.node_kernels[n], s=(fh, fw), workers=workers).astype(otf_dtype(real), copy=False)
        cache[n] = otf
        if len(cache) * otf.nbytes > self.NODE_OTF_CACHE_BYTES and len(cache) > 1:
            cache.popitem(last=False)
        return otf

    def _otf(self, fh: int, fw: int, workers, real=np.float64):
        """Cached transforms of the eigen-PSFs (complex of ``real``'s precision; ``None`` when too large to keep)."""
        nbytes = self.rank * fh * (fw // 2 + 1) * 16
        if nbytes > self.OTF_CACHE_BYTES:
            return None
        key = (fh, fw, np.dtype(real).str)
        with _CACHE_LOCK:
            if self._otf_cache is None or self._otf_cache[0] != key:
                otf = sfft.rfft2(self.eigen_psfs, s=(fh, fw), axes=(-2, -1), workers=workers)
                self._otf_cache = (key, otf.astype(otf_dtype(real), copy=False))
            return self._otf_cache[1]

    def release(self) -> None:
        """Drop the cached eigen-PSF and node-kernel transforms (they are rebuilt on the next use)."""
        self._otf_cache = None
        self._node_otfs = None


#: guards the operators' transform caches (tiles of :func:`apply_tiles_bands` may run in threads)
_CACHE_LOCK = threading.RLock()


def otf_dtype(real) -> np.dtype:
    """The complex dtype of a real FFT's transform in ``real``'s precision (float32 -> complex64)."""
    return np.result_type(np.dtype(real), np.complex64)


#: bytes of real FFT input a tile transforms in one batched call (:func:`apply_tiles_bands`; the transforms take ~2x)
BATCH_BYTES = 16 * 2**20


def apply_tiles_bands(ops: list, sources_at: Callable[[int, int, int, int, int], np.ndarray], rows: tuple[int, int],
                      cols: tuple[int, int], *, workers: int | None = None, on_source=None, fft_dtype=np.float64,
                      threads: int = 1):
    """Yield ``(b, r0, r1, c0, c1, block)``: the blurred images of several operators (e.g. one per band) on tiles
    covering ``rows x cols``, tile-major: every operator's block of a tile before the next tile.

    ``ops``: :class:`LowRankSVPSF` of one layout (:meth:`LowRankSVPSF.same_layout`: grid, kernel width, node
    weights); the pixel-to-node weights of a tile are computed once for all of them. ``sources_at(b, r0, r1, c0,
    c1)``: operator ``b``'s source on a rectangle inside the grid; ``on_source(b, r0, r1, c0, c1, src)``, if given,
    receives it on each output tile's own rectangle (tiles do not overlap there).

    Per tile and operator: one real FFT per term (a batch), summed in the frequency domain, and one inverse FFT.
    The terms are the eigen-PSFs (eq. 3), or -- when the tile's light touches fewer nodes than the rank and the
    node kernels are kept -- the node kernels themselves (eq. 2: exact, no truncation; a tile of a large grid sees
    a few nodes), each with its node's weighted source (the tile's dense per-node weights, formed once per tile).
    ``fft_dtype``: ``np.float32`` runs the FFTs and the frequency-domain sums in single precision (the weighted
    sources are formed in float64; the transforms of the kernels are cast from float64 ones).
    ``threads`` > 1: that many tiles run at once in a thread pool (each tile's FFTs on one thread; ``sources_at`` and
    the operators' transform caches are called from those threads, ``on_source`` under a lock); the blocks come back
    in tile order, the same numbers as one thread.
    """
    op0 = ops[0]
    if any(not op0.same_layout(op) for op in ops[1:]):
        raise ValueError("ops: every operator must share the first one's grid, kernel width and node weights")
    real = np.dtype(fft_dtype)
    if real not in (np.float32, np.float64):
        raise ValueError(f"fft_dtype must be float32 or float64, got {fft_dtype!r}")
    h, w = op0.shape
    r = op0.half_px
    fh, fw = op0.fft_shape()
    th, tw = fh - 2 * r, fw - 2 * r
    n_nodes = op0.n_nodes
    for op in ops:
        op.stats = {"tiles": 0, "node_tiles": 0}
    lock = threading.Lock()
    fft_workers = 1 if threads > 1 else workers
    step = max(1, BATCH_BYTES // (fh * fw * real.itemsize))       # FFT planes per batch
    local = threading.local()

    def zero_padded(n, geom):
        """``n`` FFT planes of this thread, zero outside the tile's rectangle ``geom`` (its inside is overwritten by
        the caller): one buffer reused across batches and tiles (no fresh pages per batch; at most ``BATCH_BYTES``),
        re-zeroed only when the rectangle changes."""
        buf = getattr(local, "buf", None)
        if buf is None or buf.shape[0] < n:               # grown to the largest batch the thread has run
            buf = local.buf = np.zeros((n, fh, fw), dtype=real)
            local.geom = geom
        elif local.geom != geom:
            buf.fill(0.0)
            local.geom = geom
        return buf[:n]

    def run_tile(r0, r1, c0, c1):
        ir0, ir1, ic0, ic1 = max(0, r0 - r), min(h, r1 + r), max(0, c0 - r), min(w, c1 + r)
        dh, dw = ir1 - ir0, ic1 - ic0
        orow, ocol = ir0 - (r0 - r), ic0 - (c0 - r)
        idx, wts = op0.weights.entries(ir0, ir1, ic0, ic1)
        npix = wts.shape[1]
        dense = None                         # (nodes with weight, npix): each node's weight, once per tile
        out = []
        for b, op in enumerate(ops):
            src = np.asarray(sources_at(b, ir0, ir1, ic0, ic1), dtype=np.float64)
            if on_source is not None:
                with lock:                               # tiles share the coarse blocks along their edges
                    on_source(b, r0, r1, c0, c1, src[r0 - ir0:r1 - ir0, c0 - ic0:c1 - ic0])
            flat = src.ravel()
            by_node = op.node_kernels is not None
            if by_node:
                if dense is None:
                    near = np.flatnonzero(np.bincount(idx.ravel(), weights=np.abs(wts).ravel(),
                                                      minlength=n_nodes) > 0)
                    row_of = np.zeros(n_nodes, dtype=np.int64)      # node -> its row of ``dense``
                    row_of[near] = np.arange(near.size)
                    dense = np.bincount((row_of[idx] * npix + np.arange(npix)[None, :]).ravel(),
                                        weights=wts.ravel(), minlength=near.size * npix)
                    dense = dense[:near.size * npix].reshape(near.size, npix)
                # the nodes with light: a sum of |weight x source| per node (> 0 exactly where one entry is not 0)
                lit = (np.abs(dense) @ np.abs(flat)) > 0
                by_node = op.node_exact or int(lit.sum()) < op.rank
            if by_node:
                terms = np.flatnonzero(lit)
                if terms.size == 0:                                    # no light on this tile's sources
                    out.append((b, np.zeros((r1 - r0, c1 - c0)), by_node))
                    continue
                acc = None
                for j0 in range(0, terms.size, step):                # FFTs in batches of bounded memory
                    part = terms[j0:j0 + step]
                    stack = zero_padded(part.size, (orow, ocol, dh, dw))
                    for j, t in enumerate(part):
                        np.multiply(dense[t].reshape(dh, dw), src, out=stack[j, orow:orow + dh, ocol:ocol + dw],
                                    casting="same_kind")
                    spec = sfft.rfft2(stack, workers=fft_workers)
                    for j, t in enumerate(part):
                        term = spec[j] * op._node_otf(int(near[t]), fh, fw, fft_workers, real)
                        if acc is None:
                            acc = term
                        else:
                            acc += term
                    del spec
            else:
                if not np.any(flat):
                    out.append((b, np.zeros((r1 - r0, c1 - c0)), by_node))
                    continue
                # the coefficient maps c_k = sum_n a_nk w_n S (eq. 3) of a batch of eigen-PSFs at once: the tile's
                # weighted sources as a sparse (pixels x nodes) matrix times the node coefficients
                m = wts.shape[0]
                ws = sp.csr_matrix(((wts * flat[None, :]).T.ravel(), idx.T.ravel(), np.arange(0, m * npix + 1, m)),
                                   shape=(npix, n_nodes))
                otf = op._otf(fh, fw, fft_workers, real)
                acc = None
                for k0 in range(0, op.rank, step):
                    k1 = min(op.rank, k0 + step)
                    ck = ws @ op.node_coeffs[:, k0:k1]                              # (npix, k1 - k0)
                    stack = zero_padded(k1 - k0, (orow, ocol, dh, dw))
                    stack[:, orow:orow + dh, ocol:ocol + dw] = ck.T.reshape(k1 - k0, dh, dw)
                    del ck
                    spec = sfft.rfft2(stack, workers=fft_workers)
                    otf_k = otf[k0:k1] if otf is not None else sfft.rfft2(
                        op.eigen_psfs[k0:k1], s=(fh, fw), workers=fft_workers).astype(otf_dtype(real))
                    for j in range(k1 - k0):
                        if acc is None:
                            acc = spec[j] * otf_k[j]
                        else:
                            acc += spec[j] * otf_k[j]
                    del spec
            full = sfft.irfft2(acc, s=(fh, fw), workers=fft_workers)
            out.append((b, full[2 * r:2 * r + r1 - r0, 2 * r:2 * r + c1 - c0], by_node))
        return out

    tiles = [(r0, min(r0 + th, rows[1]), c0, min(c0 + tw, cols[1]))
             for r0 in range(rows[0], rows[1], th) for c0 in range(cols[0], cols[1], tw)]

    def emit(rect, blocks):
        for b, block, by_node in blocks:
            ops[b].stats["tiles"] += 1
            ops[b].stats["node_tiles"] += int(by_node)
            yield (b, *rect, block)

    if threads <= 1:
        for rect in tiles:
            yield from emit(rect, run_tile(*rect))
        return
    # tiles in a pipeline of ``threads`` threads (numpy and pocketfft release the GIL), handed back in order
    with ThreadPoolExecutor(threads) as pool:
        pending = deque()
        for rect in tiles:
            pending.append((rect, pool.submit(run_tile, *rect)))
            if len(pending) > threads:
                done, fut = pending.popleft()
                yield from emit(done, fut.result())
        while pending:
            done, fut = pending.popleft()
            yield from emit(done, fut.result())


def low_rank_operator(node_kernels: np.ndarray, weights, shape: tuple[int, int], *,
                      rel_tol: float = 1e-3, max_rank: int | None = None) -> LowRankSVPSF:
    """Compress a node-kernel bank by SVD (eq. 3).

    Parameters
    ----------
    node_kernels
        ``(N, 2R+1, 2R+1)`` kernel of each node (scatter convention).
    weights
        ``(H*W, N)`` partition-of-unity weights from :func:`node_weights`, or a :class:`PolarWeights`
        (computed per tile: nothing grows with the grid).
    rel_tol
        Keep the smallest rank whose relative Frobenius residual is ``<= rel_tol`` (0: full rank).
    max_rank
        Upper bound on the rank (``None``: no bound).
    """
    kern = np.asarray(node_kernels, dtype=np.float64)
    if kern.ndim != 3 or kern.shape[1] != kern.shape[2] or kern.shape[1] % 2 != 1:
        raise ValueError(f"node_kernels: expected (N, 2R+1, 2R+1), got shape {kern.shape}")
    n = kern.shape[0]
    if sp.issparse(weights):
        if weights.shape != (shape[0] * shape[1], n):
            raise ValueError(f"weights: expected shape {(shape[0] * shape[1], n)}, got {weights.shape}")
        weights = MatrixWeights(weights, shape)
    elif tuple(weights.shape) != tuple(shape) or weights.n_nodes != n:
        raise ValueError(f"weights: expected a grid {tuple(shape)} over {n} nodes, "
                         f"got {tuple(weights.shape)} over {weights.n_nodes}")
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
    keep = kern if kern.nbytes <= LowRankSVPSF.NODE_KERNEL_BYTES else None
    return LowRankSVPSF(u.reshape(k, *kern.shape[1:]), a, weights, float(resid[k]), n,
                        info={"eigenvalues": lam[: min(lam.size, 64)].tolist()}, node_kernels=keep)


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

    The tail may itself be a :class:`SplitSVPSF` on the coarse grid (a tiered tail, :func:`split_operator`
    with a list of banks): the bright near halo on a fine coarse grid, the faint far light on coarser ones.

    Streaming (:meth:`apply_tiles`): the core tile by tile, summing each tile's source into the
    (``factor²`` times smaller) coarse grid on the way; then the tail on the coarse grid, handed back
    in strips to be added: no array of the full grid is ever held.
    """

    core: LowRankSVPSF
    tail: LowRankSVPSF | None
    factor: int
    shape: tuple[int, int]

    @property
    def rank(self) -> int:
        return self.core.rank + (self.tail.rank if self.tail is not None else 0)

    @property
    def DEFAULT_TILE_PX(self) -> int:
        return self.core.DEFAULT_TILE_PX

    def tile_bytes(self, tile_px: int) -> int:
        """Working memory (bytes) of :meth:`apply_tiles` with core tiles of ``tile_px``.

        The two phases do not overlap: the core's tiles run while one coarse plane collects their source,
        then the tail runs on the coarse grid (source, result and its scaled copy: a few planes) with its own
        working memory (recursively for a tiered tail). The larger phase, plus the collecting plane, counts.
        """
        if self.tail is None:
            return self.core.tile_bytes(tile_px)
        return self.coarse_plane_bytes + max(self.core.tile_bytes(tile_px), self.tail_phase_bytes)

    @property
    def coarse_plane_bytes(self) -> int:
        """One float64 plane of the tail's coarse grid."""
        hc, wc = self.tail.shape
        return hc * wc * 8

    @property
    def tail_phase_bytes(self) -> int:
        """Working memory of the tail phase: five coarse planes and the tail operator's own tiles."""
        return 5 * self.coarse_plane_bytes + self.tail.tile_bytes(self.tail.DEFAULT_TILE_PX)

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

    def release(self) -> None:
        self.core.release()
        if self.tail is not None:
            self.tail.release()

    def apply(self, source: np.ndarray, *, workers: int | None = None, fft_dtype=np.float64) -> np.ndarray:
        """Blur ``source`` (the grid's shape): core and tail (``fft_dtype``: the FFTs' precision of both)."""
        src = np.asarray(source, dtype=np.float64)
        if src.shape != self.shape:
            raise ValueError(f"source: expected shape {self.shape}, got {src.shape}")
        out = np.empty(self.shape)
        for part, r0, r1, c0, c1, block in self.apply_tiles(lambda a, b, c, d: src[a:b, c:d], (0, self.shape[0]),
                                                            (0, self.shape[1]), workers=workers,
                                                            fft_dtype=fft_dtype, tail_fft_dtype=fft_dtype):
            if part == "core":
                out[r0:r1, c0:c1] = block
            else:
                out[r0:r1, c0:c1] += block
        return out

    def _add_blocks(self, coarse: np.ndarray, r0: int, c0: int, src: np.ndarray) -> None:
        """Add the source rectangle at ``(r0, c0)`` into its ``factor x factor`` blocks of ``coarse``."""
        f = self.factor
        rb = np.arange(r0, r0 + src.shape[0]) // f
        cb = np.arange(c0, c0 + src.shape[1]) // f
        ri = np.flatnonzero(np.diff(rb, prepend=-1))
        ci = np.flatnonzero(np.diff(cb, prepend=-1))
        coarse[np.ix_(rb[ri], cb[ci])] += np.add.reduceat(np.add.reduceat(src, ri, axis=0), ci, axis=1)

    #: cells of the source evaluated per call of :meth:`coarse_source` (bounds its transient memory)
    SOURCE_CHUNK_CELLS = 2**20

    def coarse_source(self, source_at: Callable[[int, int, int, int], np.ndarray], *, strip_rows: int = 256,
                      skip: tuple[tuple[int, int], tuple[int, int]] | None = None,
                      into: np.ndarray | None = None) -> np.ndarray:
        """The source summed over ``factor x factor`` blocks (the tail's grid), computed strip by strip.

        ``skip``: ``(rows, cols)`` of a rectangle already summed into ``into`` (the core's tiles).
        """
        h, w = self.shape
        out = np.zeros(self.tail.shape) if into is None else into
        step = max(1, strip_rows)
        for r0 in range(0, h, step):
            r1 = min(h, r0 + step)
            spans = [(0, w)]
            if skip is not None and r0 < skip[0][1] and r1 > skip[0][0]:
                if not (skip[0][0] <= r0 and r1 <= skip[0][1]):   # a strip across the rectangle's edge
                    for q0, q1 in ((r0, max(r0, skip[0][0])), (min(r1, skip[0][1]), r1)):
                        if q1 > q0:
                            self._add_blocks(out, q0, 0, source_at(q0, q1, 0, w))
                    r0, r1 = max(r0, skip[0][0]), min(r1, skip[0][1])
                spans = [(0, skip[1][0]), (skip[1][1], w)]
            # at most ~SOURCE_CHUNK_CELLS cells a call (columns in whole blocks): the source's temporaries (a
            # box-filtered source holds ~25 arrays of the rectangle) stay bounded however wide the padded film is
            cw = max(self.factor, self.SOURCE_CHUNK_CELLS // max(1, r1 - r0) // self.factor * self.factor)
            for c0, c1 in spans:
                for a in range(c0, c1, cw):
                    self._add_blocks(out, r0, a, source_at(r0, r1, a, min(c1, a + cw)))
        return out

    def tail_image(self, coarse_source: np.ndarray, *, workers: int | None = None, fft_dtype=np.float64) -> np.ndarray:
        """The tail on the coarse grid, per fine pixel (divided by ``factor²``)."""
        return self.tail.apply(coarse_source, workers=workers, fft_dtype=fft_dtype) / (self.factor * self.factor)

    def tail_at(self, tail_c: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """The tail interpolated (bilinear, edge values held) onto the fine rectangle ``[r0, r1) x [c0, c1)``.

        Separable: two-tap rows, then two-tap columns (the same numbers as ``ndimage.map_coordinates``
        with ``order=1, mode="nearest"``).
        """
        f = self.factor

        def taps(lo, hi, n):
            q = np.clip((np.arange(lo, hi) - (f - 1) / 2) / f, 0.0, n - 1)
            i0 = np.minimum(np.floor(q).astype(np.int64), max(n - 2, 0))
            return i0, np.minimum(i0 + 1, n - 1), q - i0

        hc, wc = tail_c.shape
        a0, a1, ta = taps(r0, r1, hc)
        b0, b1, tb = taps(c0, c1, wc)
        rows = tail_c[a0] * (1.0 - ta)[:, None] + tail_c[a1] * ta[:, None]
        return rows[:, b0] * (1.0 - tb)[None, :] + rows[:, b1] * tb[None, :]

    def apply_tiles(self, source_at: Callable[[int, int, int, int], np.ndarray], rows: tuple[int, int],
                    cols: tuple[int, int], *, workers: int | None = None, strip_rows: int = 256,
                    fft_dtype=np.float64, tail_fft_dtype=np.float64):
        """Yield ``(part, r0, r1, c0, c1, block)``: first the core on tiles covering ``rows x cols``
        (``part == "core"``), then the tail on strips of it (``"tail"``, to be added).

        ``source_at(r0, r1, c0, c1)``: the fine source on a rectangle inside the grid. The source the
        core's tiles evaluate is summed into the tail's coarse grid on the way (each pixel's source is
        computed once, plus the tiles' halos and whatever of the grid lies outside ``rows x cols``).
        ``fft_dtype``, ``tail_fft_dtype``: the core's and the tail's FFT precision (:func:`apply_tiles_bands`).
        """
        for _, part, r0, r1, c0, c1, block in split_apply_tiles_bands([self], lambda b, *a: source_at(*a), rows, cols,
                                                                      workers=workers, strip_rows=strip_rows,
                                                                      fft_dtype=fft_dtype,
                                                                      tail_fft_dtype=tail_fft_dtype):
            yield part, r0, r1, c0, c1, block


def split_apply_tiles_bands(ops: list, sources_at: Callable[[int, int, int, int, int], np.ndarray],
                            rows: tuple[int, int], cols: tuple[int, int], *, workers: int | None = None,
                            strip_rows: int = 256, fft_dtype=np.float64, tail_fft_dtype=np.float64,
                            release_tails: bool = False, threads: int = 1):
    """:meth:`SplitSVPSF.apply_tiles` of several operators (e.g. one per band) whose cores share a layout, tile-major:
    yield ``(b, part, r0, r1, c0, c1, block)``, first every operator's core on each tile in turn
    (:func:`apply_tiles_bands`: a tile's pixel-to-node weights once for all), then each operator's tail on strips.

    ``sources_at(b, r0, r1, c0, c1)``: operator ``b``'s fine source. Each operator's coarse plane collects its
    core tiles' source on the way (all planes are held until the tails run; the tails run one after another;
    ``release_tails``: each tail's cached transforms are dropped once its image is made, so they do not add up;
    ``threads``: the cores' tiles in that many threads, :func:`apply_tiles_bands`).
    """
    coarse = [np.zeros(op.tail.shape) if op.tail is not None else None for op in ops]

    def on_source(b, r0, r1, c0, c1, src):
        if coarse[b] is not None:
            ops[b]._add_blocks(coarse[b], r0, c0, src)

    for b, r0, r1, c0, c1, block in apply_tiles_bands([op.core for op in ops], sources_at, rows, cols,
                                                      workers=workers, on_source=on_source, fft_dtype=fft_dtype,
                                                      threads=threads):
        yield b, "core", r0, r1, c0, c1, block
    for b, op in enumerate(ops):
        if coarse[b] is None:
            continue
        op.coarse_source(lambda *a, b=b: sources_at(b, *a), strip_rows=strip_rows, skip=(rows, cols), into=coarse[b])
        tail_c = op.tail_image(coarse[b], workers=workers, fft_dtype=tail_fft_dtype)
        coarse[b] = None
        if release_tails:
            op.tail.release()
        for r0 in range(rows[0], rows[1], strip_rows):
            r1 = min(rows[1], r0 + strip_rows)
            yield b, "tail", r0, r1, cols[0], cols[1], op.tail_at(tail_c, r0, r1, cols[0], cols[1])


def core_tail_window(radius_px, core_half_px: float, taper_px: float = 3.0):
    """The split window ``w(r)``: 1 inside ``core_half_px - taper_px``, linear to 0 at ``core_half_px``."""
    return np.clip((core_half_px - np.asarray(radius_px, dtype=np.float64)) / taper_px, 0.0, 1.0)


def split_operator(core_kernels: np.ndarray, tail_kernels, nodes: PolarNodes,
                   shape: tuple[int, int], center_px: tuple[float, float], *, factor,
                   rel_tol: float = 1e-3, max_rank: int | None = None,
                   tail_max_rank: int | None = None, exact_tail_bytes: int = 0) -> SplitSVPSF:
    """Build a :class:`SplitSVPSF` from a fine core bank and a coarse (``factor``) tail bank.

    ``core_kernels``: ``(N, 2c+1, 2c+1)`` on the film grid; ``tail_kernels``: ``(N, 2t+1, 2t+1)`` on the
    grid binned ``factor x factor`` (``None``, or all zero: no tail; e.g. a kinoform at its design
    wavelength puts every ray into the core). E.g. :func:`bin_kernels` of ``(1 - w) h`` and ``w h`` with
    :func:`core_tail_window`.

    Tiered tail: ``tail_kernels`` a sequence of banks on grids binned by the increasing absolute ``factor``
    sequence (each a multiple of the one before; :meth:`~simcapture.psf.maps.PSFMap.split_kernels` with
    ``tier_half_px``). The tail is then itself a :class:`SplitSVPSF` on the first tail grid (its core the
    first tier, its tail the next ones), so a wide, faint far tail does not force a coarse grid on the
    bright near tail.

    ``exact_tail_bytes``: the tail banks, nearest first, whose node kernels fit this many bytes in all (float32)
    are applied node by node (:func:`exact_tail_operator`: no eigen-PSF truncation); the others by eigen-PSFs
    (``rel_tol``, at most ``tail_max_rank``). The thin plate's tiers are rotated copies of an off-axis halo:
    no low rank fits them (issue 12: residuals 0.32-0.89 at rank 24, 625-700 nm; the centre 15 % dark).
    """
    banks = list(tail_kernels) if isinstance(tail_kernels, (list, tuple)) else [tail_kernels]
    factors = [int(factor)] if np.ndim(factor) == 0 else [int(v) for v in factor]
    if len(factors) != len(banks) or any(b % a for a, b in zip(factors, factors[1:])):
        raise ValueError(f"factor: expected one factor per tail bank, each a multiple of the one before, got "
                         f"{factors} for {len(banks)} banks")
    core_op = low_rank_operator(core_kernels, PolarWeights(nodes, shape, center_px), shape, rel_tol=rel_tol,
                                max_rank=max_rank)
    if banks[0] is None or not any(np.any(k) for k in banks):
        return SplitSVPSF(core_op, None, 1, tuple(shape))
    f = factors[0]
    hc, wc = -(-shape[0] // f), -(-shape[1] // f)
    cc = ((center_px[0] - (f - 1) / 2) / f, (center_px[1] - (f - 1) / 2) / f)
    coarse_nodes = PolarNodes(nodes.ring_radii_px / f, nodes.sectors, nodes.ring_of_node, nodes.angle_of_node)
    rank = tail_max_rank if tail_max_rank is not None else max_rank
    exact = int(np.asarray(banks[0]).size) * 4 <= exact_tail_bytes
    left = exact_tail_bytes - int(np.asarray(banks[0]).size) * 4 if exact else 0
    if len(banks) > 1:
        tail_op = split_operator(banks[0], banks[1:], coarse_nodes, (hc, wc), cc, factor=[v // f for v in factors[1:]],
                                 rel_tol=rel_tol, max_rank=rank, tail_max_rank=rank, exact_tail_bytes=left)
        if exact:
            tail_op.core = exact_tail_operator(tail_op.core, banks[0])
    else:
        tail_op = low_rank_operator(banks[0], PolarWeights(coarse_nodes, (hc, wc), cc), (hc, wc), rel_tol=rel_tol,
                                    max_rank=rank)
        if exact:
            tail_op = exact_tail_operator(tail_op, banks[0])
    return SplitSVPSF(core_op, tail_op, f, tuple(shape))


def exact_tail_operator(op: LowRankSVPSF, node_kernels: np.ndarray) -> LowRankSVPSF:
    """``op`` applied node by node: its node kernels kept (float32) and convolved exactly on every tile.

    The tile edge is the smallest power of two >= the kernel width (64-512 px): the FFT (tile + kernel) is at most
    ~2x the tile, and a tile touches few nodes (the cost is one FFT per node a tile's source touches).
    """
    op.node_kernels = np.asarray(node_kernels, dtype=np.float32)
    op.node_exact = True
    op.tile_px = int(min(512, max(64, 2 ** math.ceil(math.log2(2 * op.half_px + 1)))))
    op.rel_residual = 0.0
    return op
