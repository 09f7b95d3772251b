"""Scene loading: a scene file + capture parameters -> a Mitsuba scene ready for the band loop.

Design (how a ``scenes/*.xml`` file becomes the rendered scene)
---------------------------------------------------------------
1. :func:`simcapture.render.params.resolve_params` reads the file's capture parameters
   (``<default>`` entries) and the ``-D`` overrides.
2. :func:`plan_scene` computes everything *derived*, in numpy (:mod:`simcapture.optics`):
   the lens preset, the film plane (``sensor_z=auto``: :func:`simcapture.optics.focus.best_focus`
   with the stated criterion, evaluated for the native 5.97 µm pixel so that the focus does not
   depend on the preview binning), the film pitch (``film_width / resolution``), the lens' exit
   aperture (the disc the sensor samples), the image-point mapping display -> film at
   ``focus_wavelength`` (:func:`lens_mapping`: the PSF peak, :mod:`simcapture.optics.image_point`;
   for the ground truth's distortion and the fast path's PSF centres), the
   display rectangle and the ground-truth ideal lens.
3. :class:`RenderScene` loads the XML once with those derived values as Mitsuba parameters
   (``mi.load_file(path, **derived)``) and overwrites the placeholders through ``mi.traverse``: the
   ``lens`` mesh with the tessellated preset (analytic per-vertex normals, float32 at the hand-over),
   the ``stop`` with an absorbing annulus, the display texture with the per-band radiance. Nothing is
   reloaded between bands: the IOR is the ``lensfollow`` integrator's opaque parameter (or
   ``lens.bsdf.eta`` for ``integrator=path``, which recompiles once per band), the texture data is
   overwritten in place (same shape: no recompile).
   A multi-glass lens (cemented doublets, several glasses: ``double_gauss_50mm``; :func:`mesh_kind`) is
   meshed per interface instead (:func:`simcapture.optics.mesh.tessellate_interfaces`, one open surface per
   interface in the same ``lens`` shape), ``lensfollow`` gets each face's interface and one eta per
   interface (``n_after / n_before``, :meth:`RenderScene.lens_eta`), the ``stop`` shape also holds the
   absorbing rings outside every clear aperture, and the camera samples the exit-pupil bounds
   (:mod:`simcapture.optics.pupil`; their sampling efficiency is in ``capture.json`` ``scene.exit_pupil``).

What is not traced (nothing that carries light)
-----------------------------------------------
- No light is culled: every film pixel is traced and the whole panel is uploaded. The thin plate's
  flare reaches ~10 mm and more across the film (about 5 % of the on-axis energy lands beyond 10 mm),
  so a frustum-clipped display or a pre-pass mask of "lit" pixels drops light that no error estimate
  sees (issue "Capture fidelity", item 2; both were removed). The only geometric bound left is the
  exit-aperture disc the film-plane camera samples (:func:`_exit_aperture`), which is conservative by
  construction (it covers the last surface as seen from every film point; tested against the numpy
  tracer).
- Bands are selected by :func:`simcapture.spectral.select_bands` (in :mod:`simcapture.render.session`).

Texture orientation: Mitsuba's rectangle puts texture row 0 at its local -y edge, so the display
image is flipped **vertically only** at upload; it is not mirrored. Column 0 is at local -x = world -x,
which a camera looking along -z with +y up sees on its left, i.e. where a viewer facing the panel sees
the image's left. The lens inverts the image on the film (u = 0 is imaged at film +x: what DESIGN.md's
"mirror the display texture" note describes); the film reads out rotated by 180° (see
:mod:`simcapture.camera.filmplane`), which undoes the inversion, so no mirror is needed. Tests render an
asymmetric image and check that capture and GT show it upright and unmirrored, at the hand projection.

Ground truth: ``gt_camera`` (ideal lens) gets the image-point remap ``plan.gt``: g0..k3 as the
derived ``gt_distortion_*`` values (checked after loading, set through ``mi.traverse`` if the scene file
does not declare them) plus the tabulated correction (``set_distortion_table``), and its radiometric scale is the capture's flat-field level at the film centre
(:meth:`RenderScene.flat_field_ratio`, applied by :mod:`simcapture.render.session`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .params import CaptureParams, ParameterError, scene_parameter_names

__all__ = ["ScenePlan", "plan_scene", "RenderScene", "lens_mapping", "mesh_kind", "LensError",
           "NATIVE_PIXEL_PITCH_UM"]

#: Sony ILCE-7M2 pixel pitch (DESIGN.md): the focus criterion's pixel, independent of binning.
NATIVE_PIXEL_PITCH_UM = 5.97


class LensError(ParameterError):
    """Unknown lens preset (lists the valid names)."""


@dataclass
class ScenePlan:
    """Everything derived from the capture parameters (numpy only; JSON-able through :meth:`to_dict`)."""

    params: CaptureParams
    lens: object
    lens_mode: str
    sensor_z_mm: float
    focus: dict
    aperture_z_mm: float
    aperture_diameter_mm: float
    focal_length_mm: float
    mapping: dict  # rho_mm (display radius) <-> r_film_mm (film radius) at focus_wavelength
    gt: dict
    display: dict
    derived: dict = field(default_factory=dict)
    #: "solid" (closed shells, one eta), "interfaces" (a multi-glass lens: one open mesh per surface,
    #: per-interface etas) or None (no mesh: ideal / pinhole)
    mesh_kind: str | None = None
    #: mesh_kind "interfaces": the exit-pupil bounds the camera samples and their sampling efficiency
    exit_pupil: dict | None = None

    def image_point(self):
        """``film_radius_mm(h_mm)``: the image point of a display point at radius ``h`` (the mapping the GT
        is remapped to), for the PSF centres of the fast path and the exported PSF maps; ``None`` for the
        ideal lens and the pinhole, whose chief ray is exact."""
        if self.lens.kind != "refractive":
            return None
        from simcapture.optics.image_point import radial_map

        return radial_map(self.mapping["rho_mm"], self.mapping["r_film_mm"])

    def to_dict(self) -> dict:
        return {"lens": self.params.lens, "lens_kind": self.lens.kind, "lens_mode": self.lens_mode,
                "orientation": getattr(self.lens, "orientation", None),
                "focal_length_mm": self.focal_length_mm, "stop": {"z_mm": self.lens.stop.z_mm,
                                                                  "diameter_mm": self.lens.stop.diameter_mm},
                "sensor_z_mm": self.sensor_z_mm, "focus": self.focus,
                "exit_aperture": {"z_mm": self.aperture_z_mm, "diameter_mm": self.aperture_diameter_mm},
                "mesh_kind": self.mesh_kind, "exit_pupil": self.exit_pupil,
                "image_point_mapping": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                        for k, v in self.mapping.items()},
                "gt": {k: v for k, v in self.gt.items() if k != "table_delta_g"}, "display": {k: v for k, v in self.display.items() if k != "lcd"},
                "derived": self.derived}


# ------------------------------------------------------------------------------------------------
# optics (numpy)
# ------------------------------------------------------------------------------------------------
def _get_lens(name: str):
    from simcapture.optics import LENSES, get_lens

    if name not in LENSES:
        raise LensError(f"unknown lens {name!r}; valid: {', '.join(sorted(LENSES))}")
    return get_lens(name)


def _focus(lens, p: CaptureParams) -> tuple[float, dict]:
    from simcapture.optics.paraxial import paraxial_image

    if p.sensor_z_mm is not None:
        return float(p.sensor_z_mm), {"criterion": "given", "sensor_z_mm": float(p.sensor_z_mm)}
    if lens.kind == "pinhole":
        return float(lens.focal_length_mm), {"criterion": "none (pinhole: nominal focal length)",
                                             "sensor_z_mm": float(lens.focal_length_mm)}
    if p.focus == "paraxial" or lens.kind == "ideal":
        z, mag = paraxial_image(lens, p.display_distance_mm, p.focus_wavelength_nm)
        return float(z), {"criterion": "paraxial", "wavelength_nm": p.focus_wavelength_nm,
                          "sensor_z_mm": float(z), "magnification": float(mag)}
    from simcapture.optics.focus import best_focus
    from simcapture.optics.peak import field_peak_focus, scale_focus

    criterion = p.focus
    if criterion == "auto":
        criterion = "scale" if lens.name.startswith("peng2019_") else "peak"
    if criterion == "scale":
        try:
            res = scale_focus(lens, p.focus_scale_px * NATIVE_PIXEL_PITCH_UM * 1e-3, p.display_distance_mm,
                              wavelength_nm=p.focus_wavelength_nm, pixel_pitch_um=NATIVE_PIXEL_PITCH_UM)
        except ValueError as exc:
            raise ParameterError(f"focus=scale, focus_scale={p.focus_scale_px:g} px: {exc}; set -D focus=peak "
                                 f"or a focus_scale this lens can reach") from None
    elif criterion == "field_peak":
        res = field_peak_focus(lens, p.display_distance_mm, wavelength_nm=p.focus_wavelength_nm,
                               pixel_pitch_um=NATIVE_PIXEL_PITCH_UM)
    else:
        res = best_focus(lens, p.display_distance_mm, criterion=criterion, pixel_pitch_um=NATIVE_PIXEL_PITCH_UM)
    info = res.to_dict()
    info["requested"] = p.focus
    info["pixel_pitch_um"] = NATIVE_PIXEL_PITCH_UM
    return float(res.sensor_z_mm), info


def _exit_aperture(lens, sensor_z_mm: float, film_half_diag_mm: float) -> tuple[float, float]:
    """The disc the film-plane sensor samples: in front of the film, covering the last surface.

    For a curved last surface the disc sits at the surface's largest z (nearest the film) and its
    radius is padded so that every film-to-surface ray crosses it inside: r_pad = R + (h + R)
    (z_disc - z_min) / (sensor_z - z_disc), h the film half-diagonal.
    """
    if lens.kind != "refractive":
        return float(lens.stop.z_mm), float(lens.stop.diameter_mm)
    last = lens.surfaces[-1]
    R = float(last.semi_aperture_mm)
    r = np.linspace(0.0, R, 2049)
    z = np.asarray(last.z(r), dtype=float)
    z_max, z_min = float(z.max()), float(z.min())
    if sensor_z_mm <= z_max:
        raise ParameterError(f"parameter 'sensor_z' = {sensor_z_mm:.4g} mm lies inside the lens (its last surface "
                             f"reaches z = {z_max:.4g} mm); the film must be behind the lens")
    pad = (film_half_diag_mm + R) * (z_max - z_min) / (sensor_z_mm - z_max)
    return z_max, 2.0 * (R + pad) * (1 + 1e-6)


def mesh_kind(lens) -> str | None:
    """How the renderer meshes ``lens``: ``"solid"`` (:func:`~simcapture.optics.mesh.tessellate`, one eta),
    ``"interfaces"`` (a multi-glass lens, :func:`~simcapture.optics.mesh.tessellate_interfaces`), None
    for ideal / pinhole lenses. Raises :class:`ParameterError` for a lens with neither."""
    from simcapture.optics.mesh import interface_mesh_reason, unmeshable_reason

    if lens.kind != "refractive":
        return None
    if unmeshable_reason(lens) is None:
        return "solid"
    why = interface_mesh_reason(lens)
    if why:
        raise ParameterError(f"parameter 'lens': {why}")
    return "interfaces"


def _exit_pupil(lens, sensor_z_mm: float, film_half_diag_mm: float, n_bands: int = 32, grid: int = 64,
                efficiency_samples: int = 4000) -> dict:
    """pbrt-v4 exit-pupil bounds of ``lens`` up to the film half-diagonal (:mod:`simcapture.optics.pupil`) and
    the fraction of camera samples that leave the lens at 0, 1/2 and 1 of the half-diagonal (numpy trace at
    the design wavelength), for the pupil boxes and for a disc of 1.5x the rear clear aperture."""
    from simcapture.optics.pupil import exit_pupil_bounds, sampling_efficiency

    t0 = time.perf_counter()
    b = exit_pupil_bounds(lens, sensor_z_mm, film_half_diag_mm, n_bands=n_bands, grid=grid)
    eff = sampling_efficiency(lens, b, np.array([0.0, 0.5, 1.0]) * film_half_diag_mm, n=efficiency_samples)
    keep = ("film_r_mm", "efficiency_bounds", "efficiency_disc_wide", "area_bounds_mm2", "area_bounds_err_mm2",
            "area_disc_wide_mm2", "area_disc_wide_err_mm2")
    return {"z_mm": float(lens.last_vertex_z_mm), "r_max_mm": float(film_half_diag_mm), "n_bands": n_bands,
            "grid": grid, "boxes_mm": b.boxes_mm.tolist(),
            "sampling_efficiency": [{k: r[k] for k in keep} for r in eff],
            "sampling_efficiency_note": ("fraction of camera samples (film point -> pupil box) that leave the lens' "
                                         "front, numpy trace at 587.56 nm, "
                                         f"{efficiency_samples} samples per film radius; disc_wide: a disc of 1.5x "
                                         "the rear clear aperture; the passing areas of both must agree"),
            "time_s": time.perf_counter() - t0}


def lens_mapping(lens, sensor_z_mm: float, object_distance_mm: float, wavelength_nm: float,
                 rho_max_mm: float, pixel_pitch_um: float, rho_min_mm: float = 0.0) -> dict:
    """Display radius -> film radius of the image point (both increasing): the one definition.

    Refractive lenses: the PSF peak at the focus wavelength where it is distinct, the stated fallback
    elsewhere (:func:`simcapture.optics.image_point.image_point_mapping`, sampled for the film pixel
    ``pixel_pitch_um``; cached on disk). The ideal lens and the pinhole: their exact chief-ray
    projection. Returns ``rho_mm``, ``r_film_mm`` and ``method`` (plus the peak data for a real lens).
    """
    rho = np.linspace(0.0, max(rho_max_mm, 1e-3), 33)
    if lens.kind == "pinhole":
        m = sensor_z_mm / (object_distance_mm + lens.stop.z_mm)
        return {"rho_mm": rho, "r_film_mm": rho * m, "method": "pinhole projection"}
    if lens.kind == "ideal":
        # the chief ray through the lens centre is undeviated: r = rho * s / o at any film distance
        return {"rho_mm": rho, "r_film_mm": rho * sensor_z_mm / object_distance_mm, "method": "ideal chief ray"}
    from simcapture.optics.image_point import image_point_mapping

    m = image_point_mapping(lens, sensor_z_mm, object_distance_mm, wavelength_nm, max(rho_max_mm, 1e-3),
                            rho_min_mm=rho_min_mm, pixel_pitch_um=pixel_pitch_um)
    out = m.to_dict()
    out.update(rho_mm=m.rho_mm, r_film_mm=m.r_film_mm)
    return out


#: entries of the GT's tabulated remap correction (uniform in film radius up to the film corner + 5 %)
GT_TABLE_SIZE = 1025


def _fit_gt_distortion(mapping: dict, v_mm: float, o_mm: float, mode: str, r_max_mm: float) -> dict:
    """Radial remap of the ideal lens' film point so that it sees what the real lens maps there.

    The ideal lens images the display point at radius rho onto r_ideal = rho v / o; the real lens
    onto r(rho) (:func:`lens_mapping`). Remapping the ideal's film point p -> g(|p|) p with
    g(r) = rho(r) v / (o r) makes the ground truth land where the capture does. ``mode='lens'``:
    g(r) = g0 (1 + k1 r² + k2 r⁴ + k3 r⁶) (least squares) plus a tabulated correction
    ``table_delta_g`` (``GT_TABLE_SIZE`` entries, uniform in r, linear interpolation) that carries what
    the polynomial misses; ``'none'``: g = g0 only (paraxial magnification of the real lens: same
    scale, no distortion). The residual (µm on the film) is measured on a grid 8x finer than the table,
    against the mapping's monotone cubic interpolant; ``poly_max_error_um`` is the polynomial's alone.
    """
    from simcapture.optics.image_point import radial_map

    rho, r = np.asarray(mapping["rho_mm"], dtype=np.float64), np.asarray(mapping["r_film_mm"], dtype=np.float64)
    sel = (rho > 0) & (r > 0)
    g_nodes = rho[sel] * v_mm / (o_mm * r[sel])
    rr = r[sel]
    # paraxial limit from the smallest fields
    g0_par = float(np.polyval(np.polyfit(rr[:4] ** 2, g_nodes[:4], 1), 0.0)) if len(rr) >= 4 else float(g_nodes[0])
    inverse = radial_map(rho[sel], rr, inverse=True)
    r_top = min(float(rr[-1]), 1.05 * r_max_mm)
    r_fine = np.linspace(0.0, r_top, 8 * (GT_TABLE_SIZE - 1) + 1)[1:]
    g_true = inverse(r_fine) * v_mm / (o_mm * r_fine)
    if mode == "none":
        coeffs = (g0_par, 0.0, 0.0, 0.0)
    else:
        A = np.column_stack([np.ones_like(r_fine), r_fine ** 2, r_fine ** 4, r_fine ** 6])
        c, *_ = np.linalg.lstsq(A, g_true, rcond=None)
        coeffs = (float(c[0]), float(c[1] / c[0]), float(c[2] / c[0]), float(c[3] / c[0]))
    g0, k1, k2, k3 = coeffs

    def poly(x):
        return g0 * (1 + k1 * x ** 2 + k2 * x ** 4 + k3 * x ** 6)

    r_tab = np.linspace(0.0, r_top, GT_TABLE_SIZE)
    if mode == "none":
        delta = np.zeros(GT_TABLE_SIZE)
    else:
        g_tab = np.empty(GT_TABLE_SIZE)
        g_tab[1:] = inverse(r_tab[1:]) * v_mm / (o_mm * r_tab[1:])
        g_tab[0] = g0_par
        delta = g_tab - poly(r_tab)
    g_fit = poly(r_fine) + np.interp(r_fine, r_tab, delta)
    # (g_fit - g) r is the error of the remapped film point; through the ideal lens and back onto the
    # real film its scale is ~1 (both magnifications ~ v/o), so it is the film misalignment
    err = np.abs((g_fit - g_true) * r_fine) * 1e3
    err_poly = np.abs((poly(r_fine) - g_true) * r_fine) * 1e3
    return {"mode": mode, "g0": g0, "k1": k1, "k2": k2, "k3": k3,
            "table_r_max_mm": float(r_top), "table_delta_g": delta.tolist(),
            "fit_max_error_um": float(err.max()), "fit_rms_error_um": float(np.sqrt(np.mean(err ** 2))),
            "poly_max_error_um": float(err_poly.max()),
            "distortion_at_edge_percent": float((g_nodes[-1] / g0_par - 1) * 100) if len(g_nodes) else 0.0}


def _display_plan(lcd) -> dict:
    """The display rectangle (the whole panel's image area: nothing is culled, see the module docstring)."""
    w_mm, h_mm = lcd.shown_size_mm
    gw, gh = lcd.grid_px
    return {"shown_size_mm": [w_mm, h_mm], "grid_px": [gw, gh], "culled": False,
            "half_size_mm": [w_mm / 2, h_mm / 2]}


def _texture_grid(p: CaptureParams, lcd, magnification: float) -> tuple[int, int] | None:
    """Display texture grid: ``auto`` gives ~2 texels per film-pixel footprint (never finer than the panel)."""
    if p.texture == "native":
        return None
    if isinstance(p.texture, tuple):
        return p.texture
    footprint_mm = p.pixel_pitch_um * 1e-3 / max(magnification, 1e-9)
    tex_mm = footprint_mm / 2.0
    w_mm, h_mm = lcd.shown_size_mm
    sw, sh = lcd.shown_resolution_px
    if tex_mm <= lcd.pixel_pitch_mm:
        return None
    return max(1, min(sw, int(round(w_mm / tex_mm)))), max(1, min(sh, int(round(h_mm / tex_mm))))


def plan_scene(p: CaptureParams) -> ScenePlan:
    """Compute every derived value of the scene (see the module docstring); no Mitsuba."""
    from simcapture.display import get_lcd

    lens = _get_lens(p.lens)
    lens_mode = {"refractive": "mesh", "ideal": "ideal", "pinhole": "pinhole"}[lens.kind]
    sensor_z, focus = _focus(lens, p)
    fw, fh = p.film_size_mm
    half_diag = 0.5 * math.hypot(fw, fh)
    ap_z, ap_d = _exit_aperture(lens, sensor_z, half_diag)
    if sensor_z <= ap_z:
        raise ParameterError(f"parameter 'sensor_z' = {sensor_z:.4g} mm must lie behind the lens' exit aperture "
                             f"(z = {ap_z:.4g} mm)")
    try:
        lcd = get_lcd(p.display, white_luminance_cd_m2=p.white_luminance_cd_m2)
    except ValueError as exc:
        raise ParameterError(f"parameter 'display': {exc}") from None
    w_mm, h_mm = lcd.shown_size_mm
    # farthest display point from the axis (for the mapping's range)
    rho_max = math.hypot(abs(p.display_x_mm) + w_mm / 2, abs(p.display_y_mm) + h_mm / 2)
    # field beyond which the film cannot see: film half-diagonal / paraxial magnification, +30 %
    o = p.display_distance_mm
    m_par = max(sensor_z / o, 1e-6)
    rho_max = min(rho_max, 1.3 * half_diag / m_par)
    # nearest display point to the axis (0 for a posed panel: conservative)
    posed = p.display_yaw_deg != 0.0 or p.display_roll_deg != 0.0
    rho_min = 0.0 if posed else math.hypot(max(0.0, abs(p.display_x_mm) - w_mm / 2),
                                           max(0.0, abs(p.display_y_mm) - h_mm / 2))
    mapping = lens_mapping(lens, sensor_z, o, p.focus_wavelength_nm, rho_max, p.pixel_pitch_um, rho_min)
    # ground truth: an ideal lens of the same focal length in front of the lens (no mesh crosses its rays)
    z_front = 0.0
    if lens.kind == "refractive":
        s0 = lens.surfaces[0]
        z_front = float(np.min(s0.z(np.linspace(0, s0.semi_aperture_mm, 513))))
    gt_plane = min(z_front, lens.stop.z_mm) - 0.5
    f_gt = float(lens.focal_length_mm)
    o_gt = o + gt_plane
    if o_gt <= f_gt:
        raise ParameterError(f"parameter 'display_distance' = {o} mm: the display must be farther than the focal "
                             f"length ({f_gt:.4g} mm) for an ideal-lens ground truth")
    v_gt = 1.0 / (1.0 / f_gt - 1.0 / o_gt)
    gt = {"focal_length_mm": f_gt, "aperture_z_mm": gt_plane, "aperture_diameter_mm": float(lens.stop.diameter_mm),
          "sensor_z_mm": gt_plane + v_gt, "object_distance_mm": o_gt}
    gt.update(_fit_gt_distortion(mapping, v_gt, o_gt, p.gt, half_diag))
    gt["why_default"] = ("gt=lens (default): the ground truth carries the thin-plate lens' own image-point (PSF-peak) mapping, "
                         "so capture and GT align pixel for pixel and the raw capture is never resampled "
                         "(its noise stays per-pixel independent); gt=none gives the undistorted scene at the "
                         "lens' paraxial scale.")
    rho_m, r_m = np.asarray(mapping["rho_mm"]), np.asarray(mapping["r_film_mm"])
    magnification = float(r_m[1] / rho_m[1]) if len(r_m) > 1 and rho_m[1] > 0 else m_par  # near-axis |m|
    tex = _texture_grid(p, lcd, magnification)
    if tex is not None:
        lcd = lcd.replace(texture_resolution_px=tuple(tex))
    display = _display_plan(lcd)
    display.update(lcd=lcd, texture_px=list(lcd.grid_px), magnification=magnification,
                   texel_pitch_mm=list(lcd.texel_pitch_mm), panel=lcd.to_dict())
    plan = ScenePlan(p, lens, lens_mode, sensor_z, focus, ap_z, ap_d,
                     f_gt if lens.kind != "pinhole" else float(lens.focal_length_mm), mapping, gt, display)
    plan.mesh_kind = mesh_kind(lens)
    if plan.mesh_kind == "interfaces":
        if p.integrator != "lensfollow":
            raise ParameterError(f"parameter 'integrator' = {p.integrator!r}: lens {p.lens!r} is meshed per interface "
                                 f"(several glasses, one eta each), which only 'lensfollow' refracts")
        plan.exit_pupil = _exit_pupil(lens, sensor_z, half_diag)
    plan.derived = {
        "lens_mode": lens_mode, "film_px_w": p.resolution[0], "film_px_h": p.resolution[1],
        "pixel_pitch_um": p.pixel_pitch_um, "sensor_z_mm": sensor_z, "aperture_z_mm": ap_z,
        "aperture_diameter_mm": ap_d, "focal_length_mm": plan.focal_length_mm,
        "gt_sensor_z_mm": gt["sensor_z_mm"], "gt_aperture_z_mm": gt["aperture_z_mm"],
        "gt_aperture_diameter_mm": gt["aperture_diameter_mm"], "gt_focal_length_mm": f_gt,
        # the fitted image-point remap of the GT film point (filmplane ideal mode's distortion_g0..k3; the
        # tabulated rest is set on the sensor object, RenderScene._set_gt_distortion)
        "gt_distortion_g0": gt["g0"], "gt_distortion_k1": gt["k1"], "gt_distortion_k2": gt["k2"],
        "gt_distortion_k3": gt["k3"],
        "display_half_w": display["half_size_mm"][0], "display_half_h": display["half_size_mm"][1],
        "display_x": p.display_x_mm, "display_y": p.display_y_mm, "display_z": -o, "display_yaw": p.display_yaw_deg, "display_roll": p.display_roll_deg,
        "spp": p.spp, "gt_spp": p.gt_spp, "integrator": p.integrator, "max_depth": p.max_depth,
    }
    return plan


# ------------------------------------------------------------------------------------------------
# Mitsuba
# ------------------------------------------------------------------------------------------------
def aperture_strata(spp: int) -> tuple[int, int]:
    """The ``(a, b)`` grid of aperture strata for ``spp`` samples per pixel: ``a * b = spp``, ``a`` the largest
    divisor of ``spp`` not above its square root (a prime ``spp`` gives ``spp`` strips)."""
    spp = int(spp)
    if spp < 1:
        raise ParameterError(f"spp = {spp} must be >= 1")
    a = max(d for d in range(1, math.isqrt(spp) + 1) if spp % d == 0)
    return a, spp // a


def sample_lanes(sampler, px: np.ndarray, spp: int, W: int, H: int, chunk_seed: int, wavelength: bool):
    """Film, aperture and wavelength coordinates of ``spp`` samples of each pixel ``px`` (flat indices into a
    ``W x H`` film), as drjit arrays of ``len(px) * spp`` lanes: ``(film (u, v), aperture square point, u_lambda
    or None)``.

    Lanes are sample-major: lane ``j * len(px) + k`` is sample ``j`` of pixel ``px[k]``. Sample ``j``'s aperture
    point lies in cell ``j`` of the :func:`aperture_strata` grid on the unit square (the sensors map it to the
    disc by an equal-area warp: stratified sampling, unbiased), so a SIMD packet holds rays from neighbouring
    pixels through one aperture cell: coherent rays, whose BVH traversal through the lens mesh is ~2x cheaper
    than one pixel's rays fanned over the whole aperture (benchmarks/render.py, part "throughput"). The
    wavelength coordinate (``wavelength``) is stratified over the samples of a pixel too, its strata shifted
    cyclically by a per-pixel random offset (a hash of pixel and ``chunk_seed``), so a sample's wavelength
    stratum is independent of its aperture cell: unbiased for any integrand.
    """
    import drjit as dr
    import mitsuba as mi

    npx = len(px)
    ga, gb = aperture_strata(spp)
    # the chunk's pixel count is opaque: a literal would compile the last (shorter) chunk, a crop or the flat
    # field's few pixels into kernels of their own
    npx_o = dr.opaque(mi.UInt32, npx)
    lane = dr.arange(mi.UInt32, npx * spp)
    j = lane // npx_o
    idx = dr.gather(mi.UInt32, mi.UInt32(px), lane - j * npx_o)
    jitter = sampler.next_2d()
    pos = mi.Point2f((mi.Float(idx % W) + jitter.x) / W, (mi.Float(idx // W) + jitter.y) / H)
    ap = sampler.next_2d()
    ap = mi.Point2f((mi.Float(j % ga) + ap.x) / ga, (mi.Float(j // ga) + ap.y) / gb)
    if not wavelength:
        return pos, ap, None
    # (the seed is opaque: a literal would make every chunk and band a new kernel)
    shift = mi.UInt32(dr.minimum(mi.sample_tea_float32(idx, dr.opaque(mi.UInt32, chunk_seed)) * spp, spp - 1))
    return pos, ap, (mi.Float((j + shift) % spp) + sampler.next_1d()) / spp


def _mi_float_1(value: float, jit: bool):
    """A one-element Mitsuba float array (a filmplane exposed parameter) in the current variant."""
    import drjit as dr
    import mitsuba as mi

    return mi.Float([float(value)]) if jit else dr.scalar.ArrayXf([float(value)])


class RenderScene:
    """The loaded Mitsuba scene of a :class:`ScenePlan` and the operations of the band loop.

    Parameters
    ----------
    plan
        From :func:`plan_scene`.
    sag_tolerance_mm
        Tessellation tolerance of the lens mesh (reported with the measured sag error).
    """

    def __init__(self, plan: ScenePlan, sag_tolerance_mm: float = 1e-4):
        import drjit as dr
        import mitsuba as mi

        from simcapture.camera import filmplane
        from simcapture.variants import set_variant

        from . import integrator as lensfollow

        t0 = time.perf_counter()
        self.variant = mi.variant() or set_variant("mono")
        filmplane.register()
        lensfollow.register()
        self.plan = plan
        p = plan.params
        path = Path(p.scene_file)
        names = scene_parameter_names(path)
        values = {**{k: v for k, v in plan.derived.items()}}
        kwargs = {k: (str(v) if not isinstance(v, str) else v) for k, v in values.items() if k in names}
        self.scene = mi.load_file(str(path), **kwargs)
        self.jit = dr.is_jit_v(mi.Float)
        self.params = mi.traverse(self.scene)
        self.sensors = {s.id(): s for s in self.scene.sensors()}
        if "camera" not in self.sensors:
            raise ParameterError(f"scene file {str(path)!r} has no sensor with id 'camera'")
        self.integrator = self.scene.integrator()
        shape_ids = {s.id() for s in self.scene.shapes()}
        self.has_display = "display" in shape_ids
        self.mesh_info = {}
        if plan.lens_mode == "mesh":
            if "lens" not in shape_ids or "stop" not in shape_ids:
                raise ParameterError(f"scene file {str(path)!r} needs placeholder shapes 'lens' and 'stop' for "
                                     f"lens {p.lens!r}")
            from simcapture.optics.mesh import (edge_annuli, flat_end_face, stop_annulus, tessellate,
                                                tessellate_interfaces)

            V, F, N = stop_annulus(plan.lens.stop.z_mm, 0.5 * plan.lens.stop.diameter_mm)
            if plan.mesh_kind == "interfaces":
                if not hasattr(self.integrator, "set_interfaces"):
                    raise ParameterError(f"scene file {str(path)!r}: lens {p.lens!r} needs the lensfollow integrator")
                mesh, face_iface = tessellate_interfaces(plan.lens, sag_tolerance_mm=sag_tolerance_mm)
                self.integrator.set_interfaces(face_iface)
                # lensfollow only refracts: a path crosses every surface once (max_depth 5 would stop it)
                self.integrator.max_interfaces = max(self.integrator.max_interfaces, len(plan.lens.surfaces))
                Ve, Fe, Ne = edge_annuli(plan.lens, mesh)
                V, F, N = np.vstack([V, Ve]), np.vstack([F, Fe + len(V)]), np.vstack([N, Ne])
                ep = plan.exit_pupil
                self.sensors["camera"].set_pupil_bounds(ep["z_mm"], ep["r_max_mm"], ep["boxes_mm"])
            else:
                mesh = tessellate(plan.lens, sag_tolerance_mm=sag_tolerance_mm)
            flat = None
            if plan.mesh_kind != "interfaces" and hasattr(self.integrator, "set_flat_face"):
                # the folded plate's plane front: its hit in closed form when nothing lies before it
                flat = flat_end_face(mesh.vertices, mesh.faces, mesh.normals)
                self.integrator.set_flat_face(flat, "lens")
            self._set_mesh("lens", mesh.vertices, mesh.faces, mesh.normals)
            self.mesh_info = {"triangles": int(mesh.n_triangles), "max_sag_error_mm": float(mesh.max_sag_error_mm),
                              "sag_tolerance_mm": float(mesh.sag_tolerance_mm),
                              "build_time_s": float(mesh.build_time_s), "kind": plan.mesh_kind,
                              "max_interfaces": int(getattr(self.integrator, "max_interfaces", 0)),
                              "flat_face": None if flat is None else {"z_mm": flat.z_mm, "outward_z": flat.outward_z,
                                                                      "radius_mm": flat.radius_mm,
                                                                      "triangles": flat.triangles}}
            self._set_mesh("stop", V, F, N)
        self.params.update()
        self._set_gt_distortion()
        self.texture_key = "display.emitter.radiance.data"
        if self.has_display and self.texture_key not in self.params:
            raise ParameterError(f"scene file {str(path)!r}: the display must carry a bitmap radiance texture")
        self.load_time_s = time.perf_counter() - t0

    # -- placeholders ----------------------------------------------------------------------------
    def _assign(self, key: str, value) -> None:
        """``params[key] = value``; in a scalar variant bypassing SceneParameters' equality check, which
        compares the old and new arrays element-wise and fails when the shape changes."""
        if self.jit:
            self.params[key] = value
            return
        cur, value_type, _node, _flags = self.params.properties[key]
        self.params.set_dirty(key)
        if value_type is None:
            self.params.set_property(cur, value)
        else:
            self.params.set_property(cur, value_type, value)

    def _set_mesh(self, shape_id: str, V, F, N) -> None:
        import mitsuba as mi

        import drjit as dr

        fl = mi.Float if self.jit else dr.scalar.ArrayXf
        ui = mi.UInt32 if self.jit else dr.scalar.ArrayXu
        self._assign(f"{shape_id}.vertex_positions", fl(np.ascontiguousarray(V, dtype=np.float32).ravel()))
        self._assign(f"{shape_id}.vertex_normals", fl(np.ascontiguousarray(N, dtype=np.float32).ravel()))
        self._assign(f"{shape_id}.faces", ui(np.ascontiguousarray(F, dtype=np.uint32).ravel()))

    def _set_gt_distortion(self) -> None:
        """Give ``gt_camera`` the fitted image-point remap (``plan.gt`` g0, k1, k2, k3 and the table).

        The scene files pass them as ``$gt_distortion_*``; a scene file that does not declare them gets
        them through ``mi.traverse`` (opaque parameters: no recompile). Either way the sensor's values are
        checked, so the GT can never silently render with the plain ideal lens' scale.
        """
        gt = self.sensors.get("gt_camera")
        if gt is None or getattr(gt, "lens_mode", None) != "ideal":
            return
        want = {k: float(self.plan.gt[k]) for k in ("g0", "k1", "k2", "k3")}
        if any(not math.isclose(gt.value(f"distortion_{k}"), v, rel_tol=1e-6, abs_tol=1e-15)
               for k, v in want.items()):
            for k, v in want.items():
                key = f"gt_camera.distortion_{k}"
                self._assign(key, _mi_float_1(v, self.jit))
            self.params.update()
        got = {k: gt.value(f"distortion_{k}") for k in want}
        bad = {k: (got[k], v) for k, v in want.items() if not math.isclose(got[k], v, rel_tol=1e-6, abs_tol=1e-12)}
        if bad:
            raise ParameterError(f"gt_camera: distortion (got, fitted) {bad} could not be set")
        table = self.plan.gt.get("table_delta_g")
        if table is not None and hasattr(gt, "set_distortion_table"):
            gt.set_distortion_table(self.plan.gt["table_r_max_mm"], table)

    def lens_eta(self, wavelength_nm):
        """The lens IOR(s) the integrator takes at ``wavelength_nm`` (scalar or array): ``Lens.relative_index``
        for a solid mesh, ``Lens.interface_indices`` (one per interface, shape (S,) or (S, n)) for a lens
        meshed per interface."""
        if self.plan.mesh_kind == "interfaces":
            return self.plan.lens.interface_indices(wavelength_nm)
        return self.plan.lens.relative_index(wavelength_nm)

    def set_eta(self, eta) -> None:
        """Lens IOR for the next render: the integrator's opaque value (lensfollow) or the BSDF's eta (path);
        one per interface for a lens meshed per interface."""
        if self.plan.lens_mode != "mesh":
            return
        if hasattr(self.integrator, "set_eta"):
            self.integrator.set_eta(eta)
        else:
            self.params["lens.bsdf.eta"] = float(eta)
            self.params.update()

    @property
    def per_sample_dispersion(self) -> bool:
        """Whether the integrator refracts each sample with its own wavelength (``lensfollow``; not ``path``)."""
        return hasattr(self.integrator, "set_eta_table")

    def set_eta_table(self, table: np.ndarray) -> None:
        """Per-sample lens IOR for the next renders: ``table[k] = eta(λ(k / N))`` (see :mod:`.integrator`)."""
        if self.plan.lens_mode != "mesh":
            return
        if not self.per_sample_dispersion:
            raise ParameterError(f"integrator {self.plan.params.integrator!r} has one IOR per render: use "
                                 f"set_eta per batch (the session does)")
        self.integrator.set_eta_table(table)

    def set_display(self, radiance_hw: np.ndarray) -> None:
        """Upload one band's display radiance ``(H, W)`` (W·sr⁻¹·m⁻²·nm⁻¹, row 0 = top of the image).

        The array is flipped vertically for Mitsuba's rectangle (row 0 at its -y edge).
        """
        import mitsuba as mi

        a = np.asarray(radiance_hw, dtype=np.float32)
        if a.ndim != 2:
            raise ValueError(f"set_display: radiance must be (H, W), got shape {a.shape}")
        a = a[::-1]
        # one channel in every variant (scalar_rgb evaluates it as a grey spectrum: equal channels)
        self._assign(self.texture_key, mi.TensorXf(np.ascontiguousarray(a[..., None])))
        self.params.update()

    # -- rendering --------------------------------------------------------------------------------
    def film_shape(self, sensor_id: str = "camera") -> tuple[int, int]:
        s = self.sensors[sensor_id].film().size()
        return int(s[1]), int(s[0])

    def render_pixels(self, sensor_id: str, pixels: np.ndarray | None, spp: int, seed: int,
                      max_lanes: int = 1 << 22) -> np.ndarray:
        """Mean of (sensor weight x radiance) over ``spp`` samples for each listed pixel.

        ``pixels``: flat indices ``row * W + col`` into the full film (None: all). Returns an (H, W)
        float64 image (untraced pixels are 0): film irradiance in W·m⁻²·nm⁻¹ for radiance in
        W·sr⁻¹·m⁻²·nm⁻¹. Under JIT the work is split into chunks of at most ``max_lanes`` samples
        (memory); the scalar fallback renders the whole film with ``mi.render``.
        """
        import drjit as dr
        import mitsuba as mi

        sensor = self.sensors[sensor_id]
        H, W = self.film_shape(sensor_id)
        if not self.jit:
            img = np.array(mi.render(self.scene, sensor=sensor, spp=int(spp), seed=int(seed) & 0x7FFFFFFF))
            img = img[..., 0] if img.ndim == 3 else img
            out = np.zeros((H, W))
            if pixels is None:
                return img.astype(np.float64)
            out.flat[pixels] = img.flat[pixels]
            return out
        if pixels is None:
            pixels = np.arange(H * W, dtype=np.uint32)
        pixels = np.asarray(pixels, dtype=np.uint32)
        out = np.zeros(H * W)
        out[pixels] = self.pixel_values(sensor_id, pixels, spp, seed, max_lanes)
        return out.reshape(H, W)

    def pixel_values(self, sensor_id: str, pixels: np.ndarray, spp: int, seed: int,
                     max_lanes: int = 1 << 22) -> np.ndarray:
        """:meth:`render_pixels` for the listed pixels only, as a ``(len(pixels),)`` array (JIT variants): a
        few crops of a film far larger than memory would hold as an image (e.g. 3x the native 6000x4000)."""
        import drjit as dr
        import mitsuba as mi

        if not self.jit:
            raise ParameterError("pixel_values needs a JIT (llvm/cuda) Mitsuba variant")
        sensor = self.sensors[sensor_id]
        H, W = self.film_shape(sensor_id)
        pixels = np.asarray(pixels, dtype=np.uint32)
        if pixels.size and int(pixels.max()) >= H * W:
            raise ParameterError(f"pixel_values: pixel index {int(pixels.max())} outside the {W}x{H} film")
        vals = np.zeros(len(pixels))
        spp = int(spp)
        chunk = max(1, max_lanes // spp)
        sampler_proto = sensor.sampler()
        for c, start in enumerate(range(0, len(pixels), chunk)):
            px = pixels[start:start + chunk]
            npx = len(px)
            n = npx * spp
            sampler = sampler_proto.clone()
            chunk_seed = int((seed * 7919 + c) & 0xFFFFFFFF)
            sampler.seed(chunk_seed, n)
            pos, ap, u = sample_lanes(sampler, px, spp, W, H, chunk_seed, self.per_sample_dispersion)
            ray, weight = sensor.sample_ray(0.0, sampler.next_1d(), pos, ap)
            if u is not None:
                self.integrator.wavelength_u = u
            try:
                L, valid, _ = self.integrator.sample(self.scene, sampler, mi.RayDifferential3f(ray), None,
                                                     mi.Bool(True))
            finally:
                if self.per_sample_dispersion:
                    self.integrator.wavelength_u = None
            val = (weight * L)[0]
            # Per-pixel mean in float64 on the host, not with an atomic scatter_reduce: the order of
            # atomic float adds depends on thread scheduling when one pixel's samples span several
            # threads' blocks (the flat-field measurement: ~32k spp on 4 pixels), which made the GT
            # scale differ in the 7th digit between processes.
            vals[start:start + npx] = np.asarray(val, dtype=np.float64).reshape(spp, npx).mean(axis=0)
        return vals

    def flat_field_ratio(self, radius_mm: float = 1.0, samples: int = 1 << 19, batches: int = 4,
                         seed: int = 4242) -> dict:
        """Capture / ground-truth film irradiance for a uniform display, near the axis: the GT's radiometric scale.

        The ground truth is the display through an *ideal* lens of the capture lens' focal length and stop,
        so its brightness differs from the capture's: the pinhole's film sits 44 mm behind the hole while the
        GT lens (f = 44 mm) focuses ~45.7 mm behind its plane ((44/45.7)² = 0.93), and a real lens loses light
        to Fresnel reflection, TIR, its Fresnel risers and valleys. Multiplying the GT by this ratio makes a
        uniformly white display give the same level in GT and capture at the film centre (the capture's
        flat-field level), so a reconstruction that removes the lens blur exactly matches the GT there.

        Both cameras trace the same film pixels (centres within ``radius_mm`` of the film centre; at least
        the nearest 4) with a uniform display of radiance 1, ``samples`` samples per camera in ``batches``
        independent batches. Where the display does not cover the film centre with a margin (e.g.
        ``lcd_offaxis.xml``), the pixels around the image of the (visible) display's centre are used
        instead (``centre_mm`` in the result). Returns ``ratio``, its standard error ``ratio_se`` (from the
        batch spread), ``pixels``, ``spp``. Scenes without a display: ratio 1 (no flat field; stated).
        """
        H, W = self.film_shape("camera")
        if not self.has_display:
            return {"ratio": 1.0, "ratio_se": 0.0, "pixels": 0, "spp": 0,
                    "method": "scene has no display: no flat field, GT unscaled"}
        x0, y0 = self._flat_field_centre(radius_mm)
        pitch_mm = self.plan.params.pixel_pitch_um * 1e-3
        x = (np.arange(W) - (W - 1) / 2) * pitch_mm - x0
        y = ((H - 1) / 2 - np.arange(H)) * pitch_mm - y0
        r = np.hypot(*np.meshgrid(x, y))
        sel = r <= max(radius_mm, float(np.sort(r.ravel())[min(3, r.size - 1)]) * (1 + 1e-9))
        idx = np.flatnonzero(sel.ravel()).astype(np.uint32)
        if not self.jit:  # the scalar fallback renders the whole film (Python sensor calls): keep it short
            samples, n_px = min(samples, 1 << 14), H * W
        else:
            n_px = len(idx)
        K = max(2, int(batches))
        spp = max(4, int(samples) // (n_px * K))
        tex_w, tex_h = self.plan.display["texture_px"]
        self.set_display(np.ones((tex_h, tex_w), np.float32))
        cap, gt = np.zeros(K), np.zeros(K)
        for j in range(K):
            cap[j] = self.render_pixels("camera", idx, spp, seed + 2 * j)[sel].mean()
            gt[j] = self.render_pixels("gt_camera", idx, spp, seed + 2 * j + 1)[sel].mean()
        if not gt.mean() > 0:
            raise ParameterError("ground truth: the gt_camera receives no light from a uniform display at the film "
                                 "centre (check its pose and aperture)")
        ratio = float(cap.mean() / gt.mean())
        # delta method on the ratio of two independent batch means
        se = ratio * math.sqrt((cap.var(ddof=1) / cap.mean() ** 2 + gt.var(ddof=1) / gt.mean() ** 2) / K) \
            if cap.mean() > 0 else float("nan")
        return {"ratio": ratio, "ratio_se": float(se), "pixels": int(sel.sum()), "spp": int(spp * K),
                "radius_mm": float(radius_mm), "centre_mm": [float(x0), float(y0)],
                "method": f"uniform display (radiance 1), mean film irradiance of camera / gt_camera over the "
                          f"{int(sel.sum())} pixels within {radius_mm} mm of the film point {x0:.3g}, {y0:.3g} mm "
                          f"(upright read-out), {K} batches"}

    def _flat_field_centre(self, radius_mm: float, margin_mm: float = 1.0) -> tuple[float, float]:
        """Film point (upright read-out x, y in mm) of the flat-field measurement: the film centre when the
        display covers a disc of ``radius_mm + margin_mm`` around it (on the film), else the image of the
        centre of the panel part the film sees (the film rectangle through the inverse paraxial scale,
        clipped to the panel; the panel centre for a yawed or rolled panel), through the chief-ray mapping."""
        d, disp = self.plan.derived, self.plan.display
        cx, cy = float(d["display_x"]), float(d["display_y"])  # panel centre, lens frame, mm
        hw, hh = disp["half_size_mm"]
        m = max(float(disp["magnification"]), 1e-9)
        need = (radius_mm + margin_mm) / m  # on the display, mm
        p = self.plan.params
        posed = p.display_yaw_deg != 0.0 or p.display_roll_deg != 0.0
        if not posed and abs(cx) + need <= hw and abs(cy) + need <= hh:
            return 0.0, 0.0
        if not posed:
            fx, fy = (0.5 * v / m for v in p.film_size_mm)  # the film's half-extent on the display plane
            x0, x1 = max(cx - hw, -fx), min(cx + hw, fx)
            y0, y1 = max(cy - hh, -fy), min(cy + hh, fy)
            if x1 > x0 and y1 > y0:
                cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        rho = math.hypot(cx, cy)
        if rho == 0.0:
            return 0.0, 0.0
        r = float(np.interp(rho, self.plan.mapping["rho_mm"], self.plan.mapping["r_film_mm"]))
        return cx * r / rho, cy * r / rho  # upright read-out: film +x shows scene +x
