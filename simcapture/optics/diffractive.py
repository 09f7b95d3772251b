"""Thin diffractive (kinoform) lens surface: a plane carrying the phase of an ideal lens.

The conventional Fresnel lenses of the supplement's comparison (f = 100 mm at 550 nm, 8 mm
aperture, photolithographic, Peng et al. 2015) are *diffractive*: their ~1 um relief wraps the phase
at 2 pi. Ray optics of such a surface is the grating equation on its local period (order m)::

    n' d'_t = n d_t + m (lambda / lambda_0) grad W(x, y),      W(r) = -(sqrt(r^2 + f_0^2) - f_0)

(``d_t`` the transverse direction components, ``W`` the optical-path profile that focuses the
design wavelength lambda_0 perfectly at f_0); ``d'_z`` follows from normalisation. A kick that
leaves no propagating direction (``|n' d'_t| > n'``) is flagged like TIR. The focal length scales as
``f(lambda) = f_0 lambda_0 / lambda``: the strong chromatic aberration the supplement shows.

Diffraction efficiency of the design order of an ideal kinoform (relief height ``lambda_0 / (n(lambda_0) - 1)``)::

    eta_m(lambda) = sinc^2(m - alpha),    alpha = (lambda_0 / lambda) (n(lambda) - 1) / (n(lambda_0) - 1)

(scalar theory, e.g. Swanson 1989, MIT Lincoln Lab TR-854). The tracer multiplies the ray weight by
``eta``; the other orders are not traced (light lost to a diffuse background: state it wherever it
matters).

The relief is far below any mesh tolerance and Mitsuba's dielectric cannot diffract, so lenses with
this surface have no tessellation (``mesh.tessellate`` raises): use them through the numpy tracer and
PSF path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .materials import Material
from .surfaces import Geometry

__all__ = ["DiffractiveLensSurface"]


@dataclass(frozen=True, eq=False)
class DiffractiveLensSurface(Geometry):
    """A flat surface with the phase of an ideal lens of ``focal_length_mm`` at ``design_wavelength_nm``.

    ``relief_material``: the medium of the relief (for the diffraction efficiency); ``order`` m.
    """

    focal_length_mm: float
    design_wavelength_nm: float
    relief_material: Material
    order: int = 1
    name: str = ""
    n_bracket: int = 2

    def __post_init__(self):
        if not (np.isfinite(self.focal_length_mm) and self.focal_length_mm != 0):
            raise ValueError(f"{self._label()}: focal_length_mm must be finite and non-zero, got {self.focal_length_mm!r}")
        self.relief_material.n(self.design_wavelength_nm)  # range check
        if int(self.order) != self.order or self.order == 0:
            raise ValueError(f"{self._label()}: order must be a non-zero integer, got {self.order!r}")

    def eval(self, r):
        r = np.asarray(r, dtype=np.float64)
        z = np.zeros_like(r)
        return z, z.copy(), z.copy()

    def eval01(self, r):
        r = np.asarray(r, dtype=np.float64)
        return np.zeros_like(r), np.zeros_like(r)

    def sag_range(self, r_max):
        return 0.0, 0.0

    def kick(self, x, y, wavelength_nm):
        """Transverse change of ``n d`` (2 components) at (x, y) for ``wavelength_nm``."""
        f = self.focal_length_mm
        s = np.sqrt(x * x + y * y + f * f)
        k = -self.order * (wavelength_nm / self.design_wavelength_nm) / s * np.sign(f)
        return k * x, k * y

    def efficiency(self, wavelength_nm) -> float:
        n = self.relief_material.n(wavelength_nm)
        n0 = self.relief_material.n(self.design_wavelength_nm)
        alpha = (self.design_wavelength_nm / wavelength_nm) * (n - 1) / (n0 - 1)
        return float(np.sinc(self.order - alpha) ** 2)

    def paraxial_power_extra(self, wavelength_nm) -> float:
        """Paraxial power (1/mm) of the phase: m lambda / (lambda_0 f_0)."""
        return self.order * wavelength_nm / (self.design_wavelength_nm * self.focal_length_mm)

    def to_dict(self) -> dict:
        return {"type": "diffractive_lens", "focal_length_mm": self.focal_length_mm,
                "design_wavelength_nm": self.design_wavelength_nm, "relief_material": self.relief_material.name,
                "order": self.order}
