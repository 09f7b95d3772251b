"""The PSF peak: where a display point lands, and how much energy the sharp peak holds.

Why a peak and not a chief ray
------------------------------
The thin-plate lenses form a dual-mixture PSF: a sharp peak from the central zone on a wide,
nearly constant tail (Peng et al. 2019). A checkerboard calibration, a network trained on aligned
pairs and a human all see the *peak*; the chief ray through the stop centre and the median of the
rays lie elsewhere off axis (0.8 mm from the peak at 25 deg in the literal orientation of the 3 mm
design). This module is the one definition of that point.

Estimator (:func:`psf_peak`)
----------------------------
1. Trace ``n_pupil`` area-uniform pupil rays of one field point (:func:`..focus.field_rays`) at one
   wavelength, intersect the film plane ``sensor_z_mm``.
2. Bin their Fresnel weights into a 2-D histogram of ``sub`` bins per film pixel (default 5 bins of
   5.97/5 = 1.19 um), over a window around the weighted median of the rays: +-0.25 mm in x, +-1.5 mm
   in y (fields lie in the y-z plane, so the peak lies on x = 0; the y window is wide enough for
   the 0.8 mm median-peak offset at 25 deg); rays beyond it still count in the normalisation.
3. Convolve with a one-pixel box (``sub`` x ``sub`` bins, summed-area table): the irradiance a
   real pixel centred at each bin would collect. Its maximum is the peak (robust to the tail, which
   is ~100x lower per pixel); the reported position is refined below a bin by a parabola through
   that maximum and its neighbours, per axis (< 0.05 px on a synthetic peak, tested).
4. The *peak energy* is the fraction of the launched energy (rays entering the stop, weight 1 each)
   that falls in a ``box_px`` x ``box_px`` pixel window centred on the peak (5x5 px by default, the
   figure the design notes and the calibration use).

Pupil rays are seeded independent uniform samples: the deterministic sunflower spiral of
:func:`..focus.pupil_disk` leaves a moire pattern in fine histograms that moved the 5 deg peak of the
folded 3 mm lens by 2.5 px between ray counts. Monte Carlo noise of the position with 300k random
rays (std over 4 seeds, folded 3 mm lens, literal, film 46.25 mm): 0.17 px at 5 deg, 0.06 px at 20
deg, 0.04 px at 25 deg; of the 5x5 px energy ~2 % relative. Where the PSF has no distinct peak (the
maximum one-pixel energy is below ``min_contrast`` x the 99th percentile of the window's lit
pixels), the result says so (``has_peak = False``) and the position falls back to the weighted
median of the rays (stated rule).

A peak is *distinct* (``distinct``) when, besides, its one-pixel value is at least ``DISTINCT_RATIO``
(1.5) times the largest one found beyond ``DISTINCT_SEPARATION_PX`` (2 px) of it (``peak_ratio``): one
sharp maximum, no competing caustic. :mod:`simcapture.optics.image_point` builds the renderer's
image-point mapping on distinct peaks.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .focus import FocusResult, _weighted_median, _weighted_quantile, field_rays
from .lens import DESIGN_WAVELENGTH_NM, Lens
from .paraxial import paraxial_image
from .trace import trace_rays

__all__ = ["PeakResult", "psf_peak", "peak_from_points", "peak_mapping", "PeakMapping", "peak_scale_mm",
           "SCALE_FIELDS_DEG", "pupil_zone_f_number", "scale_focus", "field_peak_focus", "FIELD_PEAK_FIELDS_DEG"]

#: default film pixel (Sony ILCE-7M2, DESIGN.md)
NATIVE_PITCH_UM = 5.97
#: fields (deg) whose peaks define the mapping's scale (median of |y| / tan): near the axis, where the
#: distortion is < 0.5 %, yet several, since the 3 mm design's peak at a single field can have two
#: near-equal maxima ~20 um apart (its scale at 5 deg alone flips by 0.5 % between ray seeds)
SCALE_FIELDS_DEG = (3.0, 4.0, 5.0, 6.0, 7.0)
#: a distinct peak: its one-pixel irradiance is at least this many times the largest one found beyond
#: DISTINCT_SEPARATION_PX pixels of it (so it is sharper than ~2 px and has no competing maximum); measured on
#: the calibrated 3 mm lens at 400k rays, the ratio is 1.5-6.5 at 0-4.5 deg and 17-22 deg, and 1.0-1.36 at
#: 5-17 deg where two or more caustics of different zones compete (their order flips between ray seeds)
DISTINCT_RATIO = 1.5
DISTINCT_SEPARATION_PX = 2.0
#: results of the expensive solver (scale_focus), per lens object and arguments (presets are cached objects)
_CACHE: dict = {}
#: modules (relative to the package) whose source keys :func:`scale_focus`'s disk cache, with the tracing code
FOCUS_CODE_FILES = ("optics/peak.py", "optics/focus.py", "optics/paraxial.py", "optics/trace.py",
                    "optics/surfaces.py", "optics/fresnel.py", "optics/materials.py", "optics/lens.py",
                    "optics/diffractive.py", "optics/presets.py")


def _focus_disk_path(lens: Lens, args: dict):
    """Disk-cache file of a :func:`scale_focus` result: ``<cache_dir()>/focus/<key>.json``, the key a SHA-256 of
    the lens prescription, every argument and the source of the focus and tracing code (a change invalidates)."""
    from simcapture.io import sha256_json, source_hash

    from .image_point import cache_dir

    key = sha256_json({"lens": repr(lens), "args": args, "code": source_hash(FOCUS_CODE_FILES)}, default=str)
    return cache_dir() / "focus" / f"{key[:24]}.json"


def _focus_from_dict(d: dict) -> FocusResult:
    tuples = ("fields_deg", "field_weights", "wavelengths_nm", "wavelength_weights")
    return FocusResult(**{k: (tuple(v) if k in tuples else v) for k, v in d.items()})


@dataclass(frozen=True)
class PeakResult:
    """The PSF peak of one field point on the film plane."""

    x_mm: float
    y_mm: float
    energy: float  # fraction of the launched energy in box_px x box_px pixels centred on the peak
    energy_1px: float  # same, in the one pixel centred on the peak
    has_peak: bool
    # the one-pixel maximum over the largest one-pixel value found beyond ``separation_px`` of it (in the
    # histogram window): >= DISTINCT_RATIO marks a distinct peak (one sharp, unique maximum)
    peak_ratio: float
    distinct: bool
    median_y_mm: float  # weighted median of the rays (the fallback and the 'chief-ray-like' point)
    transmitted: float  # fraction of the launched energy that reaches the film (Fresnel, clip, TIR)
    box_px: int
    pixel_pitch_um: float

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _box_sum(h: np.ndarray, k: int) -> np.ndarray:
    """Sum over every k x k window (k odd), same shape as ``h`` (zero padded)."""
    p = k // 2
    hp = np.pad(h, ((p + 1, p), (p + 1, p)))
    s = hp.cumsum(0).cumsum(1)
    return s[k:, k:] - s[:-k, k:] - s[k:, :-k] + s[:-k, :-k]


def peak_from_points(points_mm: np.ndarray, weights: np.ndarray, n_launched: float, *,
                     pixel_pitch_um: float = NATIVE_PITCH_UM, sub: int = 5, box_px: int = 5,
                     window_mm=(0.25, 1.5), min_contrast: float = 3.0,
                     min_ratio: float = DISTINCT_RATIO) -> PeakResult:
    """:class:`PeakResult` of film-plane hit points (N, 2) with weights (N,); see the module docstring.

    ``n_launched`` is the energy the weights are relative to (number of pupil rays).
    """
    if sub % 2 == 0 or box_px % 2 == 0:
        raise ValueError(f"sub ({sub}) and box_px ({box_px}) must be odd so that windows centre on a bin")
    w = np.asarray(weights, dtype=np.float64)
    p = np.asarray(points_mm, dtype=np.float64)
    ok = np.isfinite(p).all(axis=1) & (w > 0)
    p, w = p[ok], w[ok]
    if len(w) == 0:
        return PeakResult(np.nan, np.nan, 0.0, 0.0, False, 0.0, False, np.nan, 0.0, box_px, pixel_pitch_um)
    mx, my = _weighted_median(p[:, 0], w), _weighted_median(p[:, 1], w)
    b = pixel_pitch_um * 1e-3 / sub
    wx, wy = np.broadcast_to(np.asarray(window_mm, dtype=np.float64), (2,))
    nx, ny = int(np.ceil(wx / b)), int(np.ceil(wy / b))
    ex = mx + b * np.arange(-nx - 0.5, nx + 1.0)
    ey = my + b * np.arange(-ny - 0.5, ny + 1.0)
    h, _, _ = np.histogram2d(p[:, 0], p[:, 1], bins=(ex, ey), weights=w)
    one = _box_sum(h, sub)
    i, j = np.unravel_index(int(np.argmax(one)), one.shape)
    # sub-bin refinement: a parabola through the one-pixel map at the maximum and its two neighbours,
    # per axis (the box-filtered peak is smooth on the bin scale)
    cx = 0.5 * (ex[:-1] + ex[1:])
    cy = 0.5 * (ey[:-1] + ey[1:])

    def vertex(f_m, f_0, f_p):
        den = f_m - 2.0 * f_0 + f_p
        return float(np.clip(0.5 * (f_m - f_p) / den, -0.5, 0.5)) if den < 0 else 0.0

    di = vertex(one[i - 1, j], one[i, j], one[i + 1, j]) if 0 < i < one.shape[0] - 1 else 0.0
    dj = vertex(one[i, j - 1], one[i, j], one[i, j + 1]) if 0 < j < one.shape[1] - 1 else 0.0
    px, py = float(cx[i] + di * b), float(cy[j] + dj * b)
    big = _box_sum(h, sub * box_px)
    e_box = float(big[i, j]) / n_launched
    e_one = float(one[i, j]) / n_launched
    # contrast: the peak pixel against the 99th percentile of the lit pixels in the window (a
    # percentile, not the maximum: with few rays per pixel the maximum of a flat tail is noise)
    pix = h[: (h.shape[0] // sub) * sub, : (h.shape[1] // sub) * sub]
    pix = pix.reshape(pix.shape[0] // sub, sub, pix.shape[1] // sub, sub).sum(axis=(1, 3))
    lit = pix[pix > 0]
    contrast = float(one[i, j] / np.percentile(lit, 99.0)) if len(lit) else 0.0
    has_peak = contrast >= min_contrast
    # distinctness: the largest one-pixel value beyond DISTINCT_SEPARATION_PX of the maximum
    sep2 = (DISTINCT_SEPARATION_PX * pixel_pitch_um * 1e-3) ** 2
    far = ((cx - cx[i])[:, None] ** 2 + (cy - cy[j])[None, :] ** 2) > sep2
    second = float(one[far].max()) if far.any() else 0.0
    ratio = float(one[i, j] / second) if second > 0 else float("inf")
    if not has_peak:
        px, py = mx, my  # the stated fallback
    return PeakResult(px, py, e_box, e_one, bool(has_peak), ratio, bool(has_peak and ratio >= min_ratio), my,
                      float(w.sum() / n_launched), box_px, pixel_pitch_um)


def psf_peak(lens: Lens, field_deg: float, sensor_z_mm: float, *, object_distance_mm: float = 1200.0,
             wavelength_nm: float = DESIGN_WAVELENGTH_NM, n_pupil: int = 100_000,
             pixel_pitch_um: float = NATIVE_PITCH_UM, box_px: int = 5, sub: int = 5,
             wavelengths_nm=None, seed: int = 0) -> PeakResult:
    """PSF peak of the field point at ``field_deg`` (y-z plane) on the film ``z = sensor_z_mm``.

    ``wavelengths_nm``: several wavelengths (equal weights, ``n_pupil`` rays each) instead of one.
    Pupil rays are seeded uniform samples (``seed``): the sunflower spiral's moire biases histograms.
    """
    lams = [wavelength_nm] if wavelengths_nm is None else list(wavelengths_nm)
    o, d, _ = field_rays(lens, field_deg, object_distance_mm, n_pupil, seed=seed)
    pts, ws = [], []
    for lam in lams:
        tr = trace_rays(lens, o, d, lam)
        pts.append(tr.at_z(sensor_z_mm)[tr.alive])
        ws.append(tr.weight[tr.alive])
    return peak_from_points(np.concatenate(pts), np.concatenate(ws), float(n_pupil * len(lams)),
                            pixel_pitch_um=pixel_pitch_um, sub=sub, box_px=box_px)


def peak_scale_mm(fields_deg, peak_y_mm) -> float:
    """The image-point mapping's focal length: the median over the fields of ``|y_peak| / tan(field)``."""
    f = np.deg2rad(np.asarray(fields_deg, dtype=np.float64))
    return float(np.median(np.abs(np.asarray(peak_y_mm, dtype=np.float64)) / np.tan(f)))


