"""Spot diagrams and the best-focus solver.

Rays of a field point
---------------------
A field angle ``theta`` (degrees, in the y-z plane) means an object point at
``(0, (s + z_stop) tan theta, -s)`` for an object distance ``s`` (a collimated beam at ``theta`` for
``s = inf``), so the chief ray through the stop centre makes the angle ``theta`` with the axis.
Pupil rays are aimed at an area-uniform "sunflower" pattern (Vogel spiral) on the stop disk when the
stop lies in front of the first surface; otherwise the first surface's plane is over-filled and the
stop clips.

Best focus (:func:`best_focus`)
-------------------------------
The film position ``sensor_z_mm`` maximises or minimises one of two criteria, over a list of field
angles and wavelengths with stated weights (returned in :class:`FocusResult`):

``"peak"`` (default)
    Encircled energy within a radius ``k_pixels * pixel_pitch_um`` around each field's PSF peak
    (estimated by the weighted coordinate-wise median of its spot, robust to the wide tail), summed
    with the weights and maximised. The circle has a soft edge (linear ramp of +-25 % of the
    radius) so the criterion is continuous in z. This is what the thin-plate lenses are used for:
    their sharp central peak (DESIGN.md: an RMS focus is pulled millimetres inside by the tail).
``"rms"``
    Polychromatic RMS spot radius about each field's centroid, squared, summed with the field
    weights and minimised. Rays that met a riser or fillet of a folded surface (``stray``) are left
    out of RMS figures: a few of them land millimetres away and would dominate any RMS; their
    share is reported separately (``stray_fraction``).

Both scan the span of the paraxial image planes of the wavelengths ``+- search_mm`` on a 0.1 mm grid, then refine with scipy's bounded
``minimize_scalar`` (xatol 1e-4 mm).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from .lens import DESIGN_WAVELENGTH_NM, Lens
from .paraxial import paraxial_image
from .trace import TraceResult, trace_rays

__all__ = ["FocusResult", "pupil_disk", "random_pupil_disk", "field_rays", "trace_field", "spot_points", "rms_spot_radius",
           "best_focus", "weighted_quantile", "weighted_median", "CRITERIA", "DEFAULT_WAVELENGTHS_NM"]

CRITERIA = ("peak", "rms")
#: F, d, C lines
DEFAULT_WAVELENGTHS_NM = (486.13, 587.56, 656.27)


def pupil_disk(n: int) -> np.ndarray:
    """(n, 2) area-uniform points on the unit disk (Vogel sunflower spiral, deterministic)."""
    i = np.arange(n) + 0.5
    r = np.sqrt(i / n)
    a = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def _sample_plane(lens: Lens) -> tuple[float, float, bool]:
    """(z of the pupil-sampling plane, its radius, exact) -- the stop if it is in front of the lens."""
    rs = 0.5 * lens.stop.diameter_mm
    if lens.kind != "refractive":
        return lens.stop.z_mm, rs, True
    s0 = lens.surfaces[0]
    lo = s0.z_vertex_mm + min(0.0, s0.geometry.sag_range(s0.semi_aperture_mm)[0])
    if lens.stop.z_mm <= lo + 1e-6:
        return lens.stop.z_mm, rs, True
    rmax = max(s.semi_aperture_mm for s in lens.surfaces)
    return s0.z_vertex_mm, 1.05 * max(rs, rmax), False


def random_pupil_disk(n: int, seed) -> np.ndarray:
    """(n, 2) independent area-uniform points on the unit disk (``seed``: an int, or a ``numpy.random.Generator``
    whose stream continues). Unlike the sunflower spiral, histograms of their images carry no moire pattern: the
    PSF-peak estimator uses these."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.random(n))
    a = 2.0 * np.pi * rng.random(n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def field_rays(lens: Lens, field_deg: float, object_distance_mm: float, n_pupil: int = 2000, *,
               seed: int | None = None):
    """Origins, directions and the sampled pupil area (mm^2) of rays from one field point.

    ``seed=None``: deterministic sunflower pupil; an int: seeded independent uniform samples."""
    zp, rp, _ = _sample_plane(lens)
    uv = (pupil_disk(n_pupil) if seed is None else random_pupil_disk(n_pupil, seed)) * rp
    th = np.deg2rad(field_deg)
    target = np.column_stack([uv, np.full(n_pupil, zp)])
    if np.isinf(object_distance_mm):
        d = np.tile([0.0, np.sin(th), np.cos(th)], (n_pupil, 1))
        # shift the sampling disk along y so the beam is centred on the stop centre
        target[:, 1] += (zp - lens.stop.z_mm) * np.tan(th)
        o = target - d * 100.0
    else:
        s = float(object_distance_mm)
        obj = np.array([0.0, (s + lens.stop.z_mm) * np.tan(th), -s])
        o = np.tile(obj, (n_pupil, 1))
        d = target - o
        d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d, np.pi * rp * rp


def trace_field(lens: Lens, field_deg: float, wavelength_nm: float, object_distance_mm: float = 1200.0,
                n_pupil: int = 2000) -> TraceResult:
    o, d, _ = field_rays(lens, field_deg, object_distance_mm, n_pupil)
    return trace_rays(lens, o, d, wavelength_nm)


def spot_points(tr: TraceResult, sensor_z_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(M, 2) hit points of the live rays on the plane ``z = sensor_z_mm`` and their weights."""
    a = tr.alive
    return tr.at_z(sensor_z_mm)[a], tr.weight[a]


def rms_spot_radius(points: np.ndarray, weights: np.ndarray) -> float:
    """Weighted RMS radius (mm) about the weighted centroid."""
    w = weights / weights.sum()
    c = w @ points
    return float(np.sqrt(w @ np.sum((points - c) ** 2, axis=1)))


@dataclass(frozen=True)
class FocusResult:
    """Best film position and how it was found."""

    sensor_z_mm: float
    criterion: str
    value: float
    paraxial_z_mm: float
    object_distance_mm: float
    fields_deg: tuple[float, ...]
    field_weights: tuple[float, ...]
    wavelengths_nm: tuple[float, ...]
    wavelength_weights: tuple[float, ...]
    radius_um: float | None = None
    rms_spot_um: dict = field(default_factory=dict)
    stray_fraction: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)

    @property
    def back_focus_mm(self) -> float:
        return self.sensor_z_mm

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    """The smallest ``x`` whose cumulative weight reaches the fraction ``q`` of the total."""
    o = np.argsort(x)
    cw = np.cumsum(w[o])
    return float(x[o][np.searchsorted(cw, q * cw[-1])])


def weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """:func:`weighted_quantile` at ``q = 0.5``."""
    return weighted_quantile(x, w, 0.5)


# the names used inside optics before they were public
_weighted_quantile, _weighted_median = weighted_quantile, weighted_median


def _bundles(lens, object_distance_mm, fields_deg, wavelengths_nm, n_pupil):
    """Per field: list of (p_xy, slope_xy, z0, weight*wl_weight) over wavelengths."""
    out = []
    for f in fields_deg:
        per = []
        for lam in wavelengths_nm:
            tr = trace_field(lens, f, lam, object_distance_mm, n_pupil)
            a = tr.alive
            p = tr.positions[a]
            d = tr.directions[a]
            per.append((p[:, :2], d[:, :2] / d[:, 2:3], p[:, 2], tr.weight[a], tr.stray[a]))
        out.append(per)
    return out


def _stack(per, wl_weights, n_pupil):
    xy = np.concatenate([b[0] for b in per])
    sl = np.concatenate([b[1] for b in per])
    z0 = np.concatenate([b[2] for b in per])
    tot = float(sum(wl_weights))
    w = np.concatenate([b[3] * ww / (tot * n_pupil) for b, ww in zip(per, wl_weights)])
    stray = np.concatenate([b[4] for b in per])
    return xy, sl, z0, w, stray


def best_focus(lens: Lens, object_distance_mm: float = 1200.0, *, criterion: str = "peak",
               fields_deg=(0.0,), field_weights=None, wavelengths_nm=DEFAULT_WAVELENGTHS_NM,
               wavelength_weights=None, pixel_pitch_um: float = 5.97, k_pixels: float = 2.0,
               n_pupil: int = 3000, search_mm: float = 6.0) -> FocusResult:
    """Film position ``sensor_z_mm`` of best focus for an object at ``object_distance_mm``.

    Parameters
    ----------
    criterion
        ``"peak"`` (default): maximise encircled energy within ``k_pixels * pixel_pitch_um``;
        ``"rms"``: minimise the weighted sum of squared polychromatic RMS spot radii.
    fields_deg, field_weights
        Field angles (deg) and their weights (default equal).
    wavelengths_nm, wavelength_weights
        Wavelengths and weights (default F, d, C lines, equal weights).

    Returns
    -------
    FocusResult
        With the criterion, its value, the weights used and the RMS spot (um) per field at the focus.
        Ideal lens: the Gaussian image plane. Pinhole: ``focal_length_mm`` (no focus; criterion "none").
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    fields = tuple(float(f) for f in np.atleast_1d(fields_deg))
    lams = tuple(float(x) for x in np.atleast_1d(wavelengths_nm))
    fw = tuple(float(x) for x in (np.ones(len(fields)) if field_weights is None else np.atleast_1d(field_weights)))
    ww = tuple(float(x) for x in (np.ones(len(lams)) if wavelength_weights is None else np.atleast_1d(wavelength_weights)))
    if len(fw) != len(fields) or len(ww) != len(lams):
        raise ValueError("field_weights / wavelength_weights must match fields_deg / wavelengths_nm in length")
    if lens.kind == "pinhole":
        return FocusResult(lens.focal_length_mm, "none", float("nan"), lens.focal_length_mm, object_distance_mm,
                           fields, fw, lams, ww)
    z_par, _ = paraxial_image(lens, object_distance_mm, DESIGN_WAVELENGTH_NM)
    bundles = [_stack(per, ww, n_pupil) for per in _bundles(lens, object_distance_mm, fields, lams, n_pupil)]
    radius = k_pixels * pixel_pitch_um * 1e-3
    delta = 0.25 * radius

    def pts(b, z, optical_only=False):
        xy, sl, z0, w, stray = b
        if optical_only:
            k = ~stray
            return xy[k] + sl[k] * (z - z0[k])[:, None], w[k]
        return xy + sl * (z - z0)[:, None], w

    def metric(z):
        total = 0.0
        for b, wf in zip(bundles, fw):
            p, w = pts(b, z, optical_only=criterion == "rms")
            if len(w) == 0:
                continue
            if criterion == "rms":
                c = (w @ p) / w.sum()
                total += wf * float((w @ np.sum((p - c) ** 2, axis=1)) / w.sum())
            else:
                cx = _weighted_median(p[:, 0], w)
                cy = _weighted_median(p[:, 1], w)
                rho = np.hypot(p[:, 0] - cx, p[:, 1] - cy)
                s = np.clip((radius + delta - rho) / (2 * delta), 0.0, 1.0)
                total -= wf * float(w @ s)
        return total

    if lens.kind == "ideal" and not np.isinf(object_distance_mm):
        zbest = z_par
    else:
        zs = [paraxial_image(lens, object_distance_mm, lam)[0] for lam in lams] + [z_par]
        grid = np.arange(min(zs) - search_mm, max(zs) + search_mm + 1e-9, 0.1)
        grid = grid[grid > lens.last_vertex_z_mm + 0.05]
        vals = np.array([metric(z) for z in grid])
        j = int(np.argmin(vals))
        lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
        res = minimize_scalar(metric, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
        zbest = float(res.x) if res.fun <= vals[j] else float(grid[j])
    val = metric(zbest)
    value = -val / sum(fw) if criterion == "peak" else float(np.sqrt(val / sum(fw)))
    rms, stray_frac = {}, {}
    for f, b in zip(fields, bundles):
        p, w = pts(b, zbest, optical_only=True)
        rms[f] = rms_spot_radius(p, w) * 1e3 if len(w) else float("nan")
        stray_frac[f] = float(b[3][b[4]].sum() / max(b[3].sum(), 1e-300))
    return FocusResult(float(zbest), criterion, float(value), float(z_par), float(object_distance_mm), fields, fw,
                       lams, ww, radius * 1e3 if criterion == "peak" else None, rms, stray_frac)

