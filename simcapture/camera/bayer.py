"""Bayer colour filter array (CFA) helpers.

A pattern is named by the colours of the 2x2 tile read row by row from the array's top-left pixel
``[0, 0]``: ``"RGGB"`` means ``[0,0]=R, [0,1]=G, [1,0]=G, [1,1]=B`` (the Sony ILCE-7M2 raw). Channel indices
are 0 = R, 1 = G, 2 = B. The pattern is anchored at the array's ``[0, 0]``: a crop of a sensor keeps the
pattern only if it starts at even row and column offsets (see :func:`pattern_at`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BAYER_PATTERNS", "validate_pattern", "pattern_at", "cfa_index", "cfa_masks", "mosaic", "channel_means"]

BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
_IDX = {"R": 0, "G": 1, "B": 2}


def validate_pattern(pattern: str) -> str:
    p = str(pattern).upper()
    if p not in BAYER_PATTERNS:
        raise ValueError(f"unknown Bayer pattern {pattern!r}: expected one of {BAYER_PATTERNS}")
    return p


def pattern_at(pattern: str, row0: int, col0: int) -> str:
    """The pattern name of a crop starting at ``(row0, col0)`` of an array with ``pattern``."""
    p = validate_pattern(pattern)
    tile = np.array(list(p)).reshape(2, 2)
    tile = np.roll(tile, (-(row0 % 2), -(col0 % 2)), axis=(0, 1))
    return "".join(tile.ravel())


def cfa_index(shape: tuple[int, int], pattern: str = "RGGB") -> np.ndarray:
    """``(H, W)`` int8 array of the channel index (0 R, 1 G, 2 B) of each pixel."""
    p = validate_pattern(pattern)
    h, w = int(shape[0]), int(shape[1])
    if h < 1 or w < 1:
        raise ValueError(f"cfa_index: shape must be positive, got {shape}")
    tile = np.array([_IDX[c] for c in p], np.int8).reshape(2, 2)
    return np.tile(tile, ((h + 1) // 2, (w + 1) // 2))[:h, :w]


def cfa_masks(shape: tuple[int, int], pattern: str = "RGGB") -> np.ndarray:
    """``(3, H, W)`` boolean masks of the R, G, B pixels."""
    idx = cfa_index(shape, pattern)
    return np.stack([idx == k for k in range(3)])


def mosaic(rgb: np.ndarray, pattern: str = "RGGB") -> np.ndarray:
    """Sample a full ``(H, W, 3)`` image through the CFA: ``(H, W)`` with each pixel's own colour."""
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"mosaic: expected an (H, W, 3) image, got shape {a.shape}")
    idx = cfa_index(a.shape[:2], pattern)
    return np.take_along_axis(a, idx[..., None].astype(np.intp), axis=2)[..., 0]


def channel_means(cfa: np.ndarray, pattern: str = "RGGB") -> np.ndarray:
    """Mean of the R, G, B pixels of a mosaic, ``(3,)`` float64."""
    a = np.asarray(cfa, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"channel_means: expected an (H, W) mosaic, got shape {a.shape}")
    m = cfa_masks(a.shape, pattern)
    return np.array([a[m[k]].mean() if m[k].any() else np.nan for k in range(3)])
