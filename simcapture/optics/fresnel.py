"""Fresnel folding of a rotationally symmetric surface into zones, with risers and valley fillets.

Folding keeps the local slope of a surface (so the refraction of each ray) and removes its bulk:
the sag is cut into zones, and each zone's profile is shifted back toward the vertex plane::

    h_fold(r) = h(r) - h(r_k)          for r_k <= r < r_{k+1}      (r_0 = 0)

Zone boundaries ``r_k`` come from one of (exactly one):

* ``zone_depth_mm`` -- constant depth d: ``|h(r_k)| = k d`` (the default of the presets, 0.2 mm);
* ``n_zones`` -- constant depth ``|h(r_max)| / n_zones``;
* ``zone_width_mm`` -- constant radial width w: ``r_k = k w`` (the depth then varies).

Real geometry at each boundary (in the meridional plane, ``u`` = depth into the material):

* **Riser**: the wall from the crest ``(r_k, u = 0)`` of zone k down into the groove, tilted by the
  draft angle ``draft_deg`` from the optical axis so that the groove opens toward the air
  (``r = r_k - u tan(draft)``). It meets the end of zone k-1's profile at the valley.
* **Valley fillet**: the diamond tool's rounded tip (radius ``fillet_radius_mm``, 16 um in the
  supplement) cannot cut the sharp valley: the valley is the circle of that radius tangent to the
  zone profile and to the riser. Light through it is not refracted as designed (a contrast-loss
  source the supplement names).

Every piece is a height function of r (the draft must be > 0), so the folded surface is a continuous,
piecewise-smooth ``h(r)`` with a corner only at each crest. The tracer brackets its first crossing on
samples at every piece boundary it crosses (``breakpoints_mm``); the mesh duplicates the crest rings.

``zones()`` reports per zone: radii, depth, riser and fillet widths; ``lost_area_fraction`` the
fraction of the aperture area ``pi r_max^2`` covered by risers and fillets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from .surfaces import EvenAsphere, Geometry

__all__ = ["FresnelSurface", "fold_surface", "Zone"]


@dataclass(frozen=True)
class Zone:
    """One Fresnel zone: ``r_start <= r < r_end`` (mm)."""

    index: int
    r_start_mm: float
    r_end_mm: float
    depth_mm: float
    fillet_start_mm: float  # where the fillet leaves the optical profile (= r_end for the last zone)
    riser_start_mm: float  # where the riser leaves the fillet

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def fold_surface(base: EvenAsphere, r_max_mm: float, material_side: int, *, zone_depth_mm=None, n_zones=None,
                 zone_width_mm=None, draft_deg: float = 2.0, fillet_radius_mm: float = 0.016) -> "FresnelSurface":
    """Fold ``base`` over ``0 <= r <= r_max_mm``; ``material_side`` +1 if the solid lies at larger z.

    Raises
    ------
    ValueError
        Naming the parameter: none or several of the zone options, non-positive values, a draft
        outside (0, 45) degrees, a sag that leaves the material or is not monotone, or a zone too
        narrow for its fillet and riser.
    """
    given = {k: v for k, v in (("zone_depth_mm", zone_depth_mm), ("n_zones", n_zones),
                               ("zone_width_mm", zone_width_mm)) if v is not None}
    if len(given) != 1:
        raise ValueError(f"give exactly one of zone_depth_mm, n_zones, zone_width_mm (got {sorted(given) or 'none'})")
    if not (0.0 < float(draft_deg) < 45.0):
        raise ValueError(f"draft_deg must be in (0, 45) degrees (a vertical riser is not a height function; "
                         f"use e.g. 0.5), got {draft_deg!r}")
    if not (float(fillet_radius_mm) >= 0.0):
        raise ValueError(f"fillet_radius_mm must be >= 0, got {fillet_radius_mm!r}")
    s = 1 if material_side > 0 else -1
    r = np.linspace(0.0, r_max_mm, 8193)
    h, h1, _ = base.eval(r)
    u = s * h
    if u[-1] <= 0:
        raise ValueError(f"surface {base.name!r}: its sag leaves the material (the surface is concave toward "
                         f"the air); folding such a surface is not supported")
    if np.any(s * h1[1:] < 0):
        raise ValueError(f"surface {base.name!r}: the sag is not monotone over r <= {r_max_mm} mm; cannot fold")
    total = float(u[-1])

    def r_at_depth(t):
        return brentq(lambda x: s * base.eval(np.array([x]))[0][0] - t, 0.0, r_max_mm, xtol=1e-14, rtol=1e-15)

    if zone_depth_mm is not None:
        d = float(zone_depth_mm)
        if not d > 0:
            raise ValueError(f"zone_depth_mm must be > 0, got {zone_depth_mm!r}")
        ks = np.arange(1, int(np.floor(total / d)) + 1)
        bounds = [r_at_depth(k * d) for k in ks if k * d < total * (1 - 1e-12)]
    elif n_zones is not None:
        if int(n_zones) != n_zones or n_zones < 1:
            raise ValueError(f"n_zones must be an integer >= 1, got {n_zones!r}")
        d = total / int(n_zones)
        bounds = [r_at_depth(k * d) for k in range(1, int(n_zones))]
    else:
        w = float(zone_width_mm)
        if not w > 0:
            raise ValueError(f"zone_width_mm must be > 0, got {zone_width_mm!r}")
        bounds = list(np.arange(w, r_max_mm * (1 - 1e-12), w))
    spec = dict(given, draft_deg=float(draft_deg), fillet_radius_mm=float(fillet_radius_mm))
    return FresnelSurface(base, float(r_max_mm), s, tuple(float(b) for b in bounds), float(draft_deg),
                          float(fillet_radius_mm), spec, name=base.name)


@dataclass(frozen=True, eq=False)
class FresnelSurface(Geometry):
    """A folded surface (see the module docstring); build it with :func:`fold_surface`."""

    base: EvenAsphere
    r_max_mm: float
    sign: int  # +1: the sag grows toward +z (into a solid at larger z)
    boundaries_mm: tuple[float, ...]
    draft_deg: float
    fillet_radius_mm: float
    spec: dict = field(default_factory=dict)
    name: str = ""
    n_bracket: int = 64  # only used if breakpoints_mm were unavailable

    def __post_init__(self):
        self._build()

    # ---- construction -------------------------------------------------------------------------
    def _u(self, r, offset):
        h, h1, h2 = self.base.eval(np.atleast_1d(np.asarray(r, dtype=np.float64)))
        return self.sign * (h - offset), self.sign * h1, self.sign * h2

    def _build(self):
        ta = np.tan(np.deg2rad(self.draft_deg))
        rho = self.fillet_radius_mm
        edges = [0.0, *self.boundaries_mm, self.r_max_mm]
        offsets = [float(self.base.eval(np.array([e]))[0][0]) for e in edges[:-1]]
        # pieces: (kind, r_a, r_b, params); kinds 0 profile, 1 arc, 2 riser
        kinds, ra, rb, off, cr, cu, rk, sharp = [], [], [], [], [], [], [], []
        zones = []
        for j in range(len(edges) - 1):
            r0, r1 = edges[j], edges[j + 1]
            o = offsets[j]
            last = j == len(edges) - 2
            if last:
                kinds.append(0), ra.append(r0), rb.append(r1), off.append(o), cr.append(0.0), cu.append(0.0)
                rk.append(0.0), sharp.append(j > 0)
                zones.append(Zone(j, r0, r1, float(self._u(r1, o)[0][0]), r1, r1))
                continue
            # valley V: profile of zone j meets the riser of boundary r1
            def riser_gap(x):
                return self._u(x, o)[0][0] - (r1 - x) / ta

            lo = max(r0, r1 - (self._u(r1, o)[0][0] + 1e-9) * ta - 1e-9)
            if riser_gap(lo) > 0:
                lo = r0
            if riser_gap(lo) > 0:
                raise ValueError(f"surface {self.name!r}: zone {j} ({r0:.4g}-{r1:.4g} mm) is too narrow for a "
                                 f"riser with draft_deg={self.draft_deg}")
            rv = brentq(riser_gap, lo, r1, xtol=1e-15, rtol=1e-15)
            if rho > 0:
                def tangency(x):
                    uu, u1, _ = self._u(x, o)
                    nrm = np.hypot(u1[0], 1.0)
                    c_r, c_u = x + rho * u1[0] / nrm, uu[0] - rho / nrm
                    return (r1 - c_r - c_u * ta) * np.cos(np.arctan(ta)) - rho

                a = rv
                step = rho
                while tangency(a) < 0:
                    a -= step
                    step *= 2
                    if a <= r0:
                        raise ValueError(f"surface {self.name!r}: zone {j} ({r0:.4g}-{r1:.4g} mm) is too narrow "
                                         f"for a {rho * 1e3:g} um fillet; use a larger zone_depth_mm / zone_width_mm "
                                         f"or a smaller fillet_radius_mm")
                x1 = brentq(tangency, a, rv, xtol=1e-15, rtol=1e-15)
                uu, u1, _ = self._u(x1, o)
                nrm = np.hypot(u1[0], 1.0)
                c_r, c_u = x1 + rho * u1[0] / nrm, uu[0] - rho / nrm
                alpha = np.arctan(ta)
                x2 = c_r + rho * np.cos(alpha)
                depth = float(c_u + rho)  # the lowest point of the fillet circle (x1 < c_r < x2)
                for kd, a_, b_, o_, cr_, cu_ in ((0, r0, x1, o, 0, 0), (1, x1, x2, o, c_r, c_u), (2, x2, r1, o, 0, 0)):
                    kinds.append(kd), ra.append(a_), rb.append(b_), off.append(o_), cr.append(cr_), cu.append(cu_)
                    rk.append(r1), sharp.append(j > 0 and kd == 0)
                zones.append(Zone(j, r0, r1, depth, float(x1), float(x2)))
            else:
                depth = float(self._u(rv, o)[0][0])
                for kd, a_, b_ in ((0, r0, rv), (2, rv, r1)):
                    kinds.append(kd), ra.append(a_), rb.append(b_), off.append(o), cr.append(0.0), cu.append(0.0)
                    rk.append(r1), sharp.append((j > 0 and kd == 0) or kd == 2)
                zones.append(Zone(j, r0, r1, depth, float(rv), float(rv)))
        st = object.__setattr__
        st(self, "_kinds", np.array(kinds))
        st(self, "_ra", np.array(ra))
        st(self, "_rb", np.array(rb))
        st(self, "_off", np.array(off))
        st(self, "_cr", np.array(cr))
        st(self, "_cu", np.array(cu))
        st(self, "_rk", np.array(rk))
        st(self, "_sharp", np.array(sharp))
        st(self, "_tan", ta)
        st(self, "_zones", tuple(zones))

    # ---- geometry interface ---------------------------------------------------------------------
    @property
    def breakpoints_mm(self) -> np.ndarray:
        """Radii where the height function changes formula (the tracer samples each piece)."""
        return self._ra[1:]

    def _eval_pieces(self, idx, r):
        s = self.sign
        h_b, h1_b, h2_b = self.base.eval(r)
        kind = self._kinds[idx]
        h = h_b - self._off[idx]
        h1 = h1_b.copy()
        h2 = h2_b.copy()
        arc = kind == 1
        if np.any(arc):
            rho = self.fillet_radius_mm
            dr = r[arc] - self._cr[idx][arc]
            q = np.sqrt(np.maximum(rho * rho - dr * dr, 1e-30))
            h[arc] = s * (self._cu[idx][arc] + q)
            h1[arc] = s * (-dr / q)
            h2[arc] = s * (-rho * rho / q ** 3)
        ris = kind == 2
        if np.any(ris):
            h[ris] = s * (self._rk[idx][ris] - r[ris]) / self._tan
            h1[ris] = -s / self._tan
            h2[ris] = 0.0
        return h, h1, h2

    def eval01(self, r):
        """``(h, dh/dr)`` without the second derivative (the tracer's inner loop)."""
        r = np.asarray(r, dtype=np.float64)
        idx = np.clip(np.searchsorted(self._ra, r, side="right") - 1, 0, len(self._ra) - 1)
        s = self.sign
        h, h1 = self.base.eval01(r)
        h = h - self._off[idx]
        kind = self._kinds[idx]
        arc = kind == 1
        if arc.any():
            rho = self.fillet_radius_mm
            dr = r[arc] - self._cr[idx[arc]]
            q = np.sqrt(np.maximum(rho * rho - dr * dr, 1e-30))
            h[arc] = s * (self._cu[idx[arc]] + q)
            h1[arc] = s * (-dr / q)
        ris = kind == 2
        if ris.any():
            h[ris] = s * (self._rk[idx[ris]] - r[ris]) / self._tan
            h1[ris] = -s / self._tan
        return h, h1

    def eval(self, r):
        r = np.asarray(r, dtype=np.float64)
        shape = r.shape
        rf = r.ravel()
        idx = np.clip(np.searchsorted(self._ra, rf, side="right") - 1, 0, len(self._ra) - 1)
        h, h1, h2 = self._eval_pieces(idx, rf)
        return h.reshape(shape), h1.reshape(shape), h2.reshape(shape)

    def check_radius(self, r):
        self.base.check_radius(r)

    def is_optical(self, r) -> np.ndarray:
        """True where r lies on a zone's optical profile, False on fillets and risers."""
        r = np.asarray(r, dtype=np.float64)
        idx = np.clip(np.searchsorted(self._ra, r, side="right") - 1, 0, len(self._ra) - 1)
        return self._kinds[idx] == 0

    def sag_range(self, r_max):
        r = np.concatenate([np.linspace(0.0, r_max, 8193), self._ra, self._rb,
                            np.clip(self._cr[self._kinds == 1], 0, r_max)])
        r = r[r <= r_max]
        h = self.eval(r)[0]
        rho = self.fillet_radius_mm
        return float(h.min()) - rho * 1e-6, float(h.max()) + rho * 1e-6

    def pieces(self):
        from .mesh import Piece

        out = []
        names = {0: "smooth", 1: "arc", 2: "line"}
        for i in range(len(self._ra)):
            k = int(self._kinds[i])
            out.append(Piece(names[k], float(self._ra[i]), float(self._rb[i]), index=i, sharp_start=bool(self._sharp[i]),
                             center=(float(self._cr[i]), float(self.sign * self._cu[i])) if k == 1 else None,
                             radius=self.fillet_radius_mm if k == 1 else None))
        return out

    def piece_eval(self, piece, r):
        r = np.asarray(r, dtype=np.float64)
        return self._eval_pieces(np.full(r.shape, piece.index), r)

    # ---- report ----------------------------------------------------------------------------------
    def zones(self) -> tuple[Zone, ...]:
        return self._zones

    def lost_area_fraction(self) -> dict:
        """Fractions of the aperture area pi r_max^2 covered by fillets and risers (annuli)."""
        a = np.pi * self.r_max_mm ** 2
        fil = sum(np.pi * (z.riser_start_mm ** 2 - z.fillet_start_mm ** 2) for z in self._zones[:-1])
        ris = sum(np.pi * (z.r_end_mm ** 2 - z.riser_start_mm ** 2) for z in self._zones[:-1])
        return {"fillets": float(fil / a), "risers": float(ris / a), "total": float((fil + ris) / a)}

    def report(self) -> dict:
        z = self._zones
        return {"surface": self.name, "n_zones": len(z), "spec": dict(self.spec),
                "max_depth_mm": float(max(q.depth_mm for q in z)),
                "zone_radii_mm": [q.r_end_mm for q in z[:-1]],
                "zone_depths_mm": [q.depth_mm for q in z],
                "min_zone_width_mm": float(min(q.r_end_mm - q.r_start_mm for q in z)),
                "lost_area_fraction": self.lost_area_fraction()}

    def to_dict(self) -> dict:
        return {"type": "fresnel", "base": self.base.to_dict(), "r_max_mm": self.r_max_mm, **self.spec}
