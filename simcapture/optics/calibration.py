"""The prototype's measured facts, and how well a lens configuration reproduces them.

Criterion (stated up front; the calibration study and the default presets follow it)
------------------------------------------------------------------------------------
The real lens is known through its released camera calibration (Peng et al. 2019 code:
fx = 7379.4 px, fy = 7208.7 px at 5.97 um, radial k1 = -0.2874, k2 = 0.1679, OpenCV model) and the
paper's words ("clear aperture f/1.8, effective f/5.4", a PSF "nearly invariant to the incident
angle, exhibiting a high-intensity peak and a large, almost constant, tail"). A checkerboard
calibration measures the *PSF peak* (:mod:`.peak`), so every comparison uses the peak:

1. **Scale** fixes the film distance: the peak's scale (median of ``|y| / tan`` over 3-7 deg,
   :func:`.peak.peak_scale_mm`) equals the mean of fx and fy (7294 px = 43.545 mm;
   :func:`.peak.scale_focus`). fx and fy differ by 2.3 % (the
   calibration's own anisotropy), more than any rotationally symmetric lens can follow.
2. **Distortion** ranks configurations: the RMS residual, in native pixels, between our peak
   mapping and the prototype's model at the corners and edge midpoints of the paper's 3671x2421
   crop, with the isotropic mean focal length (the anisotropic fx/fy residual is reported too).
3. **Checks**, reported next to it: the peak energy (5x5 px) over 0-26.5 deg against "nearly
   invariant" (min/axis ratio), the f-number of the peak-forming pupil zone against f/5.4, and the
   distortion curve at 20 and 25 deg against k1/k2.

Prototype distortion model (OpenCV): a direction with normalised undistorted coordinates
``(x, y)`` (``r = tan(theta)``) images at pixel ``(fx x s, fy y s)`` with ``s = 1 + k1 r^2 + k2 r^4``,
so the radial distortion is ``D(theta) = k1 tan^2 + k2 tan^4``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lens import Lens
from .peak import peak_mapping, pupil_zone_f_number, scale_focus

__all__ = ["Prototype", "PROTOTYPE", "prototype_distortion_pct", "crop_points_px", "evaluate_configuration",
           "CALIBRATION_FIELDS_DEG"]


@dataclass(frozen=True)
class Prototype:
    """Measured facts of the fabricated lens + Sony ILCE-7M2 (Peng et al. 2019, paper and released code)."""

    fx_px: float = 7379.4
    fy_px: float = 7208.7
    k1: float = -0.2874
    k2: float = 0.1679
    pixel_pitch_um: float = 5.97
    crop_px: tuple = (3671, 2421)
    sensor_px: tuple = (6000, 4000)
    f_number_effective: float = 5.4
    f_number_clear: float = 1.8
    object_distance_mm: float = 1200.0
    #: the calibration's wavelength here: the checkerboard is seen mostly through the green channel
    wavelength_nm: float = 550.0

    @property
    def mean_f_px(self) -> float:
        return 0.5 * (self.fx_px + self.fy_px)

    @property
    def mean_f_mm(self) -> float:
        return self.mean_f_px * self.pixel_pitch_um * 1e-3


PROTOTYPE = Prototype()

#: fields (deg) of the calibration's peak mapping: 0 to the sensor corner (26.5 deg)
CALIBRATION_FIELDS_DEG = (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0, 22.5, 25.0, 26.5)


def prototype_distortion_pct(field_deg, proto: Prototype = PROTOTYPE) -> np.ndarray:
    """Radial distortion of the prototype's calibration, percent: ``100 (k1 tan^2 + k2 tan^4)``."""
    t2 = np.tan(np.deg2rad(np.asarray(field_deg, dtype=np.float64))) ** 2
    return 100.0 * (proto.k1 * t2 + proto.k2 * t2 * t2)


def crop_points_px(proto: Prototype = PROTOTYPE) -> dict[str, tuple[float, float]]:
    """Corners and edge midpoints of the crop, pixels from its centre (the principal point)."""
    hx, hy = 0.5 * proto.crop_px[0], 0.5 * proto.crop_px[1]
    return {"corner": (hx, hy), "edge_x": (hx, 0.0), "edge_y": (0.0, hy)}


def _undistort(xd_px, yd_px, fx, fy, proto):
    """Normalised undistorted (x, y) of a distorted pixel offset (fixed-point inversion of the model)."""
    xd, yd = xd_px / fx, yd_px / fy
    x, y = xd, yd
    for _ in range(100):
        r2 = x * x + y * y
        s = 1.0 + proto.k1 * r2 + proto.k2 * r2 * r2
        x, y = xd / s, yd / s
    return x, y


