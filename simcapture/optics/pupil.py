"""Exit-pupil bounds per radial film band, the way pbrt-v4's ``RealisticCamera`` computes them.

A film-plane camera (``simcapture.camera.filmplane``, lens_mode ``mesh``) shoots each camera ray from a
film point at a point of the lens' rear clear-aperture disc. With an internal stop (the double Gauss:
17.1 mm stop, 20 mm rear element) and vignetting, most of that disc passes no light for off-axis film
points. pbrt-v4 (``RealisticCamera::BoundExitPupil``, PBR 4th ed. section 5.3.4) instead traces, for
each of ``n_bands`` radial bands of the film, rays from film points along the band to a regular grid on
the rear element's bounding square, keeps the grid points whose rays leave the front of the lens, and
stores their bounding box, grown by one grid cell. A camera ray then samples that box (rotated to the
film point's azimuth) instead of the whole disc; its pdf is ``1/area(box)``, so the estimate is
unchanged and only the fraction of wasted samples drops. (A box bounds a round beam loosely: on axis it
is the beam's circumscribed square, 4/pi of its area.) The rear disc alone is not a complete sampling
domain: rays aimed just past the rear rim can still meet the curved rear surface inside its clear
aperture (measured: the double Gauss at 20 mm film radius passes 2 % more area through a 1.5x disc),
hence pbrt's 1.5x square.

Here the rays go from the film toward the scene through the lens turned around
(:func:`..lens.flip_prescription`, ``z' = z_last - z``), traced exactly (:func:`..trace.trace_rays`,
clear apertures and stop included) at one wavelength. Units: mm; film points on +x.
:func:`sampling_efficiency` gives the fraction of camera samples that leave the lens, sampling the full
rear disc or the bounds, and the passing area per film point both ways (the same integral: a check).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .focus import random_pupil_disk
from .lens import DESIGN_WAVELENGTH_NM, Lens, build_lens, flip_prescription
from .trace import trace_rays

__all__ = ["ExitPupilBounds", "reversed_lens", "trace_from_film", "rays_leave_front", "exit_pupil_bounds",
           "sampling_efficiency", "film_irradiance_per_radiance"]


@dataclass(frozen=True)
class ExitPupilBounds:
    """Per band i (film radius ``r_edges_mm[i]..r_edges_mm[i+1]``): the box ``boxes_mm[i] = (xmin, xmax,
    ymin, ymax)`` on the rear-vertex plane, for film points on +x (rotate it to other azimuths)."""

    r_edges_mm: np.ndarray
    boxes_mm: np.ndarray
    rear_radius_mm: float
    sensor_z_mm: float

    def box_for(self, r_mm: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(self.r_edges_mm, r_mm, side="right") - 1, 0, len(self.boxes_mm) - 1)
        return self.boxes_mm[i]


def reversed_lens(lens: Lens) -> Lens:
    """``lens`` turned around (light from the film toward the scene), in ``z' = z_last - z``."""
    if lens.kind != "refractive" or lens.prescription is None:
        raise ValueError(f"lens {lens.name!r}: exit-pupil bounds need a refractive lens built from a prescription")
    d = lens.prescription
    surfaces = flip_prescription(d["surfaces"], d.get("object_material", "air"))
    zl = lens.last_vertex_z_mm
    return build_lens(lens.name + "_reversed", surfaces, stop={"z_mm": zl - lens.stop.z_mm,
                                                               "diameter_mm": lens.stop.diameter_mm},
                      object_material=lens.surfaces[-1].material_after.name)


def trace_from_film(rev: Lens, lens: Lens, film_xy_mm: np.ndarray, rear_xy_mm: np.ndarray, sensor_z_mm: float,
                    wavelength_nm: float = DESIGN_WAVELENGTH_NM):
    """The rays from film point i toward rear-plane point i through the reversed lens ``rev``
    (:func:`..trace.trace_rays` result, reversed frame) and their unit directions at the film."""
    zf = lens.last_vertex_z_mm - sensor_z_mm  # the film in the reversed frame (z' < 0)
    o = np.column_stack([film_xy_mm, np.full(len(film_xy_mm), zf)])
    t = np.column_stack([rear_xy_mm, np.zeros(len(rear_xy_mm))])
    d = t - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return trace_rays(rev, o, d, wavelength_nm), d


def rays_leave_front(rev: Lens, lens: Lens, film_xy_mm: np.ndarray, rear_xy_mm: np.ndarray, sensor_z_mm: float,
                     wavelength_nm: float = DESIGN_WAVELENGTH_NM) -> np.ndarray:
    """(N,) bool: the ray from film point i toward rear-plane point i passes the whole lens and its stop."""
    return trace_from_film(rev, lens, film_xy_mm, rear_xy_mm, sensor_z_mm, wavelength_nm)[0].alive


