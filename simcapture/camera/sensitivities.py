"""Camera spectral sensitivities as absolute quantum efficiency (electrons per photon) per CFA colour.

Choice of camera
----------------
colour-science ships two measured DSLR sensitivity sets (``colour.MSDS_CAMERA_SENSITIVITIES``: 'Nikon 5100
(NPL)' and 'Sigma SDMerill (NPL)', Darrodi et al. 2015, JOSA A 32(3) 381, NPL monochromator data, 380-780 nm
at 5 nm). The paper's Sony ILCE-7M2 is not among them, and neither is any full-frame camera. The default is
the **Nikon D5100**: its 16 MP APS-C sensor is a Sony Exmor CMOS (IMX071) of the same generation and
technology (front-illuminated, RGGB Bayer CFA, IR-cut filter) as the A7 II's IMX-class full-frame sensor,
so its CFA dyes and spectral shape are the closest available match. (The Sigma is a stacked Foveon sensor,
kept for comparison only.)

Absolute scale
--------------
colour-science stores each channel normalised to a peak of 1 (the relative channel heights of the
measurement are not kept). The curves are normalised to their overall maximum and multiplied by a
**peak quantum efficiency of 0.50** (assumed): the order of the DxOMark-derived peak QE figures published
for Sony Exmor full-frame sensors of 2013-2015 (A7, A7 II, D600/D610 class: about 45-55 %, CFA, microlens
and IR filter included). With the per-channel-normalised data, R, G and B all peak at that QE; white balance
absorbs channel heights, only the per-channel shot-noise level depends on them.

Band QE
-------
:func:`band_qe` returns, for each band b and channel k, the QE that turns the band's photon count into
electrons. Unweighted it is the band average of S_k. With ``weighting`` (e.g. the display white's spectrum
w(λ)) it is the photon-weighted effective QE

    QE_eff[b, k] = ∫_b w(λ) S_k(λ) λ dλ / (λ_c,b ∫_b w(λ) dλ) ,

which makes ``photons_per_pixel(band-averaged E) · QE_eff`` exact (not only band-averaged) for any
irradiance with that spectral shape inside each band.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from simcapture.spectral import Bands, as_spectral_table, band_average, load_spectra_csv

__all__ = [
    "CameraSensitivity",
    "DATA_CAMERA_SENSITIVITIES",
    "CAMERA_SENSITIVITIES",
    "DEFAULT_CAMERA_SENSITIVITY",
    "DEFAULT_PEAK_QE",
    "get_camera_sensitivity",
    "band_qe",
]

#: Registry key of the default camera (see module docstring).
DEFAULT_CAMERA_SENSITIVITY = "nikon_d5100"
#: Assumed peak quantum efficiency (electrons per photon) of the default sensor (see module docstring).
DEFAULT_PEAK_QE = 0.50

#: Raw registry data: key -> colour-science dataset name and description.
DATA_CAMERA_SENSITIVITIES = {
    "nikon_d5100": {"colour_name": "Nikon 5100 (NPL)",
                    "source": "colour.MSDS_CAMERA_SENSITIVITIES['Nikon 5100 (NPL)'] (Darrodi et al. 2015); "
                              "Sony IMX071 Exmor APS-C, stand-in for the Sony ILCE-7M2"},
    "sigma_sdmerrill": {"colour_name": "Sigma SDMerill (NPL)",
                        "source": "colour.MSDS_CAMERA_SENSITIVITIES['Sigma SDMerill (NPL)'] (Darrodi et al. 2015); "
                                  "Foveon X3 stacked sensor, comparison only"},
}


@dataclass(frozen=True, eq=False)
class CameraSensitivity:
    """Absolute QE curves.

    Attributes
    ----------
    name : str
    wavelength_nm : ndarray (N,)
    qe : ndarray (N, 3)
        Electrons per incident photon for the R, G, B filters (CFA, microlens and IR filter included).
    source : str
    """

    name: str
    wavelength_nm: np.ndarray
    qe: np.ndarray
    source: str

    @property
    def table(self) -> tuple[np.ndarray, np.ndarray]:
        return self.wavelength_nm, self.qe


def _load_colour(key: str) -> tuple[np.ndarray, np.ndarray]:
    import colour

    m = colour.MSDS_CAMERA_SENSITIVITIES[DATA_CAMERA_SENSITIVITIES[key]["colour_name"]]
    return np.asarray(m.wavelengths, float), np.asarray(m.values, float)


#: key -> loader of relative curves (wavelength_nm (N,), values (N, 3)).
CAMERA_SENSITIVITIES = {k: (lambda k=k: _load_colour(k)) for k in DATA_CAMERA_SENSITIVITIES}


def get_camera_sensitivity(name: str | os.PathLike = DEFAULT_CAMERA_SENSITIVITY, *,
                           peak_qe: float = DEFAULT_PEAK_QE) -> CameraSensitivity:
    """Absolute QE curves by registry key or CSV path (``wavelength_nm, r, g, b``; any linear scale).

    The curves are divided by their overall maximum and multiplied by ``peak_qe`` (0 < peak_qe <= 1).
    """
    peak_qe = float(peak_qe)
    if not (0.0 < peak_qe <= 1.0):
        raise ValueError(f"get_camera_sensitivity: peak_qe must be in (0, 1] electrons/photon, got {peak_qe}")
    key = str(name)
    if key in CAMERA_SENSITIVITIES:
        wl, val = CAMERA_SENSITIVITIES[key]()
        source = DATA_CAMERA_SENSITIVITIES[key]["source"]
    elif key.lower().endswith(".csv"):
        wl, val = load_spectra_csv(key, n_channels=3, what="camera sensitivity")
        source = f"user CSV {key}"
    else:
        raise ValueError(f"unknown camera sensitivity {key!r}: expected one of {sorted(CAMERA_SENSITIVITIES)} "
                         "or a .csv file (wavelength_nm, r, g, b)")
    val = np.clip(val, 0.0, None)  # measured curves can dip a hair below 0 in the noise floor
    peak = val.max()
    if not peak > 0:
        raise ValueError(f"camera sensitivity {key!r}: all values are zero")
    qe = val / peak * peak_qe
    wl = wl.copy()
    wl.setflags(write=False)
    qe.setflags(write=False)
    return CameraSensitivity(key, wl, qe, f"{source}; normalised to peak QE {peak_qe}")


def band_qe(bands: Bands, name: str | os.PathLike | CameraSensitivity = DEFAULT_CAMERA_SENSITIVITY, *,
            peak_qe: float = DEFAULT_PEAK_QE, weighting=None) -> np.ndarray:
    """Quantum efficiency per band and CFA colour, ``(B, 3)`` electrons/photon.

    Parameters
    ----------
    bands : Bands
    name : str, path or CameraSensitivity
        Registry key, CSV path, or an already built :class:`CameraSensitivity` (then ``peak_qe`` is unused).
    weighting : spectrum, optional
        Spectral shape of the light (e.g. the display white, ``(wavelength_nm, values)``); gives the
        photon-weighted effective QE of the module docstring. None: the plain band average of the QE.
    """
    sens = name if isinstance(name, CameraSensitivity) else get_camera_sensitivity(name, peak_qe=peak_qe)
    if weighting is None:
        return band_average(sens.table, bands)
    from simcapture.spectral import band_weights

    wl, w = as_spectral_table(weighting)
    if w.shape[1] != 1:
        w = w.sum(axis=1, keepdims=True)
    # ∫ w S λ dλ: weight the light by λ on a 1-nm-refined grid, then the plain overlap integral.
    wl_fine = np.unique(np.concatenate([wl, np.arange(np.floor(wl[0]), np.ceil(wl[-1]) + 1.0)]))
    w_fine = np.interp(wl_fine, wl, w[:, 0])
    num = band_weights((wl_fine, w_fine * wl_fine), sens.table, bands, photon_weight=False)[:, 0, :]
    den = band_average((wl_fine, w_fine), bands)[:, 0] * bands.width_nm * bands.center_nm
    out = np.zeros_like(num)
    ok = den > 0
    out[ok] = num[ok] / den[ok, None]
    out[~ok] = band_average(sens.table, bands)[~ok]  # no light in the band: fall back to the plain average
    return out
