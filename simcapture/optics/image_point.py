"""The image point: where a display point lands on the film (one definition for GT, PSF maps, fast path).

Definition
----------
The image point of a display point at radius ``rho`` (mm, on the display plane ``z = -object_distance``)
is the **PSF peak at the focus wavelength** (:func:`simcapture.optics.peak.psf_peak`): the maximum of
the PSF convolved with one native sensor pixel (5.97 um), found on a 1/5-pixel histogram and refined
below a bin. A checkerboard calibration, a network trained on aligned pairs and a human all see this
point; the chief ray and the rays' median lie elsewhere (the median is 10-115 px outside the peak at
5-26 deg for the calibrated 3 mm lens).

Distinct peaks and the stated fallback
--------------------------------------
A deep-Fresnel lens forms its peak from the caustic of one zone; as the field grows another zone's
caustic takes over, and near each hand-over two maxima of similar height compete (their order flips
between ray seeds, so "the" maximum jumps by 3-23 px). A peak is **distinct** when its one-pixel
irradiance is at least :data:`~simcapture.optics.peak.DISTINCT_RATIO` (1.5) times the largest one found
beyond 2 px of it (and 3x the tail's 99th percentile). For the calibrated 3 mm lens, 400k rays per
field at 0.25 deg steps: distinct at about 0.25-4.5, 17.25-22.5 and 23.25-24.25 deg (fields at a ratio near 1.5, e.g. 3.5, 4.25, 22.5, flip between seeds); not distinct at 4.75-17
deg (ratios 1.0-1.36), 22.5-23 deg and beyond 24 deg.

Fallback rule: where the peak is not distinct, the image point lies at the **scale**
``s = r / tan(theta)`` interpolated between the nearest distinct fields (PCHIP in ``theta``: monotone,
no overshoot; held constant beyond the outermost distinct field and inside the innermost one). The
mapping is then continuous and monotone (the GT is never torn where the peak hops between
caustics), and it passes through the peak wherever one is distinct. With no distinct field at all
(a strongly blurred lens), the weighted median of the rays is used everywhere (stated in
``method``).

Sampling and noise
------------------
Fields are uniform in ``theta`` (``step_deg``) from 0 to the largest needed field. The ray count and
step follow the film pixel the mapping serves: native pitch (5.97 um) uses 400k rays and 0.25 deg
steps (peak-position noise 0.01-0.3 px, std of 2 seeds); a pitch ``p`` uses ``400k (5.97/p)^2`` rays
(at least 20k) and ``0.25 p / 5.97`` deg steps (at most 1 deg), so the noise stays a small fraction of
*that* pixel. The estimator itself is always at native pitch (one definition).

Results are cached on disk (:func:`image_point_mapping`, under ``$SIMCAPTURE_CACHE`` or
``~/.cache/simcapture``, in ``image_point/``), keyed by a hash of the lens prescription and every argument.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

from .focus import field_rays
from .lens import Lens
from .peak import NATIVE_PITCH_UM, peak_from_points
from .trace import trace_rays

__all__ = ["ImagePointMapping", "image_point_mapping", "radial_map", "RadialMap", "NATIVE_NOISE_PX", "noise_native_px", "sampling_for_pitch", "cache_dir", "ESTIMATOR_VERSION"]

#: the image point's Monte Carlo noise at a distinct field, native px, with NATIVE_RAYS rays: the RMS over the
#: distinct fields of two seeds' half-difference, calibrated 3 mm lens, mesh tracer, film 46.23 mm; two runs gave
#: 0.086 (41 fields) and 0.056 (benchmarks/image_point.py, max 0.21); the larger is used. It scales as 1/sqrt(rays)
NATIVE_NOISE_PX = 0.086
#: bump when the estimator changes (invalidates the disk cache)
ESTIMATOR_VERSION = 1
#: rays per field and field step at the native pitch
NATIVE_RAYS = 400_000
NATIVE_STEP_DEG = 0.25


def noise_native_px(n_pupil: int) -> float:
    """The image point's Monte Carlo noise (native px, 1 sigma) at a distinct field with ``n_pupil`` rays."""
    return NATIVE_NOISE_PX * math.sqrt(NATIVE_RAYS / float(n_pupil))