@dataclass(frozen=True)
class PeakMapping:
    """Peak position vs field angle on one film plane: the lens' image-point mapping."""

    fields_deg: tuple[float, ...]
    peak_y_mm: tuple[float, ...]
    median_y_mm: tuple[float, ...]
    energy: tuple[float, ...]
    has_peak: tuple[bool, ...]
    scale_mm: float  # peak_scale_mm over the scale fields: the mapping's focal length
    scale_field_deg: float  # the scale fields' median (the distortion is relative to the mapping there)
    distortion_pct: tuple[float, ...]  # y_peak / (scale_mm tan theta) - 1
    sensor_z_mm: float
    wavelength_nm: float

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def peak_mapping(lens: Lens, fields_deg, sensor_z_mm: float, *, object_distance_mm: float = 1200.0,
                 wavelength_nm: float = DESIGN_WAVELENGTH_NM, n_pupil: int = 100_000,
                 scale_fields_deg=SCALE_FIELDS_DEG, pixel_pitch_um: float = NATIVE_PITCH_UM,
                 seed: int = 0) -> PeakMapping:
    """Peak position, energy and distortion (against the rectilinear mapping of :func:`peak_scale_mm`
    over ``scale_fields_deg``) for each field angle."""
    fields = [float(f) for f in np.atleast_1d(fields_deg)]
    sf = [float(f) for f in scale_fields_deg]
    allf = sorted(set(fields) | set(sf))
    res = {f: psf_peak(lens, f, sensor_z_mm, object_distance_mm=object_distance_mm, wavelength_nm=wavelength_nm,
                       n_pupil=n_pupil, pixel_pitch_um=pixel_pitch_um, seed=seed + k) for k, f in enumerate(allf)}
    scale = peak_scale_mm(sf, [res[f].y_mm for f in sf])
    dist = []
    for f in fields:
        t = np.tan(np.deg2rad(f))
        dist.append(float((abs(res[f].y_mm) / (scale * t) - 1.0) * 100.0) if f != 0 else 0.0)
    return PeakMapping(tuple(fields), tuple(res[f].y_mm for f in fields), tuple(res[f].median_y_mm for f in fields),
                       tuple(res[f].energy for f in fields), tuple(res[f].has_peak for f in fields), float(scale),
                       float(np.median(sf)), tuple(dist), float(sensor_z_mm), float(wavelength_nm))


