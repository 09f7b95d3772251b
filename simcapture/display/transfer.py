"""Electro-optical transfer functions (code value -> linear relative luminance), selectable by name.

=========  ==============================================================================================
name       definition (V: code value in [0, 1], L: linear drive in [0, 1])
=========  ==============================================================================================
srgb       IEC 61966-2-1:1999 piecewise sRGB: L = V/12.92 for V <= 0.04045, else ((V+0.055)/1.055)^2.4
gamma2.2   pure power law L = V^2.2 (what many calibrated monitors, and the paper's "gamma 2.2", use)
linear     L = V (for images that are already linear, e.g. EXR input)
=========  ==============================================================================================

Each entry has an exact inverse (``*_inverse``). Dispatch through :func:`eotf` / :func:`eotf_inverse`,
which reject unknown names and list the valid ones. Inputs are clipped to [0, 1] only where stated:
the functions themselves accept any finite value (negative values are mirrored, ``sign(V)·f(|V|)``,
so round trips stay exact) and refuse NaN/inf.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "EOTF_METHODS",
    "eotf",
    "eotf_inverse",
    "eotf_sRGB",
    "eotf_inverse_sRGB",
    "eotf_gamma22",
    "eotf_inverse_gamma22",
]


def _finite(v, who: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{who}: input contains NaN or inf")
    return a


def eotf_sRGB(code) -> np.ndarray:
    """sRGB EOTF (IEC 61966-2-1): code value -> linear. ``eotf_sRGB(0.5) ≈ 0.2140``."""
    v = _finite(code, "eotf_sRGB")
    a = np.array(np.abs(v), dtype=np.float64, ndmin=1)
    lin = a / 12.92
    m = a > 0.04045
    lin[m] = ((a[m] + 0.055) / 1.055) ** 2.4  # the power only where it applies (large images)
    return np.copysign(lin.reshape(v.shape), v)


def eotf_inverse_sRGB(linear) -> np.ndarray:
    """Inverse sRGB EOTF (the sRGB encoding): linear -> code value."""
    v = _finite(linear, "eotf_inverse_sRGB")
    a = np.array(np.abs(v), dtype=np.float64, ndmin=1)
    code = a * 12.92
    m = a > 0.0031308
    c = np.cbrt(a[m])
    code[m] = 1.055 * (c * np.sqrt(np.sqrt(c))) - 0.055  # a^(1/2.4) = a^(5/12) = a^(1/3) · a^(1/12), ~10x faster
    return np.copysign(code.reshape(v.shape), v)


def eotf_gamma22(code) -> np.ndarray:
    """Pure gamma-2.2 EOTF: L = V^2.2."""
    v = _finite(code, "eotf_gamma22")
    return np.sign(v) * np.abs(v) ** 2.2


def eotf_inverse_gamma22(linear) -> np.ndarray:
    """Inverse gamma-2.2 EOTF: V = L^(1/2.2)."""
    v = _finite(linear, "eotf_inverse_gamma22")
    return np.sign(v) * np.abs(v) ** (1.0 / 2.2)


def _identity(v) -> np.ndarray:
    return _finite(v, "eotf_linear").copy()


#: name -> (EOTF, inverse EOTF)
EOTF_METHODS = {
    "srgb": (eotf_sRGB, eotf_inverse_sRGB),
    "gamma2.2": (eotf_gamma22, eotf_inverse_gamma22),
    "linear": (_identity, _identity),
}


def _method(name: str):
    key = str(name).lower().replace(" ", "")
    if key in ("gamma22", "gamma_2.2", "gamma"):
        key = "gamma2.2"
    if key not in EOTF_METHODS:
        raise ValueError(f"unknown EOTF {name!r}: expected one of {sorted(EOTF_METHODS)}")
    return EOTF_METHODS[key]


def eotf(code, method: str = "srgb") -> np.ndarray:
    """Code values -> linear drive with the named EOTF (see the module table)."""
    return _method(method)[0](code)


def eotf_inverse(linear, method: str = "srgb") -> np.ndarray:
    """Linear drive -> code values with the inverse of the named EOTF."""
    return _method(method)[1](linear)
