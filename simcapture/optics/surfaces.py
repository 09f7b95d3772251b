"""Surface geometries: rotationally symmetric height functions z = h(r) about the optical axis.

Every geometry gives, for a radius ``r`` (mm, array), the sag ``h`` (mm, measured from the surface
vertex along +z), its derivatives ``dh/dr`` and ``d2h/dr2``, unit normals and curvatures. Public
methods (``sag``, ``slope``, ``normal``, ``curvature``) check their input and raise
:class:`SurfaceDomainError` (a ``ValueError``) naming the surface and the radius. The tracer uses the
unchecked ``eval(r)`` plus a C1 linear extension beyond the clear aperture (``eval_ext``): a ray that
lands outside is clipped afterwards, it never sees a NaN.

Even asphere (Zemax "Even Asphere", seed Table 1)::

    h(r) = c r^2 / (1 + sqrt(1 - (1+K) c^2 r^2)) + sum_{i=2..10} A_{2i} r^{2i},     c = 1/R

This form is stable for c -> 0 (flat, ``R = inf``) and for small r (no cancellation, unlike
``R - sqrt(R^2 - r^2)``). Derivatives::

    dh/dr   = c r / sqrt(1 - q) + sum 2i A_{2i} r^{2i-1},          q = (1+K) c^2 r^2
    d2h/dr2 = c / (1 - q)^{3/2} + sum 2i (2i-1) A_{2i} r^{2i-2}

The conic exists only where ``q < 1``: ``r < domain_radius_mm = 1/(|c| sqrt(1+K))`` for ``1+K > 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

__all__ = ["SurfaceDomainError", "Geometry", "EvenAsphere", "geometry_from_dict", "parse_radius"]


class SurfaceDomainError(ValueError):
    """A radius outside a surface's conic domain or its clear aperture."""


def parse_radius(value, field_name: str = "radius_mm") -> float:
    """Radius of curvature in mm; ``None``, ``"inf"``, ``"infinity"`` or ``inf`` mean flat."""
    if value is None or (isinstance(value, str) and value.strip().lower() in ("inf", "infinity", "+inf", "-inf")):
        return np.inf
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{field_name}: expected a number or 'inf', got {value!r}") from None
    if v == 0.0 or np.isnan(v):
        raise ValueError(f"{field_name}: must be non-zero (use 'inf' for a flat surface), got {value!r}")
    return v