def pupil_zone_f_number(lens: Lens, sensor_z_mm: float, *, field_deg: float = 0.0, object_distance_mm: float = 1200.0,
                        wavelength_nm: float = DESIGN_WAVELENGTH_NM, n_pupil: int = 200_000,
                        pixel_pitch_um: float = NATIVE_PITCH_UM, radius_px: float = 1.0,
                        fraction: float = 0.9, seed: int = 0) -> dict:
    """The f-number of the peak-forming pupil zone (the paper's "effective f/5.4").

    The rays that land within ``radius_px`` pixels of the peak come from a central pupil zone; its
    diameter is the pupil radius enclosing ``fraction`` of their energy (stop coordinates), and
    ``f_number = focal_length / diameter``. Returns the diameter (mm), the f-number and the focal
    length used (the lens' nominal EFL).
    """
    o, d, _ = field_rays(lens, field_deg, object_distance_mm, n_pupil, seed=seed)
    tr = trace_rays(lens, o, d, wavelength_nm)
    a = tr.alive
    pts = tr.at_z(sensor_z_mm)
    pk = peak_from_points(pts[a], tr.weight[a], float(n_pupil), pixel_pitch_um=pixel_pitch_um)
    # pupil coordinate of each ray on the stop plane
    t = (lens.stop.z_mm - o[:, 2]) / d[:, 2]
    q = o[:, :2] + d[:, :2] * t[:, None]
    q[:, 1] -= np.median(q[:, 1])  # centre the beam on the stop (off axis the disc is shifted)
    rho = np.hypot(q[:, 0], q[:, 1])
    near = a & (np.hypot(pts[:, 0] - pk.x_mm, pts[:, 1] - pk.y_mm) <= radius_px * pixel_pitch_um * 1e-3)
    if not near.any():
        return {"diameter_mm": float("nan"), "f_number": float("nan"), "focal_length_mm": lens.focal_length_mm}
    dia = 2.0 * _weighted_quantile(rho[near], tr.weight[near], fraction)
    return {"diameter_mm": dia, "f_number": float(lens.focal_length_mm / dia), "focal_length_mm": lens.focal_length_mm,
            "fraction": fraction, "radius_px": radius_px}