def film_irradiance_per_radiance(lens: Lens, sensor_z_mm: float, film_xy_mm, *, n: int = 200_000, seed: int = 0,
                                 disc_scale: float = 1.5, wavelength_nm: float = DESIGN_WAVELENGTH_NM):
    """Film irradiance per unit scene radiance E/L (sr: mm^2 of aperture / mm^2 of distance) at one film point,
    for a uniform scene filling every ray that leaves the lens' front: the Monte Carlo estimate of
    ``int T cos^2(theta) / d^2 dA`` over a disc of ``disc_scale`` x the rear clear aperture on the rear-vertex
    plane (T: the product of unpolarised Fresnel transmittances, 0 for a vignetted ray), the numpy tracer's
    counterpart of the film-plane camera's estimate. Returns ``(E/L, standard error)``."""
    rev = reversed_lens(lens)
    rng = np.random.default_rng(seed)
    R = disc_scale * float(lens.surfaces[-1].semi_aperture_mm)
    pts = random_pupil_disk(n, rng) * R
    film = np.tile(np.asarray(film_xy_mm, dtype=np.float64).reshape(1, 2), (n, 1))
    res, d = trace_from_film(rev, lens, film, pts, sensor_z_mm, wavelength_nm)
    dist2 = np.sum((pts - film) ** 2, axis=1) + (sensor_z_mm - lens.last_vertex_z_mm) ** 2
    f = np.where(res.alive, res.weight, 0.0) * d[:, 2] ** 2 / dist2 * (np.pi * R * R)
    return float(f.mean()), float(f.std(ddof=1) / np.sqrt(n))


def exit_pupil_bounds(lens: Lens, sensor_z_mm: float, film_radius_mm: float, *, n_bands: int = 32,
                      grid: int = 64, radii_per_band: int = 4, rear_scale: float = 1.5,
                      wavelength_nm: float = DESIGN_WAVELENGTH_NM) -> ExitPupilBounds:
    """pbrt-v4-style bounds: ``grid`` x ``grid`` points on the square of half side ``rear_scale`` x the rear
    element's semi-aperture (pbrt: 1.5; a ray aimed past the rear rim can still meet the curved rear
    surface inside its clear aperture), ``radii_per_band`` film radii per band; the box of passing grid
    points grown by one cell (a band with none: a zero box)."""
    if n_bands < 1 or grid < 2 or radii_per_band < 1 or not rear_scale >= 1:
        raise ValueError(f"n_bands ({n_bands}), grid ({grid}), radii_per_band ({radii_per_band}) and rear_scale "
                         f"({rear_scale}) must be >= 1, >= 2, >= 1 and >= 1")
    if not (film_radius_mm > 0):
        raise ValueError(f"film_radius_mm must be > 0, got {film_radius_mm!r}")
    rev = reversed_lens(lens)
    R = float(lens.surfaces[-1].semi_aperture_mm)
    H = rear_scale * R
    g = np.linspace(-H, H, grid)
    cell = g[1] - g[0]
    gx, gy = [a.ravel() for a in np.meshgrid(g, g, indexing="ij")]
    edges = np.linspace(0.0, film_radius_mm, n_bands + 1)
    boxes = np.zeros((n_bands, 4))
    for i in range(n_bands):
        rs = np.linspace(edges[i], edges[i + 1], radii_per_band)
        fx = np.repeat(rs, len(gx))
        film = np.column_stack([fx, np.zeros_like(fx)])
        rear = np.column_stack([np.tile(gx, len(rs)), np.tile(gy, len(rs))])
        ok = rays_leave_front(rev, lens, film, rear, sensor_z_mm, wavelength_nm)
        if ok.any():
            px, py = rear[ok, 0], rear[ok, 1]
            boxes[i] = (px.min() - cell, px.max() + cell, py.min() - cell, py.max() + cell)
    boxes[:, 0:4:2] = np.maximum(boxes[:, 0:4:2], -H)
    boxes[:, 1:4:2] = np.minimum(boxes[:, 1:4:2], H)
    return ExitPupilBounds(edges, boxes, R, float(sensor_z_mm))


def sampling_efficiency(lens: Lens, bounds: ExitPupilBounds, film_r_mm, *, n: int = 20_000, seed: int = 0,
                        disc_scale: float = 1.5, wavelength_nm: float = DESIGN_WAVELENGTH_NM) -> list[dict]:
    """Per film radius: the fraction of camera samples that leave the lens and the rear-plane area whose
    rays pass (mm^2, with its standard error), for three samplings: ``disc`` (the rear clear-aperture
    disc, the film-plane sensor's ``mesh`` mode), ``disc_wide`` (a disc ``disc_scale`` x larger, which
    holds every passing ray) and ``bounds`` (the band's box)."""
    rev = reversed_lens(lens)
    rng = np.random.default_rng(seed)
    R = bounds.rear_radius_mm
    out = []
    for r in np.atleast_1d(np.asarray(film_r_mm, dtype=np.float64)):
        film = np.column_stack([np.full(n, r), np.zeros(n)])
        x0, x1, y0, y1 = bounds.box_for(np.array([r]))[0]
        box_area = max(x1 - x0, 0.0) * max(y1 - y0, 0.0)
        samplings = {"disc": (random_pupil_disk(n, rng) * R, np.pi * R * R),
                     "disc_wide": (random_pupil_disk(n, rng) * (disc_scale * R), np.pi * (disc_scale * R) ** 2),
                     "bounds": (np.column_stack([x0 + (x1 - x0) * rng.random(n), y0 + (y1 - y0) * rng.random(n)]),
                                box_area)}
        row = {"film_r_mm": float(r)}
        for key, (pts, area) in samplings.items():
            e = float(rays_leave_front(rev, lens, film, pts, bounds.sensor_z_mm, wavelength_nm).mean()) if area > 0 else 0.0
            row[f"efficiency_{key}"] = e
            row[f"area_{key}_mm2"] = e * area
            row[f"area_{key}_err_mm2"] = float(np.sqrt(max(e * (1 - e), 1e-12) / n) * area)
            row[f"sampled_area_{key}_mm2"] = float(area)
        out.append(row)
    return out
