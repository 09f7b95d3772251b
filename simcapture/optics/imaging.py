"""Field-dependent imaging data: chief rays, image height (distortion), relative illumination.

Chief ray
    The ray from the field point through the centre of the aperture stop. With the stop in front of
    the lens it is aimed straight at the stop centre; with the stop inside or behind the lens the
    launch point on the first vertex plane is solved (scipy ``brentq``) so that the traced ray
    crosses the stop plane on the axis.

Distortion
    ``D(theta) = y_chief(theta) / y_ideal(theta) - 1`` at the film plane, with the ideal
    (paraxial) height ``y_ideal = tan(theta) * lim_{t->0} y_chief(t)/tan(t)`` (evaluated at
    ``t = 1e-4 rad``): rectilinear mapping of the lens' own paraxial scale, so ``D`` is the pure
    distortion (barrel < 0), independent of focus errors of the scale.

Relative illumination
    Image irradiance of a Lambertian object of uniform radiance, relative to the axis. For an
    object patch ``dA`` at field theta the flux through the lens is
    ``L dA sum_pupil T_i cos(a_i) cos(b_i) / d_i^2 * (A_pupil / N)`` (area-uniform pupil samples;
    a = b: object plane and pupil plane are both normal to z; ``T`` the Fresnel transmittance, 0 for
    clipped/TIR rays) and it lands on ``dA * m_t * m_r`` (tangential ``y_img/y_obj`` and radial
    ``dy_img/dy_obj`` magnification of the chief ray). Vignetting, cos^4, pupil distortion and
    distortion all come out of the trace.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import brentq

from .focus import _sample_plane, field_rays
from .lens import DESIGN_WAVELENGTH_NM, ApertureStop, Lens
from .trace import trace_rays

__all__ = ["chief_ray", "image_height", "distortion", "relative_illumination", "Distortion"]

_SMALL_RAD = 1e-4


def _object_point(lens: Lens, field_deg: float, object_distance_mm: float):
    th = np.deg2rad(field_deg)
    if np.isinf(object_distance_mm):
        return None, np.array([0.0, np.sin(th), np.cos(th)])
    s = float(object_distance_mm)
    return np.array([0.0, (s + lens.stop.z_mm) * np.tan(th), -s]), None


def chief_ray(lens: Lens, field_deg: float, object_distance_mm: float = 1200.0,
              wavelength_nm: float = DESIGN_WAVELENGTH_NM):
    """(origin (3,), direction (3,)) of the chief ray of a field angle (deg) in object space."""
    obj, dinf = _object_point(lens, field_deg, object_distance_mm)
    zp, _, exact = _sample_plane(lens)
    th = np.deg2rad(field_deg)

    def launch(y):
        tgt = np.array([0.0, y, zp])
        if obj is None:
            return tgt - dinf * 100.0, dinf
        d = tgt - obj
        return obj, d / np.linalg.norm(d)

    if exact or lens.kind != "refractive":
        return launch(0.0 if obj is not None else (zp - lens.stop.z_mm) * np.tan(th))
    # stop inside/behind: the crossing height at the stop plane of the partial system before it
    before = tuple(s for s in lens.surfaces if s.z_vertex_mm < lens.stop.z_mm)
    part = replace(lens, surfaces=before, stop=ApertureStop(lens.stop.z_mm, 1e6),
                   focal_length_mm=lens.focal_length_mm, prescription=None)

    def miss(y):
        o, d = launch(y)
        if not part.surfaces:
            p, dd = o, d
        else:
            tr = trace_rays(part, o[None], d[None], wavelength_nm)
            if not tr.alive[0]:
                return np.nan
            p, dd = tr.positions[0], tr.directions[0]
        return p[1] + dd[1] * (lens.stop.z_mm - p[2]) / dd[2]

    r = max(s.semi_aperture_mm for s in lens.surfaces)
    ys = np.linspace(-r, r, 41)
    ms = np.array([miss(y) for y in ys])
    ok = np.isfinite(ms)
    sgn = np.nonzero(ok[:-1] & ok[1:] & (np.sign(ms[:-1]) != np.sign(ms[1:])))[0]
    if len(sgn) == 0:
        raise ValueError(f"lens {lens.name!r}: no chief ray through the stop centre at field {field_deg} deg")
    j = sgn[np.argmin(np.abs(ys[sgn]))]
    return launch(brentq(miss, ys[j], ys[j + 1], xtol=1e-13))


def image_height(lens: Lens, field_deg, sensor_z_mm: float, object_distance_mm: float = 1200.0,
                 wavelength_nm: float = DESIGN_WAVELENGTH_NM) -> np.ndarray:
    """Chief-ray height (mm, y) on the film plane for each field angle (NaN where it is clipped)."""
    out = []
    for f in np.atleast_1d(field_deg):
        o, d = chief_ray(lens, float(f), object_distance_mm, wavelength_nm)
        tr = trace_rays(lens, o[None], d[None], wavelength_nm)
        out.append(tr.at_z(sensor_z_mm)[0, 1] if tr.alive[0] else np.nan)
    return np.array(out)


@dataclass(frozen=True)
class Distortion:
    fields_deg: tuple[float, ...]
    image_height_mm: tuple[float, ...]
    ideal_height_mm: tuple[float, ...]
    distortion_pct: tuple[float, ...]
    paraxial_scale_mm: float  # d y / d tan(theta) at the axis: the effective focal length of the mapping

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def distortion(lens: Lens, fields_deg, sensor_z_mm: float, object_distance_mm: float = 1200.0,
               wavelength_nm: float = DESIGN_WAVELENGTH_NM) -> Distortion:
    """Chief-ray image height vs the lens' own rectilinear (paraxial) mapping, in percent."""
    f = np.atleast_1d(np.asarray(fields_deg, dtype=np.float64))
    small = np.rad2deg(_SMALL_RAD)
    y0 = image_height(lens, [small], sensor_z_mm, object_distance_mm, wavelength_nm)[0]
    scale = y0 / np.tan(_SMALL_RAD)
    y = image_height(lens, f, sensor_z_mm, object_distance_mm, wavelength_nm)
    ideal = scale * np.tan(np.deg2rad(f))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(f != 0, (y / ideal - 1.0) * 100.0, 0.0)
    return Distortion(tuple(f.tolist()), tuple(y.tolist()), tuple(ideal.tolist()), tuple(d.tolist()), float(scale))