# ------------------------------------------------------------------------------------------------
# film distance from the peak: over the field, or from a calibrated scale
# ------------------------------------------------------------------------------------------------
#: fields (deg) and weights of the field-peak focus criterion: equal weights from the axis to 25 deg
FIELD_PEAK_FIELDS_DEG = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0)


class _Bundle:
    """One traced field point: its rays after the lens, re-intersected with any film plane cheaply."""

    def __init__(self, lens, field_deg, object_distance_mm, wavelength_nm, n_pupil, seed):
        o, d, _ = field_rays(lens, field_deg, object_distance_mm, n_pupil, seed=seed)
        tr = trace_rays(lens, o, d, wavelength_nm)
        a = tr.alive
        self.n = float(n_pupil)
        self.xy = tr.positions[a, :2]
        self.z0 = tr.positions[a, 2]
        self.slope = tr.directions[a, :2] / tr.directions[a, 2:3]
        self.w = tr.weight[a]

    def peak(self, z_mm, pixel_pitch_um=NATIVE_PITCH_UM, box_px=5) -> PeakResult:
        pts = self.xy + self.slope * (z_mm - self.z0)[:, None]
        return peak_from_points(pts, self.w, self.n, pixel_pitch_um=pixel_pitch_um, box_px=box_px)


def _result(lens, z, criterion, value, object_distance_mm, fields, weights, wavelength_nm, details):
    z_par = paraxial_image(lens, object_distance_mm, wavelength_nm)[0]
    return FocusResult(float(z), criterion, float(value), float(z_par), float(object_distance_mm), tuple(fields),
                       tuple(weights), (float(wavelength_nm),), (1.0,), details=details)