def evaluate_configuration(lens: Lens, *, sensor_z_mm: float | None = None, proto: Prototype = PROTOTYPE,
                           fields_deg=CALIBRATION_FIELDS_DEG, wavelength_nm: float | None = None,
                           n_pupil: int = 100_000, n_pupil_scale: int = 100_000, seed: int = 0) -> dict:
    """How well ``lens`` reproduces the prototype (see the module docstring), as a JSON-able dict.

    ``sensor_z_mm=None``: the film distance from the scale criterion (the prototype's mean fx, fy).
    ``wavelength_nm=None``: ``proto.wavelength_nm`` (550 nm).
    """
    wavelength_nm = proto.wavelength_nm if wavelength_nm is None else float(wavelength_nm)
    if sensor_z_mm is None:
        foc = scale_focus(lens, proto.mean_f_mm, proto.object_distance_mm, wavelength_nm=wavelength_nm,
                          n_pupil=n_pupil_scale, pixel_pitch_um=proto.pixel_pitch_um, seed=seed)
        sensor_z_mm = foc.sensor_z_mm
    m = peak_mapping(lens, fields_deg, sensor_z_mm, object_distance_mm=proto.object_distance_mm,
                     wavelength_nm=wavelength_nm, n_pupil=n_pupil, pixel_pitch_um=proto.pixel_pitch_um, seed=seed)
    pitch_mm = proto.pixel_pitch_um * 1e-3
    f = np.asarray(m.fields_deg)
    r_px = np.abs(np.asarray(m.peak_y_mm)) / pitch_mm
    scale_px = m.scale_mm / pitch_mm
    # residual at the crop's corners / edge midpoints: our peak vs the prototype model
    resid_iso, resid_aniso = {}, {}
    for name, (xd, yd) in crop_points_px(proto).items():
        for out, fx, fy in ((resid_iso, proto.mean_f_px, proto.mean_f_px), (resid_aniso, proto.fx_px, proto.fy_px)):
            x, y = _undistort(xd, yd, fx, fy, proto)
            ru = np.hypot(x, y)
            th = np.rad2deg(np.arctan(ru))
            r_ours = float(np.interp(th, f, r_px))
            out[name] = float(np.hypot(r_ours * x / ru - xd, r_ours * y / ru - yd))
    d_ours = np.asarray(m.distortion_pct)
    # the prototype's curve against its own rectilinear mapping at the scale field, as ours
    d_proto = ((1.0 + prototype_distortion_pct(f, proto) / 100.0)
               / (1.0 + prototype_distortion_pct(m.scale_field_deg, proto) / 100.0) - 1.0) * 100.0
    energy = np.asarray(m.energy)
    fz = pupil_zone_f_number(lens, sensor_z_mm, object_distance_mm=proto.object_distance_mm,
                             wavelength_nm=wavelength_nm, pixel_pitch_um=proto.pixel_pitch_um, seed=seed)

    def at(deg, arr):
        return float(np.interp(deg, f, arr))

    return {
        "lens": lens.name, "orientation": lens.orientation, "stop_z_mm": lens.stop.z_mm,
        "stop_diameter_mm": lens.stop.diameter_mm,
        "zone_depth_mm": next((s["fresnel"].get("zone_depth_mm") for s in (lens.prescription or {}).get("surfaces", [])
                               if s.get("fresnel")), None),
        "sensor_z_mm": float(sensor_z_mm), "wavelength_nm": wavelength_nm, "seed": seed, "n_pupil": n_pupil,
        "scale_px": float(scale_px), "scale_err_pct": float((scale_px / proto.mean_f_px - 1.0) * 100.0),
        "fields_deg": f.tolist(), "peak_radius_px": r_px.tolist(), "median_radius_px":
            (np.abs(np.asarray(m.median_y_mm)) / pitch_mm).tolist(),
        "distortion_pct": d_ours.tolist(), "prototype_distortion_pct": d_proto.tolist(),
        "distortion_rel_err_20": float(at(20, d_ours) / at(20, d_proto) - 1.0),
        "distortion_rel_err_25": float(at(25, d_ours) / at(25, d_proto) - 1.0),
        "crop_residual_px": resid_iso, "crop_residual_rms_px": float(np.sqrt(np.mean(np.square(list(resid_iso.values()))))),
        "crop_residual_fxfy_px": resid_aniso,
        "peak_energy": energy.tolist(), "has_peak": list(m.has_peak),
        "peak_min_over_axis": float(energy.min() / energy[0]) if energy[0] > 0 else float("nan"),
        "peak_ratio_20": at(20, energy) / energy[0] if energy[0] > 0 else float("nan"),
        "peak_ratio_25": at(25, energy) / energy[0] if energy[0] > 0 else float("nan"),
        "peak_zone": fz,
    }