def cache_dir() -> Path:
    """The on-disk cache root: ``$SIMCAPTURE_CACHE``, else :func:`simcapture.io.cache_root`; entries go to
    its ``image_point/`` subfolder."""
    from simcapture.io import cache_root

    env = os.environ.get("SIMCAPTURE_CACHE")
    return Path(env) if env else cache_root()


def sampling_for_pitch(pixel_pitch_um: float) -> tuple[int, float]:
    """(rays per field, field step in deg) that keep the image point's noise a small part of a pixel of
    ``pixel_pitch_um`` (see the module docstring)."""
    if not (pixel_pitch_um > 0 and math.isfinite(pixel_pitch_um)):
        raise ValueError(f"pixel_pitch_um must be a positive number, got {pixel_pitch_um!r}")
    q = NATIVE_PITCH_UM / pixel_pitch_um
    n = int(min(NATIVE_RAYS, max(20_000, round(NATIVE_RAYS * q * q))))
    step = float(min(1.0, max(NATIVE_STEP_DEG, NATIVE_STEP_DEG / q)))
    return n, step


@dataclass(frozen=True)
class ImagePointMapping:
    """Display radius -> film radius of the image point (both >= 0, the film radius measured outward)."""

    field_deg: np.ndarray  # (F,) field angles of the traced display points (0 first)
    rho_mm: np.ndarray  # (F,) their display radii
    r_peak_mm: np.ndarray  # (F,) film radius of the PSF peak (nan where none)
    peak_ratio: np.ndarray  # (F,) distinctness (peak over the largest value beyond 2 px)
    distinct: np.ndarray  # (F,) bool
    r_film_mm: np.ndarray  # (F,) the mapping: the peak where distinct, the stated fallback elsewhere
    transmitted: np.ndarray  # (F,) fraction of the launched energy that reaches the film
    method: str
    sensor_z_mm: float
    object_distance_mm: float
    wavelength_nm: float
    n_pupil: int
    step_deg: float

    def film_radius_mm(self, rho_mm) -> np.ndarray:
        """Film radius (mm) of the image point of display radii ``rho_mm`` (:func:`radial_map`)."""
        return radial_map(self.rho_mm, self.r_film_mm)(rho_mm)

    def display_radius_mm(self, r_film_mm) -> np.ndarray:
        """Inverse: the display radius whose image point lies at film radius ``r_film_mm``."""
        return radial_map(self.rho_mm, self.r_film_mm, inverse=True)(r_film_mm)

    def to_dict(self) -> dict:
        out = {}
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            # strict JSON: a field without a peak (nan) is written as null
            out[k] = [None if isinstance(x, float) and not math.isfinite(x) else x for x in v.tolist()] \
                if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "ImagePointMapping":
        arrays = ("field_deg", "rho_mm", "r_peak_mm", "peak_ratio", "distinct", "r_film_mm", "transmitted")
        kw = {k: (np.asarray([np.nan if x is None else x for x in d[k]], dtype=bool if k == "distinct" else np.float64)
                  if k in arrays else d[k])
              for k in cls.__dataclass_fields__}
        return cls(**kw)


class RadialMap:
    """``y(x)`` through increasing nodes (0 first or implied): monotone cubic (PCHIP, C1) inside, and the
    last node's ratio ``y/x`` held beyond it (the fallback rule's held scale). A vectorised callable whose
    ``key`` (a hash of its nodes) lets caches tell two maps apart.

    ``inverse=True``: the inverse ``x(y)`` of that same curve (not a second interpolant through the swapped
    nodes, which would differ between nodes): the curve sampled 256x per node interval, inverted linearly
    (error ~2e-6 of the node spacing on a strongly curved toy curve, tested).
    """

    def __init__(self, x_nodes, y_nodes, *, inverse: bool = False):
        x = np.asarray(x_nodes, dtype=np.float64)
        y = np.asarray(y_nodes, dtype=np.float64)
        if x.size == 0 or x[0] != 0.0:
            x, y = np.concatenate([[0.0], x]), np.concatenate([[0.0], y])
        if x.size < 2 or np.any(np.diff(x) <= 0) or np.any(np.diff(y) <= 0):
            raise ValueError("radial_map: the nodes must be strictly increasing in both x and y")
        self.x_nodes, self.y_nodes, self.inverse = x, y, bool(inverse)
        self._inner = PchipInterpolator(x, y, extrapolate=False)
        self._ratio = y[-1] / x[-1]
        if inverse:
            self._xs = np.concatenate([np.linspace(a, b, 256, endpoint=False) for a, b in zip(x[:-1], x[1:])]
                                      + [x[-1:]])
            self._ys = self._inner(self._xs)
        self.key = hashlib.sha256(np.concatenate([x, y, [float(inverse)]]).tobytes()).hexdigest()[:24]

    def __call__(self, q):
        q = np.asarray(q, dtype=np.float64)
        x, y = self.x_nodes, self.y_nodes
        if self.inverse:
            return np.where(q <= y[-1], np.interp(np.minimum(q, y[-1]), self._ys, self._xs), q / self._ratio)
        return np.where(q <= x[-1], self._inner(np.minimum(q, x[-1])), q * self._ratio)

    def __repr__(self) -> str:
        return f"RadialMap(nodes={self.x_nodes.size}, inverse={self.inverse}, key={self.key})"