def field_peak_focus(lens: Lens, object_distance_mm: float = 1200.0, *, fields_deg=FIELD_PEAK_FIELDS_DEG,
                     field_weights=None, wavelength_nm: float = DESIGN_WAVELENGTH_NM, n_pupil: int = 100_000,
                     pixel_pitch_um: float = NATIVE_PITCH_UM, box_px: int = 5, span_mm: float = 2.0,
                     step_mm: float = 0.05, seed: int = 0):
    """Film distance that maximises the weighted PSF-peak energy (``box_px`` x ``box_px`` pixels around
    each field's peak, :func:`psf_peak`) over the field (criterion ``"field_peak"``).

    Scans the paraxial image plane +- ``span_mm`` in ``step_mm`` steps with the same rays at every z
    (common random numbers: the curve is smooth in z). Returns a ``FocusResult`` whose ``details``
    hold the per-field energies at the optimum.
    """
    fields = tuple(float(f) for f in np.atleast_1d(fields_deg))
    fw = np.ones(len(fields)) if field_weights is None else np.asarray(field_weights, dtype=np.float64)
    if fw.shape != (len(fields),):
        raise ValueError("field_weights must match fields_deg in length")
    bundles = [_Bundle(lens, f, object_distance_mm, wavelength_nm, n_pupil, seed) for f in fields]
    z_par = paraxial_image(lens, object_distance_mm, wavelength_nm)[0]
    zs = np.arange(z_par - span_mm, z_par + span_mm + 1e-9, step_mm)
    zs = zs[zs > lens.last_vertex_z_mm + 0.05]

    def energies(z):
        return np.array([b.peak(z, pixel_pitch_um, box_px).energy for b in bundles])

    vals = np.array([fw @ energies(z) / fw.sum() for z in zs])
    j = int(np.argmax(vals))
    e = energies(zs[j])
    return _result(lens, zs[j], "field_peak", vals[j], object_distance_mm, fields, fw.tolist(), wavelength_nm,
                   {"energy_by_field": dict(zip(fields, e.tolist())), "box_px": box_px, "step_mm": step_mm,
                    "n_pupil": n_pupil, "pixel_pitch_um": pixel_pitch_um})