def relative_illumination(lens: Lens, fields_deg, sensor_z_mm: float, object_distance_mm: float = 1200.0,
                          wavelength_nm: float = DESIGN_WAVELENGTH_NM, n_pupil: int = 4000) -> np.ndarray:
    """Image irradiance at each field relative to the axis (see the module docstring)."""
    s = 1e8 if np.isinf(object_distance_mm) else float(object_distance_mm)
    f = np.atleast_1d(np.asarray(fields_deg, dtype=np.float64))

    def flux_density(field):
        o, d, area = field_rays(lens, field, s, n_pupil)
        tr = trace_rays(lens, o, d, wavelength_nm)
        zp = _sample_plane(lens)[0]
        dist = (zp - o[:, 2]) / d[:, 2]
        cos2 = d[:, 2] ** 2
        return float(np.sum(tr.weight * cos2 / dist ** 2) * area / n_pupil)

    def magnifications(field):
        th = np.deg2rad(field)
        dth = 1e-4
        ts = np.array([th - dth, th, th + dth]) if field > 0 else np.array([0.0, dth, 2 * dth])
        y_obj = (s + lens.stop.z_mm) * np.tan(ts)
        y_img = image_height(lens, np.rad2deg(ts), sensor_z_mm, s, wavelength_nm)
        if field > 0:
            return y_img[1] / y_obj[1], (y_img[2] - y_img[0]) / (y_obj[2] - y_obj[0])
        m = (y_img[1] - y_img[0]) / (y_obj[1] - y_obj[0])
        return m, m

    def irradiance(field):
        mt, mr = magnifications(field)
        return flux_density(field) / abs(mt * mr)

    e0 = irradiance(0.0)
    return np.array([irradiance(x) / e0 for x in f])