def radial_map(x_nodes, y_nodes, *, inverse: bool = False) -> RadialMap:
    """:class:`RadialMap` through the nodes (or, ``inverse=True``, its inverse)."""
    return RadialMap(x_nodes, y_nodes, inverse=inverse)


def _fallback_radii(theta_rad: np.ndarray, r_peak: np.ndarray, distinct: np.ndarray, r_median: np.ndarray):
    """The mapping: the peak at distinct fields, the PCHIP-interpolated scale r/tan(theta) elsewhere."""
    t = np.tan(theta_rad)
    nodes = distinct & (theta_rad > 0)
    if not nodes.any():
        return np.where(theta_rad > 0, r_median, 0.0), "median"
    th_n, s_n = theta_rad[nodes], r_peak[nodes] / t[nodes]
    if nodes.sum() == 1:
        s = np.full_like(theta_rad, s_n[0])
    else:
        s = PchipInterpolator(th_n, s_n, extrapolate=False)(theta_rad)
        s = np.where(theta_rad < th_n[0], s_n[0], s)
        s = np.where(theta_rad > th_n[-1], s_n[-1], s)
    r = np.where(nodes, r_peak, s * t)
    r[theta_rad == 0] = 0.0
    return r, "peak"


def _key(lens: Lens, args: dict) -> str:
    # repr, not to_dict(): a preset's to_dict() is its prescription, which with_stop / lens_with_orders keep
    from simcapture.io import sha256_json

    return sha256_json({"lens": repr(lens), "args": args, "version": ESTIMATOR_VERSION}, default=str)[:24]


def image_point_mapping(lens: Lens, sensor_z_mm: float, object_distance_mm: float, wavelength_nm: float,
                        rho_max_mm: float, *, rho_min_mm: float = 0.0, pixel_pitch_um: float = NATIVE_PITCH_UM,
                        n_pupil: int | None = None,
                        step_deg: float | None = None, seed: int = 0, tracer=None,
                        cache: bool = True) -> ImagePointMapping:
    """The image-point mapping of a refractive lens out to display radius ``rho_max_mm`` (module docstring).

    ``pixel_pitch_um`` (the film pixel it serves) sets ``n_pupil`` and ``step_deg`` unless given.
    ``rho_min_mm``: the display's nearest point to the axis; fields more than two steps inside it are not
    traced (no display light comes from there), the mapping runs straight from the axis to the first
    traced field.
    ``tracer(lens, origins, directions, wavelength_nm)`` replaces the numpy reference tracer (e.g. the
    renderer's mesh tracer; it then must return positions/directions after the last surface).
    """
    if lens.kind != "refractive":
        raise ValueError(f"image_point_mapping needs a refractive lens, got kind={lens.kind!r} ({lens.name})")
    for name, v in (("sensor_z_mm", sensor_z_mm), ("object_distance_mm", object_distance_mm),
                    ("wavelength_nm", wavelength_nm), ("rho_max_mm", rho_max_mm)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"image_point_mapping: {name} must be a positive finite number, got {v!r}")
    n_auto, step_auto = sampling_for_pitch(pixel_pitch_um)
    n = int(n_pupil or n_auto)
    step = float(step_deg or step_auto)
    d_stop = object_distance_mm + lens.stop.z_mm
    th_max = math.degrees(math.atan(rho_max_mm / d_stop))
    th_max = step * math.ceil(th_max / step + 1e-9) + step  # one step beyond: the interpolation's last node
    fields = np.round(np.arange(0.0, th_max + 1e-9, step), 6)
    th_min = math.degrees(math.atan(max(0.0, float(rho_min_mm)) / d_stop)) - 2.0 * step
    fields = fields[(fields == 0.0) | (fields >= th_min)]
    args = {"sensor_z_mm": round(float(sensor_z_mm), 9), "object_distance_mm": float(object_distance_mm),
            "wavelength_nm": float(wavelength_nm), "fields": fields.tolist(), "n_pupil": n, "seed": int(seed),
            "tracer": getattr(tracer, "__name__", type(tracer).__name__) if tracer is not None else "numpy"}
    path = cache_dir() / "image_point" / f"{_key(lens, args)}.json"
    if cache and path.is_file():
        try:
            return ImagePointMapping.from_dict(json.loads(path.read_text()))
        except (ValueError, KeyError, TypeError):
            pass  # a damaged cache entry: recompute and overwrite
    res = _compute(lens, fields, sensor_z_mm, object_distance_mm, wavelength_nm, n, step, seed, tracer)
    if cache:
        from simcapture.io import write_json

        try:
            write_json(path, res.to_dict())
        except OSError:
            pass  # a read-only cache is not an error: the mapping is recomputed next time
    return res


