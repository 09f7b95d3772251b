"""Relative emission spectra of display primaries (shape only; absolute scale comes from the luminance).

Registry (``PRIMARIES``): a readable key -> loader of ``(wavelength_nm (N,), spectra (N, 3))``.

=========================  ====================================================================================
key                        source
=========================  ====================================================================================
``apple_studio_display``   ``colour.MSDS_DISPLAY_PRIMARIES['Apple Studio Display']`` (LCD, CCFL backlight;
                           measured primaries shipped by colour-science, 380-780 nm, 5 nm). Default: the
                           PA32UC's own spectra are not published; a measured LCD is closer to it than a CRT.
``typical_crt``            ``colour.MSDS_DISPLAY_PRIMARIES['Typical CRT Brainard 1997']`` (for comparison).
=========================  ====================================================================================

A user file is accepted wherever a key is: a CSV with 4 numeric columns ``wavelength_nm, red, green,
blue`` (one optional header row, ``#`` comments allowed), wavelengths strictly increasing in nm,
values >= 0 (any linear scale: only the spectral shape is used).
"""

from __future__ import annotations

import os

import numpy as np

from simcapture.spectral import load_spectra_csv

__all__ = ["PRIMARIES", "get_primaries", "load_spectra_csv"]


def _from_colour(key: str):
    import colour

    m = colour.MSDS_DISPLAY_PRIMARIES[key]
    return np.asarray(m.wavelengths, float), np.asarray(m.values, float)


#: key -> loader returning (wavelength_nm (N,), spectra (N, 3)).
PRIMARIES = {
    "apple_studio_display": lambda: _from_colour("Apple Studio Display"),
    "typical_crt": lambda: _from_colour("Typical CRT Brainard 1997"),
}

_ALIASES = {"apple studio display": "apple_studio_display", "typical crt brainard 1997": "typical_crt"}


def get_primaries(name: str | os.PathLike = "apple_studio_display") -> tuple[np.ndarray, np.ndarray]:
    """Relative primaries' spectra ``(wavelength_nm (N,), spectra (N, 3))`` by registry key or CSV path."""
    key = str(name)
    norm = _ALIASES.get(key.lower(), key.lower())
    if norm in PRIMARIES:
        wl, val = PRIMARIES[norm]()
    elif key.lower().endswith(".csv"):
        wl, val = load_spectra_csv(key, n_channels=3, what="display primaries")
    else:
        raise ValueError(f"unknown display primaries {key!r}: expected one of {sorted(PRIMARIES)} or a .csv file")
    if np.any(val.max(axis=0) <= 0):
        raise ValueError(f"display primaries {key!r}: a channel has no emission")
    return wl, val