def scale_focus(lens: Lens, target_scale_mm: float, object_distance_mm: float = 1200.0, *,
                scale_fields_deg=SCALE_FIELDS_DEG, wavelength_nm: float = DESIGN_WAVELENGTH_NM, n_pupil: int = 100_000,
                pixel_pitch_um: float = NATIVE_PITCH_UM, span_mm: float = 4.0, seed: int = 0, cache: bool = True):
    """Film distance at which the PSF peak's scale (:func:`peak_scale_mm` over ``scale_fields_deg``)
    equals ``target_scale_mm`` (criterion ``"scale"``: a calibrated focal length, e.g. the
    prototype's fx, fy).

    The scale on a 1 mm grid over the paraxial plane +- ``span_mm`` brackets the crossing nearest
    the paraxial plane; a straight line fitted to the scale at 11 film positions across the bracket
    is solved for the target (the peak jumps between neighbouring caustics as the film
    moves; a root finder would land on a jump). Raises ``ValueError`` when the target is not reached
    inside the span. Cached per lens object and arguments, and on disk (``cache``: under
    :func:`simcapture.optics.image_point.cache_dir`, ``focus/``, keyed by the prescription, the arguments and the
    code; a hit returns the stored result, the same floats).
    """
    fields = tuple(float(f) for f in scale_fields_deg)
    key = ("scale", id(lens), lens.name, float(target_scale_mm), float(object_distance_mm), fields,
           float(wavelength_nm), int(n_pupil), float(pixel_pitch_um), float(span_mm), int(seed))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is lens:  # the object itself, not a later one that reuses its id
        return hit[1]
    path = _focus_disk_path(lens, {"criterion": "scale", "args": [repr(x) for x in key[3:]]}) if cache else None
    if path is not None and path.is_file():
        try:
            res = _focus_from_dict(json.loads(path.read_text()))
            _CACHE[key] = (lens, res)
            return res
        except (ValueError, KeyError, TypeError):
            pass  # a damaged cache entry: recompute and overwrite
    bundles = [_Bundle(lens, f, object_distance_mm, wavelength_nm, n_pupil, seed + k) for k, f in enumerate(fields)]
    z_par = paraxial_image(lens, object_distance_mm, wavelength_nm)[0]

    def scale(z):
        return peak_scale_mm(fields, [b.peak(z, pixel_pitch_um).y_mm for b in bundles])

    zs = np.arange(z_par - span_mm, z_par + span_mm + 1e-9, 1.0)
    zs = zs[zs > lens.last_vertex_z_mm + 0.05]
    d = np.array([scale(z) for z in zs]) - target_scale_mm
    k = np.nonzero(np.sign(d[:-1]) != np.sign(d[1:]))[0]
    if len(k) == 0:
        sc = d + target_scale_mm
        raise ValueError(f"lens {lens.name!r}: peak scale {sc.min():.3f}-{sc.max():.3f} mm over film z "
                         f"{zs[0]:.2f}-{zs[-1]:.2f} mm never reaches target_scale_mm={target_scale_mm:.3f}")
    i = int(k[np.argmin(np.abs(zs[k] - z_par))])
    zf = np.linspace(zs[i], zs[i + 1], 11)
    slope, icpt = np.polyfit(zf, [scale(x) - target_scale_mm for x in zf], 1)
    z = float(-icpt / slope)
    got = scale(z)
    res = _result(lens, z, "scale", got, object_distance_mm, fields, (1.0,) * len(fields), wavelength_nm,
                  {"target_scale_mm": float(target_scale_mm), "scale_mm": float(got),
                   "scale_px": float(got / (pixel_pitch_um * 1e-3)), "pixel_pitch_um": pixel_pitch_um,
                   "n_pupil_per_field": n_pupil, "line_fit_slope": float(slope)})
    if len(_CACHE) > 256:
        _CACHE.clear()
    _CACHE[key] = (lens, res)
    if cache:
        from simcapture.io import write_json

        try:
            write_json(path, res.to_dict())
        except OSError:
            pass  # a read-only cache is not an error: the focus is recomputed next time
    return res