def _compute(lens, fields, sensor_z_mm, object_distance_mm, wavelength_nm, n, step, seed, tracer):
    trace = tracer or trace_rays
    r_peak, ratio, distinct, r_med, trans = [], [], [], [], []
    for k, f in enumerate(fields):
        o, d, _ = field_rays(lens, float(f), object_distance_mm, n, seed=seed + k)
        tr = trace(lens, o, d, wavelength_nm)
        a = np.asarray(tr.alive, dtype=bool)
        P, D = np.asarray(tr.positions)[a], np.asarray(tr.directions)[a]
        t = (sensor_z_mm - P[:, 2]) / D[:, 2]
        pts = P[:, :2] + D[:, :2] * t[:, None]
        pk = peak_from_points(pts, np.asarray(tr.weight)[a], float(n))
        # film coordinates are inverted by the lens: the outward film radius is -y
        r_peak.append(-pk.y_mm if pk.has_peak else np.nan)
        ratio.append(pk.peak_ratio)
        distinct.append(pk.distinct)
        r_med.append(-pk.median_y_mm)
        trans.append(pk.transmitted)
    th = np.deg2rad(fields)
    r_peak, distinct, r_med = np.asarray(r_peak), np.asarray(distinct, dtype=bool), np.asarray(r_med)
    r_peak[fields == 0.0] = 0.0  # on the axis the peak lies on the axis (symmetry): the estimate's noise dropped
    r_film, how = _fallback_radii(th, r_peak, distinct, r_med)
    method = (f"PSF peak (max of the PSF convolved with one {NATIVE_PITCH_UM} um pixel, {n} rays/field, "
              f"{step:g} deg steps, {wavelength_nm:g} nm) where distinct (ratio >= 1.5 to any value beyond 2 px); "
              f"elsewhere the scale r/tan(theta) PCHIP-interpolated between distinct fields"
              if how == "peak" else "weighted median of the rays (no field has a distinct PSF peak)")
    rho = (object_distance_mm + lens.stop.z_mm) * np.tan(th)
    # a strictly increasing mapping (the inverse needs it): a field whose point does not lie outside the
    # previous one's (ray noise at a near-degenerate hand-over) is dropped and interpolated over
    ok = np.isfinite(r_film)
    run = -np.inf
    for k in range(len(r_film)):
        if ok[k] and r_film[k] > run:
            run = r_film[k]
        else:
            ok[k] = False
    return ImagePointMapping(fields[ok], rho[ok], r_peak[ok], np.asarray(ratio)[ok], distinct[ok], r_film[ok],
                             np.asarray(trans)[ok], method, float(sensor_z_mm), float(object_distance_mm),
                             float(wavelength_nm), n, step)
