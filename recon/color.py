"""sRGB transfer functions (IEC 61966-2-1:1999) for previews and sRGB-space metrics.

The dataset stores linear camera RGB; "sRGB-encoded" here means the piecewise sRGB OETF applied
per channel to values clipped to [0, 1] (no gamut conversion: camera RGB is treated as linear sRGB,
as the paper's networks do).
"""

from __future__ import annotations

import numpy as np

__all__ = ["srgb_encode", "srgb_decode"]


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (values outside [0, 1] are clipped first)."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear [0, 1]."""
    v = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))