class Geometry:
    """Base class: a rotationally symmetric height function. Subclasses implement ``eval``."""

    name: str = ""
    #: number of samples per ray used to bracket the first intersection (see ``trace``); 2 = the
    #: slab's entry and exit only (smooth surfaces: one crossing for rays travelling +z)
    n_bracket: int = 2

    # -- to implement ---------------------------------------------------------------------------
    def eval(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unchecked ``(h, dh/dr, d2h/dr2)`` at radii ``r >= 0`` inside the domain."""
        raise NotImplementedError

    def check_radius(self, r: np.ndarray) -> None:
        """Raise :class:`SurfaceDomainError` where ``r`` is outside the geometry's domain."""

    def sag_range(self, r_max: float) -> tuple[float, float]:
        """``(min h, max h)`` over ``0 <= r <= r_max``."""
        r = np.linspace(0.0, r_max, 4097)
        h = self.eval(r)[0]
        return float(h.min()), float(h.max())

    def to_dict(self) -> dict:
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------------
    def _label(self) -> str:
        return f"surface {self.name!r}" if self.name else f"{type(self).__name__}"

    def _checked(self, r) -> np.ndarray:
        r = np.abs(np.asarray(r, dtype=np.float64))
        if np.any(~np.isfinite(r)):
            raise SurfaceDomainError(f"{self._label()}: radius must be finite, got {r[~np.isfinite(r)].ravel()[0]!r}")
        self.check_radius(r)
        return r

    def sag(self, r) -> np.ndarray:
        """Sag h(r) in mm (checked)."""
        return self.eval(self._checked(r))[0]

    def slope(self, r) -> np.ndarray:
        """dh/dr (checked)."""
        return self.eval(self._checked(r))[1]

    def sag_second_derivative(self, r) -> np.ndarray:
        return self.eval(self._checked(r))[2]

    def curvature(self, r) -> tuple[np.ndarray, np.ndarray]:
        """Principal curvatures ``(meridional, sagittal)`` in 1/mm at radius ``r`` (checked).

        meridional = h'' / (1+h'^2)^{3/2}; sagittal = h' / (r sqrt(1+h'^2)) (-> h''(0) on axis).
        """
        r = self._checked(r)
        _, h1, h2 = self.eval(r)
        g = np.sqrt(1.0 + h1 * h1)
        km = h2 / g ** 3
        with np.errstate(invalid="ignore", divide="ignore"):
            ks = np.where(r > 0, h1 / (np.where(r > 0, r, 1.0) * g), h2)
        return km, ks

    def normal(self, x, y) -> np.ndarray:
        """Unit normals (..., 3) at (x, y), oriented toward +z: (-h' x/r, -h' y/r, 1)/sqrt(1+h'^2)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        r = self._checked(np.hypot(x, y))
        h1 = self.eval(r)[1]
        return normals_from_slope(x, y, r, h1)

    def eval01(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(h, dh/dr)`` only (the tracer's inner loop); subclasses may skip h''."""
        h, h1, _ = self.eval(r)
        return h, h1

    def eval_ext(self, r: np.ndarray, r_lim: float):
        """``(h, dh/dr)`` continued C1-linearly beyond ``r_lim`` (used by the tracer; no NaN anywhere)."""
        rc = np.minimum(r, r_lim)
        h, h1 = self.eval01(rc)
        return h + h1 * (r - rc), h1


def normals_from_slope(x, y, r, h1) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(r > 0, h1 / np.where(r > 0, r, 1.0), 0.0)
    g = 1.0 / np.sqrt(1.0 + h1 * h1)
    return np.stack([-s * x * g, -s * y * g, g], axis=-1)


@dataclass(frozen=True)
class EvenAsphere(Geometry):
    """Even asphere ``h(r) = c r^2/(1+sqrt(1-(1+K)c^2 r^2)) + sum A_{2i} r^{2i}`` (i = 2..10).

    Parameters
    ----------
    radius_mm
        Vertex radius of curvature R (mm); ``inf`` for a plane. Sign: R > 0 means the centre of
        curvature lies at larger z (the surface bulges toward -z, the scene).
    conic
        Conic constant K (0 sphere, -1 paraboloid).
    aspheric
        ``(A4, A6, ..., A20)``: coefficients of r^4 .. r^20 in mm^(1-2i); at most 9 values.
    name
        Used in error messages.
    """

    radius_mm: float = np.inf
    conic: float = 0.0
    aspheric: tuple[float, ...] = ()
    name: str = ""
    n_bracket: int = field(default=2, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "radius_mm", parse_radius(self.radius_mm, f"{self._label()} radius_mm"))
        try:
            object.__setattr__(self, "conic", float(self.conic))
            object.__setattr__(self, "aspheric", tuple(float(a) for a in self.aspheric))
        except (TypeError, ValueError):
            raise ValueError(f"{self._label()}: conic must be a number and aspheric a sequence of numbers "
                             f"(A4, A6, ...), got {self.conic!r}, {self.aspheric!r}") from None
        if len(self.aspheric) > 9:
            raise ValueError(f"{self._label()}: at most 9 aspheric coefficients (A4..A20), got {len(self.aspheric)}")
        if not all(np.isfinite(a) for a in (self.conic, *self.aspheric)):
            raise ValueError(f"{self._label()}: conic and aspheric coefficients must be finite")

    @property
    def c(self) -> float:
        return 0.0 if np.isinf(self.radius_mm) else 1.0 / self.radius_mm

    @property
    def domain_radius_mm(self) -> float:
        """Largest r of the conic's domain (``inf`` for planes and hyperboloids with 1+K <= 0)."""
        k = (1.0 + self.conic) * self.c ** 2
        return np.inf if k <= 0 else 1.0 / np.sqrt(k)

    def check_radius(self, r):
        rd = self.domain_radius_mm
        if np.isfinite(rd) and np.any(r >= rd):
            bad = float(r[r >= rd].ravel()[0]) if np.ndim(r) else float(r)
            raise SurfaceDomainError(
                f"{self._label()}: r = {bad:.6g} mm is outside the conic's domain r < {rd:.6g} mm "
                f"(1 - (1+K) c^2 r^2 <= 0 for R = {self.radius_mm:g} mm, K = {self.conic:g}); "
                f"reduce the aperture or change R/K")

    def eval01(self, r):
        r = np.asarray(r, dtype=np.float64)
        c, k = self.c, 1.0 + self.conic
        r2 = r * r
        if c == 0.0:
            h = np.zeros_like(r)
            h1 = np.zeros_like(r)
        else:
            s = np.sqrt(np.maximum(1.0 - k * c * c * r2, 1e-300))
            h = c * r2 / (1.0 + s)
            h1 = c * r / s
        if self.aspheric:
            p = np.zeros_like(r)
            p1 = np.zeros_like(r)
            for j in range(len(self.aspheric) - 1, -1, -1):
                a = self.aspheric[j]
                p = p * r2 + a
                p1 = p1 * r2 + 2 * (j + 2) * a
            h = h + p * r2 * r2
            h1 = h1 + p1 * r2 * r
        return h, h1

    def eval(self, r):
        r = np.asarray(r, dtype=np.float64)
        c, k = self.c, 1.0 + self.conic
        r2 = r * r
        if c == 0.0:
            h = np.zeros_like(r)
            h1 = np.zeros_like(r)
            h2 = np.zeros_like(r)
        else:
            # clamp inside the domain: callers check or clip; no NaN leaks from here
            s = np.sqrt(np.maximum(1.0 - k * c * c * r2, 1e-300))
            h = c * r2 / (1.0 + s)
            h1 = c * r / s
            h2 = c / (s * s * s)
        if self.aspheric:
            # Horner in r^2 for h, h', h''
            n = len(self.aspheric)
            p = np.zeros_like(r)
            p1 = np.zeros_like(r)
            p2 = np.zeros_like(r)
            for j in range(n - 1, -1, -1):
                e = 2 * (j + 2)  # exponent of r
                a = self.aspheric[j]
                p = p * r2 + a
                p1 = p1 * r2 + e * a
                p2 = p2 * r2 + e * (e - 1) * a
            r4 = r2 * r2
            h = h + p * r4
            h1 = h1 + p1 * r2 * r
            h2 = h2 + p2 * r2
        return h, h1, h2

    def conic_guess(self, rays, z_vertex_mm: float) -> np.ndarray:
        """Ray parameter t of the intersection with the base conic (no aspheric terms), NaN if none.

        ``rays = (px, py, pz, dx, dy, dz)``. With P = p - (0, 0, z_v) the conic is
        ``c (x^2 + y^2) + c (1+K) z^2 - 2 z = 0``; the root continuous with the vertex plane
        (``t = -P_z/d_z`` as c -> 0) is ``C/q``, ``q = -(B + sign(B) sqrt(B^2 - 4AC))/2``.
        """
        px, py, pz, dx, dy, dz = rays
        c, k1 = self.c, 1.0 + self.conic
        qz = pz - z_vertex_mm
        A = c * (dx * dx + dy * dy) + c * k1 * dz * dz
        B = 2 * c * (px * dx + py * dy) + 2 * c * k1 * qz * dz - 2 * dz
        C = c * (px * px + py * py) + c * k1 * qz * qz - 2 * qz
        disc = B * B - 4 * A * C
        q = -0.5 * (B + np.where(B >= 0, 1.0, -1.0) * np.sqrt(np.where(disc >= 0, disc, np.nan)))
        return C / q

    def flipped(self) -> "EvenAsphere":
        """The same surface seen from the other side (z -> -z): R -> -R, A -> -A, K unchanged."""
        return EvenAsphere(-self.radius_mm, self.conic, tuple(-a for a in self.aspheric), self.name)

    def with_name(self, name: str) -> "EvenAsphere":
        return EvenAsphere(self.radius_mm, self.conic, self.aspheric, name)

    def to_dict(self) -> dict:
        return {"type": "even_asphere",
                "radius_mm": "inf" if np.isinf(self.radius_mm) else self.radius_mm,
                "conic": self.conic, "aspheric": list(self.aspheric)}


def geometry_from_dict(d: Mapping, name: str = "") -> Geometry:
    """Build a geometry from its ``to_dict`` form. ``type``: ``even_asphere`` (default) or ``fresnel``."""
    if not isinstance(d, Mapping):
        raise ValueError(f"surface {name!r}: geometry must be a dict, got {type(d).__name__}")
    typ = d.get("type", "even_asphere")
    if typ == "even_asphere":
        if "radius_mm" not in d:
            raise ValueError(f"surface {name!r}: missing field 'radius_mm' (use 'inf' for a flat surface)")
        unknown = set(d) - {"type", "radius_mm", "conic", "aspheric"}
        if unknown:
            raise ValueError(f"surface {name!r}: unknown geometry field(s) {sorted(unknown)}; "
                             f"valid: radius_mm, conic, aspheric")
        return EvenAsphere(d["radius_mm"], d.get("conic", 0.0), tuple(d.get("aspheric", ())), name)
    raise ValueError(f"surface {name!r}: unknown geometry type {typ!r}; valid: even_asphere "
                     f"(fold a surface with the surface field 'fresnel')")
