r"""Fast image formation (``--method fast``): display radiance -> film irradiance per band via PSF maps.

Outline (per band ``b``)
------------------------
1. **PSF map** (:func:`simcapture.psf.maps.compute_psf_map`): PSFs traced at ``n_rings`` display
   heights whose centroids land on equally spaced film radii from the axis to the corner of the
   padded film; a cheap pilot trace (4096 rays per field) places them and estimates the support.
2. **Source on the film grid**: every (padded) film pixel centre ``x_f`` is mapped back through the
   traced distortion to the display, ``x_d = g⁻¹(|x_f|) x_f/|x_f|`` (same azimuth: the read-out is
   upright), the display radiance is sampled there (bilinear; anti-aliased first when display pixels
   are smaller than film pixels) and multiplied by ``P(h)/J(h)`` [sr] (throughput over the area
   magnification, :class:`~simcapture.psf.maps.PSFMap`). Unit: W·m⁻²·nm⁻¹ when the radiance is
   W·sr⁻¹·m⁻²·nm⁻¹; for a uniform display this *is* the film irradiance.
3. **Blur**: the spatially varying PSF (polar-ring interpolation of exact rotations of the traced
   PSFs, compressed to eigen-PSFs, :mod:`simcapture.psf.svconv`) is applied; the padding (the kernel
   half-width) lets light from outside the film's field blur in, as in the trace; the result is
   cropped to the film grid.

Conventions (shared with the traced path, ``simcapture.camera.filmplane``): film pixel ``[row, col]``
of a ``H x W`` grid of pitch ``p`` has its centre at the upright read-out position
``x = (col - (W-1)/2) p``, ``y = ((H-1)/2 - row) p`` (the lens-frame film point is ``(-x, -y)``: the
180° read-out). A display point at lens-frame ``(X, Y, -d)`` is imaged near upright ``(x, y) ∝ (X, Y)``.
The display radiance array ``[row, col]`` has column increasing with lens-frame ``+X`` and row
increasing with ``-Y`` (row 0 at the top): the image as the camera sees it, **not** mirrored.

Approximations (each a knob of :class:`FastSettings`, measured by ``python -m simcapture.report``):
PSF interpolation between rings and azimuths, eigen-PSF truncation, the kernel support (the energy
beyond it, reported, is dropped as light leaving the film would be), Monte Carlo noise of the map,
the point-sampled source (exact for a source linear across a film pixel), sources in the padding
beyond the outermost ring use that ring's PSF. Negative values from the eigen-PSF truncation are
set to 0 and their (tiny) energy is reported in ``info["negative_energy_fraction"]``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import ndimage

from simcapture.psf.maps import PSFMap, PSFMapError, compute_psf_map
from simcapture.psf.svconv import LowRankSVPSF, low_rank_operator, node_weights, pixel_polar, polar_nodes

__all__ = ["FilmGrid", "PanelGeometry", "FastSettings", "FastRenderer", "render_bands"]


@dataclass(frozen=True)
class FilmGrid:
    """The film's pixel grid, centred on the optical axis.

    Attributes
    ----------
    width_px, height_px : pixels (> 0).
    pixel_pitch_um : pixel pitch, µm (> 0).
    """

    width_px: int
    height_px: int
    pixel_pitch_um: float

    def __post_init__(self):
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v > 0):
                raise ValueError(f"FilmGrid.{name} must be a positive integer, got {v!r}")
        if not (np.isfinite(self.pixel_pitch_um) and self.pixel_pitch_um > 0):
            raise ValueError(f"FilmGrid.pixel_pitch_um must be positive, got {self.pixel_pitch_um!r}")

    @property
    def pitch_mm(self) -> float:
        return self.pixel_pitch_um * 1e-3

    @property
    def corner_radius_px(self) -> float:
        return math.hypot(self.width_px / 2, self.height_px / 2)


@dataclass(frozen=True)
class PanelGeometry:
    """The displayed image's rectangle on the display plane (lens frame, mm).

    Attributes
    ----------
    width_mm, height_mm : size of the image area (> 0).
    center_x_mm, center_y_mm : centre of the image area (lens frame, default on axis).
    """

    width_mm: float
    height_mm: float
    center_x_mm: float = 0.0
    center_y_mm: float = 0.0

    def __post_init__(self):
        for name in ("width_mm", "height_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PanelGeometry.{name} must be a positive length in mm, got {v!r}")


@dataclass(frozen=True)
class FastSettings:
    """Knobs of the fast path (the error-vs-time report sweeps them).

    Attributes
    ----------
    n_rings : traced fields / interpolation rings from the axis to the padded film corner (>= 2).
    arc_spacing_px : largest arc between nodes on a ring (default: the ring spacing).
    rays_per_psf : rays per traced PSF and band.
    support_energy : fraction of each PSF's energy the kernel support must hold (adaptive support).
    max_half_px : cap on the kernel half-width (None: no cap; the captured energy is reported).
    rank_tol : relative Frobenius residual allowed for the eigen-PSF truncation.
    max_rank : cap on the number of eigen-PSFs.
    seed : RNG seed of the PSF map.
    antialias : Gaussian pre-filter of display images finer than the film grid.
    """

    n_rings: int = 10
    arc_spacing_px: float | None = None
    rays_per_psf: int = 65536
    support_energy: float = 0.999
    max_half_px: int | None = None
    rank_tol: float = 3e-3
    max_rank: int | None = 64
    seed: int = 0
    antialias: bool = True

    def __post_init__(self):
        if not (isinstance(self.n_rings, (int, np.integer)) and self.n_rings >= 2):
            raise ValueError(f"FastSettings.n_rings must be an integer >= 2, got {self.n_rings!r}")
        if self.arc_spacing_px is not None and not self.arc_spacing_px > 0:
            raise ValueError(f"FastSettings.arc_spacing_px must be positive, got {self.arc_spacing_px!r}")
        if not (0.5 < self.support_energy <= 1.0):
            raise ValueError(f"FastSettings.support_energy must be in (0.5, 1], got {self.support_energy!r}")
        if not (isinstance(self.rays_per_psf, (int, np.integer)) and self.rays_per_psf >= 16):
            raise ValueError(f"FastSettings.rays_per_psf must be an integer >= 16, got {self.rays_per_psf!r}")


class FastRenderer:
    """PSF-map image formation for one lens, focus, display distance, film grid and band set.

    Built once (PSF map + one prepared operator per band); :meth:`render_bands` is then cheap.

    Parameters
    ----------
    lens
        A :mod:`simcapture.optics` lens.
    sensor_z_mm, object_distance_mm
        Film plane z and display distance (mm), as in the traced scene.
    film
        The film grid (same as the renderer's band images).
    wavelengths_nm
        (B,) one wavelength per band: the wavelength the traced path uses for the lens IOR.
    settings
        :class:`FastSettings`.
    tracer
        Optional ray tracer override (tests).
    """

    def __init__(self, lens, *, sensor_z_mm: float, object_distance_mm: float, film: FilmGrid,
                 wavelengths_nm, settings: FastSettings | None = None, tracer=None):
        t0 = time.perf_counter()
        self.lens = lens
        self.film = film
        self.settings = settings or FastSettings()
        self.sensor_z_mm = float(sensor_z_mm)
        self.object_distance_mm = float(object_distance_mm)
        lam = np.atleast_1d(np.asarray(wavelengths_nm, dtype=np.float64))
        s = self.settings
        p = film.pitch_mm
        mid = float(lam[lam.size // 2])
        kw = dict(sensor_z_mm=sensor_z_mm, object_distance_mm=object_distance_mm, tracer=tracer, seed=s.seed)
        # pilot 0: axial magnification; pilot 1: distortion + support up to beyond the film corner
        pil0 = compute_psf_map(lens, field_heights_mm=[1.0], wavelengths_nm=[mid], rays_per_psf=1024, **kw)
        m0 = float(pil0.axial_magnification[0])
        if not m0 > 0:
            raise PSFMapError(f"the lens forms no image at sensor_z_mm = {sensor_z_mm} (magnification {m0})")
        r_film = film.corner_radius_px * p
        pil1 = compute_psf_map(lens, field_heights_mm=np.linspace(0, 1.6 * r_film / m0, 9)[1:],
                               wavelengths_nm=[mid], rays_per_psf=4096, **kw)
        half = int(pil1.support_half_px(pixel_pitch_um=film.pixel_pitch_um, energy=s.support_energy).max())
        if s.max_half_px is not None:
            half = min(half, int(s.max_half_px))
        r_need_px = math.hypot(film.width_px / 2 + half, film.height_px / 2 + half)
        radii_mm = np.linspace(0.0, r_need_px * p, s.n_rings)
        heights = np.concatenate([[0.0], pil1.display_height_mm(0, radii_mm[1:])]) if r_need_px * p <= \
            float(pil1.film_radius_mm(0, pil1.field_heights_mm[-1] * 1.5)) else None
        if heights is None:
            raise PSFMapError(f"the padded film (corner {r_need_px * p:.3g} mm) lies beyond the field the pilot "
                              "trace could map: the lens' field is too small for this film")
        self.psf_map: PSFMap = compute_psf_map(lens, field_heights_mm=heights[1:], wavelengths_nm=lam,
                                               rays_per_psf=s.rays_per_psf, **kw)
        t_map = time.perf_counter() - t0
        # final support from the full map (capped); one half-width for all bands
        sup = self.psf_map.support_half_px(pixel_pitch_um=film.pixel_pitch_um, energy=s.support_energy)
        half = int(sup.max())
        if s.max_half_px is not None:
            half = min(half, int(s.max_half_px))
        self.half_px = half
        self.pad_px = half
        self.shape_padded = (film.height_px + 2 * half, film.width_px + 2 * half)
        self.center_padded = ((self.shape_padded[1] - 1) / 2, (self.shape_padded[0] - 1) / 2)
        self.operators: list[LowRankSVPSF] = []
        self.captured_energy = np.zeros((lam.size, self.psf_map.n_fields))
        self._src_coords: list[tuple[np.ndarray, np.ndarray]] = []
        rad_px, phi = pixel_polar(self.shape_padded, self.center_padded)
        for b in range(lam.size):
            t1 = time.perf_counter()
            ring_px = np.concatenate([[0.0], self.psf_map.image_heights_mm[b, 1:] / p])
            if np.any(np.diff(ring_px) <= 0):
                raise PSFMapError(f"traced image heights of band {b} are not increasing: {ring_px.tolist()}")
            arc = s.arc_spacing_px or float(np.mean(np.diff(ring_px)))
            nodes = polar_nodes(ring_px, arc)
            kern = np.stack([self.psf_map.kernel(b, int(i), pixel_pitch_um=film.pixel_pitch_um, half_px=half,
                                                 angle_rad=float(a))
                             for i, a in zip(nodes.ring_of_node, nodes.angle_of_node)])
            for f in range(self.psf_map.n_fields):
                self.captured_energy[b, f] = float(kern[nodes.first_node(f)].sum())
            w = node_weights(nodes, self.shape_padded, self.center_padded)
            op = low_rank_operator(kern, w, self.shape_padded, rel_tol=s.rank_tol, max_rank=s.max_rank)
            op.info.update(n_nodes=nodes.n_nodes, build_s=time.perf_counter() - t1)
            self.operators.append(op)
            # source geometry: display height of each padded film pixel (extrapolated linearly
            # beyond the outermost traced field) and P/J there
            r_mm = rad_px * p
            g_tab_h = np.linspace(0.0, float(heights[-1]) * 1.2, 2049)
            g_tab = self.psf_map.film_radius_mm(b, g_tab_h)
            h_src = np.interp(r_mm, g_tab, g_tab_h)
            beyond = r_mm > g_tab[-1]
            slope = (g_tab_h[-1] - g_tab_h[-2]) / (g_tab[-1] - g_tab[-2])
            h_src = np.where(beyond, g_tab_h[-1] + (r_mm - g_tab[-1]) * slope, h_src)
            factor = self.psf_map.irradiance_per_radiance_sr(b, np.minimum(h_src, float(heights[-1])))
            self._src_coords.append((h_src, factor))
        self._phi = phi
        self.info = {"psf_map_s": t_map, "setup_s": time.perf_counter() - t0, "half_px": half,
                     "ranks": [op.rank for op in self.operators],
                     "rank_residuals": [op.rel_residual for op in self.operators],
                     "n_nodes": [op.n_nodes for op in self.operators],
                     "captured_energy_min": float(self.captured_energy.min()),
                     "settings": asdict(self.settings),
                     "axial_magnification": float(m0)}

    # ------------------------------------------------------------------------------------------
    def source(self, band: int, radiance: np.ndarray, panel: PanelGeometry, *,
               background_radiance: float = 0.0) -> np.ndarray:
        """Step 2: the display radiance mapped onto the padded film grid, times ``P/J`` (W·m⁻²·nm⁻¹)."""
        rad = np.asarray(radiance, dtype=np.float64)
        if rad.ndim != 2:
            raise ValueError(f"radiance: expected one band (h, w), got shape {rad.shape}")
        if not np.all(np.isfinite(rad)) or rad.min() < 0:
            raise ValueError("radiance must be finite and non-negative (W·sr⁻¹·m⁻²·nm⁻¹)")
        hd, wd = rad.shape
        pw = panel.width_mm / wd
        ph = panel.height_mm / hd
        h_src, factor = self._src_coords[band]
        if self.settings.antialias:
            foot_px = min(pw, ph) * self.info["axial_magnification"] / self.film.pitch_mm
            if foot_px < 1.0:
                rad = ndimage.gaussian_filter(rad, sigma=max(0.0, (1.0 / foot_px - 1.0) / 2.0), mode="nearest")
        x_mm = h_src * np.cos(self._phi) - panel.center_x_mm
        y_mm = h_src * np.sin(self._phi) - panel.center_y_mm
        col = x_mm / pw + (wd - 1) / 2
        row = (hd - 1) / 2 - y_mm / ph
        # pixels are squares of the panel: inside the image area means |x| <= width/2
        inside = (np.abs(x_mm) <= panel.width_mm / 2) & (np.abs(y_mm) <= panel.height_mm / 2)
        val = ndimage.map_coordinates(rad, [np.clip(row, 0, hd - 1), np.clip(col, 0, wd - 1)], order=1, mode="nearest")
        val = np.where(inside, val, background_radiance)
        return val * factor

    def render_bands(self, radiance_bands, panel: PanelGeometry, *, background_radiance=0.0,
                     workers: int | None = None) -> tuple[np.ndarray, dict]:
        """Film irradiance ``(B, H, W)`` W·m⁻²·nm⁻¹ from display radiance ``(B, h, w)`` W·sr⁻¹·m⁻²·nm⁻¹.

        ``background_radiance``: scalar or (B,) radiance outside the image area (panel black level).
        Returns the irradiance and an info dict (timings, negative-energy fraction).
        """
        t0 = time.perf_counter()
        bands = np.asarray(radiance_bands)
        nb = len(self.operators)
        if bands.ndim != 3 or bands.shape[0] != nb:
            raise ValueError(f"radiance_bands: expected shape ({nb}, h, w), got {bands.shape}")
        bg = np.broadcast_to(np.asarray(background_radiance, dtype=np.float64), (nb,))
        out = np.zeros((nb, self.film.height_px, self.film.width_px), dtype=np.float64)
        neg = 0.0
        tot = 0.0
        pad = self.pad_px
        for b in range(nb):
            src = self.source(b, bands[b], panel, background_radiance=float(bg[b]))
            img = self.operators[b].apply(src, workers=workers)[pad:pad + self.film.height_px,
                                                                pad:pad + self.film.width_px]
            neg += float(-img[img < 0].sum())
            tot += float(np.abs(img).sum())
            out[b] = np.maximum(img, 0.0)
        return out, {"render_s": time.perf_counter() - t0,
                     "negative_energy_fraction": neg / tot if tot > 0 else 0.0}


def render_bands(lens, *, sensor_z_mm: float, object_distance_mm: float, film: FilmGrid, panel: PanelGeometry,
                 radiance_bands, wavelengths_nm, settings: FastSettings | None = None,
                 background_radiance=0.0) -> tuple[np.ndarray, dict]:
    """One-shot fast image formation (builds a :class:`FastRenderer`; reuse one for many images)."""
    fr = FastRenderer(lens, sensor_z_mm=sensor_z_mm, object_distance_mm=object_distance_mm, film=film,
                      wavelengths_nm=wavelengths_nm, settings=settings)
    img, info = fr.render_bands(radiance_bands, panel, background_radiance=background_radiance)
    return img, {**fr.info, **info}
