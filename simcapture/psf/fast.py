r"""Fast image formation (``--method fast``): display radiance -> film irradiance per band via PSF maps.

Outline (per band ``b``)
------------------------
1. **PSF map** (:func:`simcapture.psf.maps.compute_psf_map`): PSFs traced at ``n_rings`` display
   heights whose reference points land on film radii (equally spaced, or crowded outwards by
   ``ring_power``) from the axis to where the display's image ends (its corner, or the padded film's
   corner if the display overfills the film); a cheap pilot trace (1024 rays per field) gives the
   distortion that places them. The film grid is padded
   (by up to the kernel half-width) only where the display's image reaches beyond the film.
2. **Source on the film grid**: every (padded) film pixel centre ``x_f`` is mapped back through the
   traced distortion to the display, ``x_d = g⁻¹(|x_f|) x_f/|x_f|`` (same azimuth: the read-out is
   upright), the display radiance is sampled there (bilinear; anti-aliased first when display pixels
   are smaller than film pixels; by default instead the texels' exact mean over each (sub-)pixel cell,
   :mod:`simcapture.psf.pixel_source`) and multiplied by ``P(h)/J(h)`` [sr] (throughput over the area
   magnification, :class:`~simcapture.psf.maps.PSFMap`). Unit: W·m⁻²·nm⁻¹ when the radiance is
   W·sr⁻¹·m⁻²·nm⁻¹; for a uniform display this *is* the film irradiance.
3. **Blur**: the spatially varying PSF (polar-ring interpolation of exact rotations of the traced
   PSFs, compressed to eigen-PSFs, :mod:`simcapture.psf.svconv`) is applied; the padding (the kernel
   half-width) lets light from outside the film's field blur in, as in the trace; the result is
   cropped to the film grid.
4. **Streaming** (bounded memory): overlap-save tiles of the film, tile-major over a group of bands
   (:func:`~simcapture.psf.svconv.split_apply_tiles_bands`: a tile's node weights and source geometry once
   for all); steps 2-3 and the box average run per tile, so only the output planes (and one coarse tail
   plane per band of the group) grow with the image. The tile follows the budget
   ``FastSettings.memory_gb`` (:meth:`FastRenderer.plan_tiles`). PSF maps go through the cache of
   :mod:`simcapture.psf.cache` when ``FastSettings.cache_dir`` is set.

Conventions (shared with the traced path, ``simcapture.camera.filmplane``): film pixel ``[row, col]``
of a ``H x W`` grid of pitch ``p`` has its centre at the upright read-out position
``x = (col - (W-1)/2) p``, ``y = ((H-1)/2 - row) p`` (the lens-frame film point is ``(-x, -y)``: the
180° read-out). A display point at lens-frame ``(X, Y, -d)`` is imaged near upright ``(x, y) ∝ (X, Y)``.
The display radiance array ``[row, col]`` has column increasing with lens-frame ``+X`` and row
increasing with ``-Y`` (row 0 at the top): the image as the camera sees it, **not** mirrored.

Approximations (each a knob of :class:`FastSettings`, measured by ``python -m simcapture.report``):
PSF interpolation between rings and azimuths, eigen-PSF truncation, the kernel support (the energy
beyond it, reported, is dropped as light leaving the film would be), Monte Carlo noise of the map,
the source's cell means (box filter: exact for texels, the cell's preimage taken as a box) or point samples
(``source_filter="point"``: exact for a source linear across a cell), sources in the padding
beyond the outermost ring use that ring's PSF. Negative values from the eigen-PSF truncation are
set to 0 and their (tiny) energy is reported in ``info["negative_energy_fraction"]``.
"""

from __future__ import annotations

import math
import os
import threading
import time
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from simcapture.psf.maps import PSFMap, PSFMapError
from simcapture.psf.svconv import SplitSVPSF, polar_nodes, split_apply_tiles_bands, split_operator

__all__ = ["FilmGrid", "PanelGeometry", "FastSettings", "FastRenderer", "render_bands", "default_memory_gb"]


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
    """The displayed image's rectangle and its pose (lens frame, mm and degrees).

    The pose is the traced scene's (``scenes/lcd.xml``: the rectangle is rotated about +z by ``roll_deg``,
    then about +y by ``yaw_deg``, then moved to its centre ``(center_x_mm, center_y_mm, -d)``).

    Attributes
    ----------
    width_mm, height_mm : size of the image area (> 0).
    center_x_mm, center_y_mm : centre of the image area (lens frame, default on axis).
    yaw_deg : rotation about +y (degrees, |yaw| < 80).
    roll_deg : rotation about the optical axis +z (degrees).
    """

    width_mm: float
    height_mm: float
    center_x_mm: float = 0.0
    center_y_mm: float = 0.0
    yaw_deg: float = 0.0
    roll_deg: float = 0.0

    def __post_init__(self):
        for name in ("width_mm", "height_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PanelGeometry.{name} must be a positive length in mm, got {v!r}")
        for name in ("center_x_mm", "center_y_mm", "roll_deg"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"PanelGeometry.{name} must be finite, got {getattr(self, name)!r}")
        if not (np.isfinite(self.yaw_deg) and abs(self.yaw_deg) < 80.0):
            raise ValueError(f"PanelGeometry.yaw_deg must be in (-80, 80) degrees, got {self.yaw_deg!r}")

    @property
    def key(self) -> tuple:
        return (self.width_mm, self.height_mm, self.center_x_mm, self.center_y_mm, self.yaw_deg, self.roll_deg)

    def _axes(self):
        """Unit vectors of the panel's local +x, +y and normal in the lens frame (roll, then yaw)."""
        cr, sr = math.cos(math.radians(self.roll_deg)), math.sin(math.radians(self.roll_deg))
        cy, sy = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        # R_y(yaw) R_z(roll) applied to e_x, e_y, e_z
        ex = np.array([cy * cr, sr, -sy * cr])
        ey = np.array([-cy * sr, cr, sy * sr])
        ez = np.array([sy, 0.0, cy])
        return ex, ey, ez

    def local_mm(self, x_mm, y_mm, *, distance_mm: float, pivot_z_mm: float):
        """Panel-local ``(u, v)`` (mm from the image centre) seen along the lines of sight of nominal points.

        ``(x_mm, y_mm)`` are points of the untilted plane ``z = -distance_mm``; each defines the line of
        sight from the pupil point ``(0, 0, pivot_z_mm)`` (the stop centre: exact for a stop in object space,
        and for a distant panel to ``(pivot error / distance)²`` otherwise). Returns where that line meets the
        posed panel, in its local coordinates (NaN where it never does).
        """
        x = np.asarray(x_mm, dtype=np.float64)
        y = np.asarray(y_mm, dtype=np.float64)
        zc = -float(distance_mm)
        if self.yaw_deg == 0.0 and self.roll_deg == 0.0:
            return x - self.center_x_mm, y - self.center_y_mm
        ex, ey, ez = self._axes()
        c = np.array([self.center_x_mm, self.center_y_mm, zc])
        o = np.array([0.0, 0.0, float(pivot_z_mm)])
        dz = zc - o[2]
        # ray o + t (x, y, dz): n.(o + t d - c) = 0
        denom = ez[0] * x + ez[1] * y + ez[2] * dz
        t = np.where(np.abs(denom) > 1e-12, float(np.dot(ez, c - o)) / np.where(denom == 0, 1.0, denom), np.nan)
        t = np.where(t > 0, t, np.nan)
        px, py, pz = t * x - c[0], t * y - c[1], o[2] + t * dz - c[2]
        return px * ex[0] + py * ex[1] + pz * ex[2], px * ey[0] + py * ey[1] + pz * ey[2]

    def nominal_half_extent_mm(self, *, distance_mm: float, pivot_z_mm: float) -> tuple[float, float]:
        """Largest |x| and |y| of the image area's corners projected onto the nominal plane (lens frame)."""
        if self.yaw_deg == 0.0 and self.roll_deg == 0.0:
            return abs(self.center_x_mm) + self.width_mm / 2, abs(self.center_y_mm) + self.height_mm / 2
        ex, ey, _ = self._axes()
        c = np.array([self.center_x_mm, self.center_y_mm, -float(distance_mm)])
        hx = hy = 0.0
        for su in (-1, 1):
            for sv in (-1, 1):
                q = c + su * self.width_mm / 2 * ex + sv * self.height_mm / 2 * ey
                s = (-float(distance_mm) - pivot_z_mm) / (q[2] - pivot_z_mm)
                hx, hy = max(hx, abs(q[0] * s)), max(hy, abs(q[1] * s))
        return hx, hy


@dataclass(frozen=True)
class FastSettings:
    """Knobs of the fast path (the error-vs-time report sweeps them).

    Attributes
    ----------
    n_rings : traced fields / interpolation rings from the axis to the padded film corner (>= 2).
        ``benchmarks/fast_vs_trace.py --sweep`` (180x120, 4 bands, 3 mm folded lens, core 18) measured 0.855 / 0.771 /
        0.746 % rel. RMSE at 10 / 14 / 20 rings (288 / 579 / 1204 nodes) at the same time per image there; the gain
        is the azimuthal nodes' (14 rings at 243 nodes: 0.851 %). The default stays 10: the nodes set the memory of
        the full-resolution tail tiers applied node by node (6000x4000: 440 kB a node and band, float32), 579 would
        no longer fit ``tail_exact_mb`` or :data:`TAIL_EXACT_SHARE` of an 8 GB budget.
    ring_power : ring ``i`` of ``n`` lies at film radius ``r_max (i / (n - 1))**ring_power`` (1: equally spaced;
        below 1 the rings crowd outwards, where most pixels lie). Measured (10 rings, core 18, the sweep above):
        0.999 / 0.813 / 0.855 / 0.828 % at powers 0.5 / 0.7 / 1 / 1.4: not monotonic (where the rings fall on the
        zone hand-overs of the Fresnel PSF matters more than the spacing law), so the default stays 1.
    arc_spacing_px : largest arc between nodes on a ring (default: the ring spacing).
    rays_per_psf : rays per traced PSF and band.
    support_energy : fraction of each PSF's energy the kernel support must hold (adaptive support).
    max_half_px : cap on the kernel half-width (None: no cap; the captured energy is reported).
    rank_tol : relative Frobenius residual allowed for the eigen-PSF truncation.
    max_rank : cap on the number of eigen-PSFs.
    seed : RNG seed of the PSF map.
    antialias : Gaussian pre-filter of display images finer than the film grid (``source_filter="point"``).
    tracer : ``"auto"`` (the lens mesh through Mitsuba, as the traced path sees it, for refractive
        lenses; the numpy tracer for ideal / pinhole), ``"mesh"`` or ``"numpy"`` (exact analytic
        surfaces; light that meets a Fresnel riser or valley fillet is followed through its
        re-interactions with the folded surface, :func:`simcapture.optics.trace.trace_rays`), or ``"drjit"``
        (the same exact tracer as one drjit kernel, :mod:`simcapture.optics.trace_drjit`, ~5x faster than
        the mesh on the folded lens; numpy where it does not apply).
    max_interfaces : lens crossings allowed on the mesh (the ``lensfollow`` integrator's
        ``max_depth - 1``; the scene default max_depth 5 -> 4).
    sag_tolerance_mm : mesh tessellation tolerance (the renderer's default).
    core_half_px : half-width of the PSF core applied at full resolution (film px; the rest, the tail, is
        applied on a grid binned ``tail_factor`` x ``tail_factor``; see
        :class:`~simcapture.psf.svconv.SplitSVPSF`). 18 (was 12): the same sweep measured 0.955 / 0.908 / 0.855 /
        0.877 / 0.877 % at 12 / 15 / 18 / 24 / 36 px (10 rings; 24 and 36: ``results/fast_sweep_core_tail.log.txt``),
        at 7-27 % more time per image (CPU s, timed in turn: astronaut 0.92 vs 0.86 at load ~9, coffee 0.89 vs 0.70 at
        load ~4, 0.682 vs 0.763 %): ``1 / (err² t)`` 1.17x and 1.01x, never worse; the core/tail term halves.
    tail_factor : odd binning factor of the tail grid (1: no split).
    tail_max_rank : cap on the tail's eigen-PSFs (None: ``max_rank``).
    tail_exact_mb : memory (MB = 1e6 bytes, per band, float32) for tail tiers applied node by node, without
        eigen-PSF truncation (:func:`~simcapture.psf.svconv.split_operator`): the tiers, nearest first, whose node
        kernels fit; the rest by eigen-PSFs. A tier's node kernels are rotated copies of an off-axis halo that no low
        rank fits (6000x4000, 625-700 nm, rank 24: residuals 0.32-0.89, centre 14.7 % off the exact sum; node by
        node 0.20 %, ``benchmarks/fast_tail_probe.py``). 0: eigen-PSFs only. The kernels of all bands are held
        at once: at most :data:`TAIL_EXACT_SHARE` of the memory budget in all (6000x4000, 9 bands: none at 4 GB,
        the nearest tier at 6 GB, two at 12 GB).
    tail_max_half : largest tail-kernel half-width in coarse pixels: the tail's binning factor grows
        (``ceil(half / tail_max_half)``) for very wide tails, bounding memory and set-up time; beyond
        ``3 tail_factor`` the tail is tiered instead (grids binned ``tail_factor * 3**i``, :func:`tail_tiers`).
    supersample : work on the film grid subdivided ``n x n`` and box-average at the end: the display
        is integrated over ``n²`` cells per film pixel (as the trace's pixel integral does) and the pixel
        tent of the kernels shrinks to ``1/n`` px; costs ``n²`` in the core convolution.
    source_filter : ``"box"``: each sub-grid cell's source is the exact mean of the display's texels (constant
        radiance per texel, the traced ``nearest`` texture) over the cell's preimage
        (:mod:`simcapture.psf.pixel_source`), which the tent-splatted kernels need to be exact; ``"point"``: the
        bilinear interpolant sampled at the cell centre (after the ``antialias`` Gaussian).
    psf_model : ``"geometric"`` (ray hits) or ``"wave"`` (:mod:`simcapture.psf.wave`: each PSF of the
        map replaced by its wave-optics PSF; distortion and throughput stay traced; ``-D psf_model=wave``).
    wave_window_um, wave_n_side : the wave PSF's coherent window (half-width, µm, centred on the peak;
        light landing beyond it stays geometric) and its pupil grid (rays across the entrance disc).
    memory_gb : peak-memory budget (GB = 1e9 bytes) of :meth:`FastRenderer.render_bands`, the process's
        resident memory included: it sets the tile size of the streamed convolution (nothing but the
        output planes grows with the image). ``None``: :func:`default_memory_gb` (sized to the machine).
    cache_dir : folder of the PSF-map cache (:mod:`simcapture.psf.cache`: maps stored under a hash of all
        their inputs and of the tracing code); ``None``: no cache.
    """

    n_rings: int = 10
    ring_power: float = 1.0
    arc_spacing_px: float | None = None
    rays_per_psf: int = 32768
    support_energy: float = 0.999
    max_half_px: int | None = None
    rank_tol: float = 1e-3
    max_rank: int | None = 96
    seed: int = 0
    antialias: bool = True
    tracer: str = "auto"
    max_interfaces: int = 4
    sag_tolerance_mm: float = 1e-4
    core_half_px: int = 18
    tail_factor: int = 3
    tail_max_rank: int | None = 24
    tail_exact_mb: float = 160.0
    supersample: int = 2
    source_filter: str = "box"
    tail_max_half: int = 80
    psf_model: str = "geometric"
    wave_window_um: float = 96.0
    wave_n_side: int = 192
    memory_gb: float | None = None
    cache_dir: str | None = None

    def __post_init__(self):
        if self.source_filter not in ("box", "point"):
            raise ValueError(f"FastSettings.source_filter must be 'box' or 'point', got {self.source_filter!r}")
        if self.psf_model not in ("geometric", "wave"):
            raise ValueError(f"FastSettings.psf_model must be 'geometric' or 'wave', got {self.psf_model!r}")
        if not (self.wave_window_um > 0 and isinstance(self.wave_n_side, (int, np.integer)) and self.wave_n_side >= 16):
            raise ValueError(f"FastSettings.wave_window_um must be > 0 and wave_n_side an integer >= 16, got "
                             f"{self.wave_window_um!r}, {self.wave_n_side!r}")
        if not (isinstance(self.supersample, (int, np.integer)) and 1 <= self.supersample <= 8):
            raise ValueError(f"FastSettings.supersample must be an integer in 1..8, got {self.supersample!r}")
        if not (isinstance(self.tail_factor, (int, np.integer)) and self.tail_factor >= 1 and self.tail_factor % 2 == 1):
            raise ValueError(f"FastSettings.tail_factor must be an odd integer >= 1, got {self.tail_factor!r}")
        if not (isinstance(self.core_half_px, (int, np.integer)) and self.core_half_px >= 1):
            raise ValueError(f"FastSettings.core_half_px must be an integer >= 1, got {self.core_half_px!r}")
        if self.tracer not in ("auto", "mesh", "numpy", "drjit"):
            raise ValueError(f"FastSettings.tracer must be 'auto', 'mesh', 'numpy' or 'drjit', got {self.tracer!r}")
        if not (isinstance(self.n_rings, (int, np.integer)) and self.n_rings >= 2):
            raise ValueError(f"FastSettings.n_rings must be an integer >= 2, got {self.n_rings!r}")
        if not (np.isfinite(self.ring_power) and 0.25 <= self.ring_power <= 4.0):
            raise ValueError(f"FastSettings.ring_power must be in [0.25, 4], got {self.ring_power!r}")
        if self.arc_spacing_px is not None and not self.arc_spacing_px > 0:
            raise ValueError(f"FastSettings.arc_spacing_px must be positive, got {self.arc_spacing_px!r}")
        if not (0.5 < self.support_energy <= 1.0):
            raise ValueError(f"FastSettings.support_energy must be in (0.5, 1], got {self.support_energy!r}")
        if not (isinstance(self.rays_per_psf, (int, np.integer)) and self.rays_per_psf >= 16):
            raise ValueError(f"FastSettings.rays_per_psf must be an integer >= 16, got {self.rays_per_psf!r}")
        if not (np.isfinite(self.tail_exact_mb) and self.tail_exact_mb >= 0):
            raise ValueError(f"FastSettings.tail_exact_mb must be a number of MB >= 0, got {self.tail_exact_mb!r}")
        if self.memory_gb is not None and not (np.isfinite(self.memory_gb) and self.memory_gb > 0):
            raise ValueError(f"FastSettings.memory_gb must be a positive number of GB, got {self.memory_gb!r}")


def default_memory_gb() -> float:
    """Default memory budget of the fast path: half the machine's physical memory, between 1 and 16 GB."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 8e9
    return float(min(16.0, max(1.0, 0.5 * total / 1e9)))


def current_rss_bytes() -> int:
    """Resident memory of this process now (bytes; Linux ``/proc/self/statm``, else the peak so far)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        import resource

        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


#: the share of the budget left after the fixed memory that the working memory estimate may take. Measured at
#: 6000x4000 (tiered tail, 512-px tiles, 9 bands): the peak above the fixed memory was 1.2x the estimate
#: (0.48 vs 0.40 GB; ``benchmarks/results/fullres_tiers_full.json``), so 0.75 keeps a 1.33x margin over it
PLAN_MARGIN = 0.75

#: share of the memory budget the exact tail tiers' node kernels (float32, all bands:
#: :attr:`FastSettings.tail_exact_mb`) may hold; resident from the set-up on, so the tile plan sees them. 0.1 made
#: the 6000x4000, 9-band capture at 4 GB refuse (the 3-px tier of every band: the set-up peak 2.78 GB, was ~2.3)
TAIL_EXACT_SHARE = 0.05


class FastRenderer:
    """PSF-map image formation for one lens, focus, display distance, film grid and band set.

    Built once (pilot trace at construction; PSF map + one prepared operator per band when the panel
    is first known); :meth:`render_bands` is then cheap.

    Parameters
    ----------
    lens
        A :mod:`simcapture.optics` lens.
    sensor_z_mm, object_distance_mm
        Film plane z and display distance (mm), as in the traced scene.
    film
        The film grid (same as the renderer's band images).
    wavelengths_nm
        (B,) one wavelength per band (the lens IOR of ``dispersion=band``), or (B, S): ``S``
        equal-probability wavelengths per band (the stratum centres of the band's inverse CDF,
        :func:`simcapture.spectral.band_inverse_cdf`), whose PSFs are traced with ``rays_per_psf / S``
        rays each and mixed into the band's PSF (:meth:`~simcapture.psf.maps.PSFMap.merge_wavelengths`):
        the in-band dispersion the traced path's per-sample wavelengths integrate.
    settings
        :class:`FastSettings`.
    panel
        Optional :class:`PanelGeometry`: prepare now (else on the first :meth:`render_bands`). PSFs
        are traced only where the display can put light: up to the film radius of the panel's corner.
    exit_aperture_mm
        ``(z_mm, diameter_mm)`` of the disc the traced path's film-plane camera samples (the
        renderer's ``plan.exit_aperture``); rays leaving the lens outside it are dropped, as the
        trace never generates them. Default: the last vertex plane, the largest clear diameter.
    tracer
        Optional ray tracer override (tests).
    """

    def __init__(self, lens, *, sensor_z_mm: float, object_distance_mm: float, film: FilmGrid,
                 wavelengths_nm, settings: FastSettings | None = None, panel: PanelGeometry | None = None,
                 exit_aperture_mm: tuple[float, float] | None = None, tracer=None, image_point=None):
        t0 = time.perf_counter()
        #: ``film_radius_mm(h_mm)`` of the image point the PSFs are centred on (the capture's GT mapping,
        #: :mod:`simcapture.optics.image_point`); ``None``: the chief ray (a lens used on its own)
        self.image_point = image_point
        self.lens = lens
        self.film = film
        self.settings = settings or FastSettings()
        ss = self.settings.supersample
        #: the internal grid: the film subdivided ``supersample`` x ``supersample`` (block-averaged at the end)
        self.grid = FilmGrid(film.width_px * ss, film.height_px * ss, film.pixel_pitch_um / ss)
        kind = getattr(lens, "kind", "refractive")
        use_mesh = tracer is None and (self.settings.tracer == "mesh" or
                                       (self.settings.tracer == "auto" and kind == "refractive"))
        if use_mesh:
            from simcapture.psf.mitsuba_trace import MitsubaMeshTracer

            if exit_aperture_mm is None:
                exit_aperture_mm = (float(lens.last_vertex_z_mm),
                                    2.0 * max(float(sf.semi_aperture_mm) for sf in lens.surfaces))
            tracer = MitsubaMeshTracer(lens, sag_tolerance_mm=self.settings.sag_tolerance_mm,
                                       max_interfaces=self.settings.max_interfaces,
                                       exit_aperture_z_mm=exit_aperture_mm[0],
                                       exit_aperture_diameter_mm=exit_aperture_mm[1])
        if tracer is None and not use_mesh:   # the exact analytic tracer: its drjit kernel or the numpy reference
            tracer = "drjit" if self.settings.tracer == "drjit" else "numpy"
        self.tracer_name = "mesh (Mitsuba ray_intersect)" if use_mesh else (tracer if isinstance(tracer, str)
                                                                            else "custom")
        self._tracer_desc = ({"kind": "mesh", "sag_tolerance_mm": self.settings.sag_tolerance_mm,
                              "max_interfaces": self.settings.max_interfaces, "exit_aperture_mm": exit_aperture_mm,
                              "chief": "numpy"} if use_mesh else
                             tracer if isinstance(tracer, str) else
                             {"kind": "custom", "name": getattr(tracer, "__qualname__", type(tracer).__qualname__),
                              "of": repr(getattr(tracer, "__self__", None))})
        self.cache_hits = self.cache_misses = 0
        self._chief_tracer = None
        if use_mesh:
            from simcapture.psf.maps import _trace as numpy_trace

            self._chief_tracer = numpy_trace
        self.sensor_z_mm = float(sensor_z_mm)
        self.object_distance_mm = float(object_distance_mm)
        wl = np.asarray(wavelengths_nm, dtype=np.float64)
        if wl.ndim > 2 or wl.size == 0 or not np.all(np.isfinite(wl)):
            raise ValueError(f"wavelengths_nm: expected (B,) or (B, S) finite wavelengths, got shape {wl.shape}")
        #: (B, S) the traced wavelengths per band; ``wavelengths_nm`` (B,) their means
        self.sub_wavelengths_nm = wl.reshape(-1, 1) if wl.ndim < 2 else wl
        self.wavelengths_nm = self.sub_wavelengths_nm.mean(axis=1)
        self._tracer = tracer
        mid = float(self.wavelengths_nm[self.wavelengths_nm.size // 2])
        # pilot 0: axial magnification; pilot 1: distortion out to well beyond the film corner
        pil0 = self._map(field_heights_mm=[1.0], wavelengths_nm=[mid], rays_per_psf=1024)
        m0 = float(pil0.axial_magnification[0])
        if not m0 > 0:
            raise PSFMapError(f"the lens forms no image at sensor_z_mm = {sensor_z_mm} (magnification {m0})")
        self.axial_magnification = m0
        r_film = film.corner_radius_px * film.pitch_mm
        self._pilot = self._map(field_heights_mm=np.linspace(0, 1.6 * r_film / m0, 9)[1:], wavelengths_nm=[mid],
                                rays_per_psf=1024)
        self._panel_key = None
        self.info = {"pilot_s": time.perf_counter() - t0, "axial_magnification": m0,
                     "settings": asdict(self.settings), "tracer": self.tracer_name}
        if panel is not None:
            self.prepare(panel)

    def _kw(self):
        return dict(sensor_z_mm=self.sensor_z_mm, object_distance_mm=self.object_distance_mm,
                    tracer=self._tracer, seed=self.settings.seed, chief_tracer=self._chief_tracer,
                    reference=self.image_point if self.image_point is not None else "chief")

    def _map(self, **kw) -> PSFMap:
        """A PSF map of this renderer's lens, focus and tracer, through the cache (``settings.cache_dir``)."""
        from simcapture.psf.cache import cached_psf_map, psf_map_key

        m, hit = cached_psf_map(self.settings.cache_dir, self.lens, self._tracer_desc, **self._kw(), **kw)
        #: cache key of the last map (the prepared operators' cache builds on it); None without a cache
        self._map_key = None if self.settings.cache_dir is None else psf_map_key(self.lens, self._tracer_desc,
                                                                                 **self._kw(), **kw)
        self.cache_hits += int(hit)
        self.cache_misses += int(not hit)
        return m

    def _pose_kw(self) -> dict:
        """The nominal display plane and the lines-of-sight pivot (the stop centre) for a posed panel."""
        return {"distance_mm": self.object_distance_mm, "pivot_z_mm": float(self.lens.stop.z_mm)}

    def _g(self, h_mm):
        return float(self._pilot.film_radius_mm(0, h_mm))

    def prepare(self, panel: PanelGeometry) -> None:
        """Trace the PSF map and build the per-band operators for sources within ``panel``.

        The stages: :meth:`_traced_map_and_padding` (the PSF map out to where the display's image ends,
        and the padding of the film grid), then per band :meth:`_band_operator` (the eigen-PSF operator,
        from :func:`_node_kernels`) and the source tables (:func:`_source_heights`, :func:`_pj_at`: display height and
        ``P/J`` of each padded film pixel).
        """
        key = panel.key
        if key == self._panel_key:
            return
        t0 = time.perf_counter()
        s, film, lam = self.settings, self.grid, self.wavelengths_nm
        ss = s.supersample
        core_half, tail_factor = s.core_half_px * ss, s.tail_factor * ss
        m, half, pad = self._traced_map_and_padding(panel)
        self.psf_map: PSFMap = m
        t_map = time.perf_counter() - t0
        tail_factor, tier_half = tail_tiers(half, tail_factor, s.tail_max_half)
        self.half_px, self.pad_px = half, pad
        self.shape_padded = (film.height_px + 2 * pad, film.width_px + 2 * pad)
        self.center_padded = ((self.shape_padded[1] - 1) / 2, (self.shape_padded[0] - 1) / 2)
        self.operators, self.captured_energy = self._operators(m, half, core_half, tail_factor, tier_half)
        self._src_tables = [_source_table(m, b) for b in range(lam.size)]
        self._panel_key = key
        self.info.update({"psf_map_s": t_map, "prepare_s": time.perf_counter() - t0, "half_px": half,
                          "pad_px": pad, "tail_factor": tail_factor[-1],
                          "tail_tiers": {"factors": list(tail_factor), "half_px": list(tier_half)}, "ranks": [op.rank for op in self.operators],
                          "core_tail_ranks": [(op.core.rank, op.tail.rank if op.tail is not None else 0)
                                              for op in self.operators],
                          "rank_residuals": [op.rel_residual for op in self.operators],
                          "tail_levels": [op.info["tail_levels"] for op in self.operators],
                          "n_nodes": [op.n_nodes for op in self.operators],
                          "field_heights_mm": m.field_heights_mm.tolist(),
                          "captured_energy_min": float(self.captured_energy.min()),
                          "rays_traced": m.info["rays_traced"],
                          "psf_cache": {"dir": self.settings.cache_dir, "hits": self.cache_hits,
                                        "misses": self.cache_misses},
                          "operator_cache": self._operator_cache})

    def _film_extent(self, panel: PanelGeometry) -> tuple[float, float, float]:
        """Film radius (mm) of the display's corner, and the half-extents (px) of its image along x and y.

        Barrel or pincushion: the image's extent is bound by both the edge's and the corner's image.
        """
        p = self.grid.pitch_mm
        hx, hy = panel.nominal_half_extent_mm(**self._pose_kw())
        hc = math.hypot(hx, hy)
        h_pilot_max = float(self._pilot.field_heights_mm[-1])
        g_max_mm = self._g(min(hc, h_pilot_max))
        ext_x_px = max(self._g(min(hx, h_pilot_max)), g_max_mm * hx / hc) / p
        ext_y_px = max(self._g(min(hy, h_pilot_max)), g_max_mm * hy / hc) / p
        return g_max_mm, ext_x_px, ext_y_px

    def _traced_map_and_padding(self, panel: PanelGeometry) -> tuple[PSFMap, int, int]:
        """The band PSF map out to the display image's film radius, the kernel half-width and the padding (px).

        The film grid is padded (by up to the kernel half-width) only where the display's image reaches
        beyond the film; then the map is traced again out to the padded film's corner.
        """
        film = self.grid
        p = film.pitch_mm
        g_max, ext_x, ext_y = self._film_extent(panel)
        r_film = film.corner_radius_px * p
        m = self._trace_map(min(g_max, r_film))
        half = self._support_half_px(m)
        pad = int(min(half, max(0, math.ceil(ext_x - film.width_px / 2), math.ceil(ext_y - film.height_px / 2))))
        if pad > 0 and g_max > r_film:
            # the display's image reaches beyond the film: sources in the padding need PSFs too
            r_pad = math.hypot(film.width_px / 2 + pad, film.height_px / 2 + pad) * p
            m = self._trace_map(min(g_max, r_pad))
            half = self._support_half_px(m)
            pad = min(pad, half)
        return m, half, pad

    def _trace_map(self, r_max_mm: float) -> PSFMap:
        """PSF map of ``n_rings`` fields whose reference points lie on the film at ``r_max_mm (i / (n_rings - 1))``
        to the power ``ring_power`` (equally spaced by default)."""
        s = self.settings
        radii = r_max_mm * np.linspace(0.0, 1.0, s.n_rings) ** s.ring_power
        heights = self._pilot.display_height_mm(0, radii[1:])
        sub = self.sub_wavelengths_nm.shape[1]
        wave = {} if s.psf_model == "geometric" else {
            "psf_model": "wave", "wave_options": {"pixel_pitch_um": self.grid.pixel_pitch_um,
                                                  "window_um": s.wave_window_um, "n_side": s.wave_n_side}}
        m = self._map(field_heights_mm=heights, wavelengths_nm=self.sub_wavelengths_nm.ravel(),
                      rays_per_psf=max(16, s.rays_per_psf // sub), **wave)
        return m.merge_wavelengths(sub)

    def _support_half_px(self, m: PSFMap) -> int:
        """Kernel half-width (px of the internal grid) holding ``support_energy`` of every PSF, capped."""
        s, film = self.settings, self.grid
        half = int(m.support_half_px(pixel_pitch_um=film.pixel_pitch_um, energy=s.support_energy).max())
        cap = s.max_half_px if s.max_half_px is not None else int(math.ceil(2 * film.corner_radius_px))
        return min(half, int(cap))

    def _operators(self, m: PSFMap, half: int, core_half: int, tail_factor, tier_half) -> tuple[list, np.ndarray]:
        """The per-band operators (:meth:`_band_operator`) and their captured energies ``(B, F)``.

        With a cache folder (``settings.cache_dir``) they are stored in ``operators/<key>.npz`` beside the PSF maps,
        under a hash of the map's key, every setting they depend on, the film grid, support and padding, and the
        source of the modules that build them (:func:`simcapture.psf.cache.operator_key`); a hit loads them.
        """
        from simcapture.psf import cache

        nb = self.wavelengths_nm.size
        path = None
        if self.settings.cache_dir is not None and self._map_key is not None:
            settings = {k: v for k, v in asdict(self.settings).items() if k not in ("memory_gb", "cache_dir")}
            key = cache.operator_key(self._map_key, settings=settings, grid=asdict(self.grid), half_px=half,
                                     pad_px=self.pad_px, shape=self.shape_padded, center=self.center_padded,
                                     core_half_px=core_half, tail_factor=list(tail_factor), tier_half_px=list(tier_half),
                                     n_bands=nb, exact_tail_bytes=self._exact_tail_bytes())
            path = Path(self.settings.cache_dir) / "operators" / f"{key}.npz"
            if path.exists():
                try:
                    ops, extra, _ = cache.load_operators(path)
                    if len(ops) == nb:
                        self._operator_cache = {"path": str(path), "hit": True}
                        return ops, extra["captured_energy"]
                except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile):
                    pass                                  # unreadable (e.g. truncated): built again and replaced
        ops, captured = [], np.zeros((nb, m.n_fields))
        for b in range(nb):
            op, captured[b] = self._band_operator(m, b, half, core_half, tail_factor, tier_half)
            ops.append(op)
        self._operator_cache = {"path": None if path is None else str(path), "hit": False}
        if path is not None:
            cache.save_operators(path, ops, {"captured_energy": captured}, {"map_key": self._map_key})
        return ops, captured

    def _exact_tail_bytes(self) -> int:
        """Bytes per band for tail tiers applied node by node: ``tail_exact_mb``, within
        :data:`TAIL_EXACT_SHARE` of the memory budget over all bands (so the operators depend on the budget)."""
        budget = (self.settings.memory_gb or default_memory_gb()) * 1e9
        return int(min(self.settings.tail_exact_mb * 1e6, TAIL_EXACT_SHARE * budget / self.wavelengths_nm.size))

    def _band_operator(self, m: PSFMap, b: int, half: int, core_half: int, tail_factor,
                       tier_half=()) -> tuple[SplitSVPSF, list[float]]:
        """The warmed eigen-PSF operator of band ``b`` and the energy its kernels capture per traced field."""
        s, film = self.settings, self.grid
        t1 = time.perf_counter()
        ring_px = np.concatenate([[0.0], m.image_heights_mm[b, 1:] / film.pitch_mm])
        if np.any(np.diff(ring_px) <= 0):
            raise PSFMapError(f"traced image heights of band {b} are not increasing: {ring_px.tolist()}")
        arc = s.arc_spacing_px or float(np.mean(np.diff(ring_px)))
        nodes = polar_nodes(ring_px, arc)
        core, tail = _node_kernels(m, b, nodes, pixel_pitch_um=film.pixel_pitch_um, half_px=half,
                                   core_half_px=core_half, tail_factor=tail_factor, tier_half_px=tier_half)
        tails = [] if tail is None else tail if isinstance(tail, list) else [tail]
        captured = []
        for f in range(m.n_fields):
            j = nodes.first_node(f)
            captured.append(float(core[j].sum() + sum(t[j].sum() for t in tails)))
        factor = tail_factor if len(tails) > 1 else tail_factor[0]
        op = split_operator(core, tail, nodes, self.shape_padded, self.center_padded, factor=factor,
                            rel_tol=s.rank_tol, max_rank=s.max_rank, tail_max_rank=s.tail_max_rank,
                            exact_tail_bytes=self._exact_tail_bytes() if len(tails) > 1 else 0)
        levels, t = [], op.tail
        while t is not None:                                   # the tiers, nearest first
            lvl = t.core if isinstance(t, SplitSVPSF) else t
            levels.append({"rank": lvl.rank, "node_exact": lvl.node_exact, "residual": lvl.rel_residual})
            t = t.tail if isinstance(t, SplitSVPSF) else None
        op.info.update(n_nodes=nodes.n_nodes, build_s=time.perf_counter() - t1, tail_levels=levels,
                       core_rank=op.core.rank, tail_rank=op.tail.rank if op.tail is not None else 0)
        return op, captured

    # ------------------------------------------------------------------------------------------
    def _region_coords(self, band: int, r0: int, r1: int, c0: int, c1: int, corners: bool = False,
                       heights: bool = False):
        """Nominal display-plane point ``(X, Y)`` (mm, lens frame) of the padded-grid pixels ``[r0, r1) x [c0, c1)``
        (the inverse distortion along the pixel's azimuth, the read-out being upright) and ``P/J`` [sr] there
        (``heights``: the display height (mm) instead, for :func:`_pj_at`).
        ``corners``: at the ``(r1 - r0 + 1, c1 - c0 + 1)`` pixel corners instead of the centres."""
        cx, cy = self.center_padded
        e = 1 if corners else 0
        x = (np.arange(c0, c1 + e, dtype=np.float64) - 0.5 * e - cx)[None, :]
        y = (cy - (np.arange(r0, r1 + e, dtype=np.float64) - 0.5 * e))[:, None]
        rad_px = np.hypot(x, y)
        h_src = _source_heights(self._src_tables[band], rad_px, self.grid.pitch_mm)
        scale = np.divide(h_src, rad_px, out=np.zeros_like(rad_px), where=rad_px > 0)
        return scale * x, scale * y, (h_src if heights else _pj_at(self._src_tables[band], h_src))

    def _panel_coords(self, band: int, panel: PanelGeometry, region=None):
        """Panel-local ``(x_mm, y_mm)`` of every padded film pixel's inverse-distorted point, whether it lies on
        the image area (pixels are squares of the panel: inside means ``|x| <= width/2``), and ``P/J``.

        ``region``: ``(r0, r1, c0, c1)`` of the padded grid (default: all of it).
        """
        r0, r1, c0, c1 = region if region is not None else (0, self.shape_padded[0], 0, self.shape_padded[1])
        X, Y, factor = self._region_coords(band, r0, r1, c0, c1)
        x_mm, y_mm = panel.local_mm(X, Y, **self._pose_kw())
        inside = (np.abs(x_mm) <= panel.width_mm / 2) & (np.abs(y_mm) <= panel.height_mm / 2)
        return x_mm, y_mm, inside, factor

    def _display_radiance(self, radiance: np.ndarray, panel: PanelGeometry) -> np.ndarray:
        """One band's display radiance, checked, anti-aliased where display pixels are finer than film pixels
        (``source_filter="point"``; the box filter integrates the texels exactly instead)."""
        rad = np.asarray(radiance)
        if rad.dtype != np.float32 or self.settings.source_filter != "box":   # the box filter reads float32 as is
            rad = np.asarray(rad, dtype=np.float64)
        if rad.ndim != 2:
            raise ValueError(f"radiance: expected one band (h, w), got shape {rad.shape}")
        if not np.all(np.isfinite(rad)) or rad.min() < 0:
            raise ValueError("radiance must be finite and non-negative (W·sr⁻¹·m⁻²·nm⁻¹)")
        if self.settings.antialias and self.settings.source_filter == "point":
            hd, wd = rad.shape
            foot_px = min(panel.width_mm / wd, panel.height_mm / hd) * self.axial_magnification / self.grid.pitch_mm
            if foot_px < 1.0:
                rad = ndimage.gaussian_filter(rad, sigma=max(0.0, (1.0 / foot_px - 1.0) / 2.0), mode="nearest")
        return rad

    def _source_region(self, band: int, rad: np.ndarray, panel: PanelGeometry, background_radiance: float,
                       region, memo: dict | None = None) -> np.ndarray:
        """Step 2 on the padded-grid rectangle ``region``: the (prepared) display radiance ``rad`` sampled at the
        inverse-distorted points, times ``P/J`` (W·m⁻²·nm⁻¹); ``source_filter="box"``: the texels' exact mean over
        each cell's preimage (:mod:`simcapture.psf.pixel_source`) instead of the point sample (``memo``: see
        :meth:`_box_source_region`)."""
        if self.settings.source_filter == "box":
            return self._box_source_region(band, rad, panel, background_radiance, region, memo)
        hd, wd = rad.shape
        x_mm, y_mm, inside, factor = self._panel_coords(band, panel, region)
        col = np.nan_to_num(x_mm / (panel.width_mm / wd) + (wd - 1) / 2)
        row = np.nan_to_num((hd - 1) / 2 - y_mm / (panel.height_mm / hd))
        val = ndimage.map_coordinates(rad, [np.clip(row, 0, hd - 1), np.clip(col, 0, wd - 1)], order=1, mode="nearest")
        val = np.where(inside, val, background_radiance)
        return val * factor

    def _box_geometry(self, band: int, panel: PanelGeometry, region, tex_shape: tuple[int, int]) -> dict:
        """The part of :meth:`_box_source_region` that the radiance does not enter: the cells' boxes on the texel
        grid (``ok``: the lines of sight of all four corners meet the panel), their texel taps
        (:func:`~simcapture.psf.pixel_source.box_taps`; ``None``: boxes too large for taps, the summed-area table
        is used) and the corners' display heights (for ``P/J``)."""
        from simcapture.psf.pixel_source import box_taps, cell_boxes

        r0, r1, c0, c1 = region
        X, Y, h_src = self._region_coords(band, r0, r1, c0, c1, corners=True, heights=True)
        x_mm, y_mm = panel.local_mm(X, Y, **self._pose_kw())
        u = x_mm / (panel.width_mm / tex_shape[1]) + tex_shape[1] / 2
        v = tex_shape[0] / 2 - y_mm / (panel.height_mm / tex_shape[0])
        ok = np.isfinite(u) & np.isfinite(v)
        ok = ok[:-1, :-1] & ok[1:, :-1] & ok[:-1, 1:] & ok[1:, 1:]      # lines of sight of all four corners meet it
        boxes = cell_boxes(np.nan_to_num(u), np.nan_to_num(v))
        ok &= (boxes[1] > boxes[0]) & (boxes[3] > boxes[2])
        every = bool(ok.all())
        sel = [x.ravel() if every else x[ok] for x in boxes]
        taps = box_taps(*sel, tex_shape)
        return {"ok": ok, "every": every, "boxes": None if taps is not None else sel, "taps": taps,
                "inside": None if taps is None else taps[1].sum(axis=0), "heights": h_src}

    def _box_source_region(self, band: int, rad, panel: PanelGeometry, background_radiance: float,
                           region, memo: dict | None = None) -> np.ndarray:
        """:meth:`_source_region` with the box filter: each cell's value is the mean of the display's texels
        (radiance constant per texel, as the traced ``nearest`` texture) over the box standing in for the cell's
        preimage (:func:`~simcapture.psf.pixel_source.cell_boxes`), the background where the box leaves the image
        area (the partial cover of edge cells is exact), times ``P/J`` (the mean of its corners' values: smooth,
        within the curvature across one cell of the centre's). The mean is the texels' overlap with the box
        (:func:`~simcapture.psf.pixel_source.box_taps`), or from the summed-area table for boxes of many texels.

        ``memo``: a dict shared by the bands of a tile (:meth:`render_bands`): the geometry (:meth:`_box_geometry`)
        is kept for the last region and reused by every band with the same distortion table (the image point of a
        capture is the same for all bands). ``rad``: the band's radiance ``(h, w)`` (checked by
        :meth:`_display_radiance`); ``memo["sat"]`` keeps each band's summed-area table where one is needed."""
        from simcapture.psf.pixel_source import box_means, tap_means

        region = region if region is not None else (0, self.shape_padded[0], 0, self.shape_padded[1])
        tab = self._src_tables[band]
        memo = {} if memo is None else memo
        if "classes" not in memo:       # bands of one distortion table (film radius and display height) share it
            t = self._src_tables
            memo["classes"] = [next(a for a in range(b + 1) if np.array_equal(t[a][0], t[b][0])
                                    and np.array_equal(t[a][1], t[b][1])) for b in range(len(t))]
        key = (tuple(region), np.shape(rad), memo["classes"][band])
        geo = memo.get("geometry")
        if geo is None or geo[0] != key:
            geo = (key, self._box_geometry(band, panel, region, np.shape(rad)))
            memo["geometry"] = geo
        g = geo[1]
        bg = float(background_radiance)
        if g["taps"] is not None:
            flat, share = g["taps"]
            mean = tap_means(rad, flat, share) + bg * (1.0 - g["inside"])   # the uncovered share: background
        else:
            sat = memo.setdefault("sat", {})
            if band not in sat:
                sat[band] = _TexelIntegral(rad, bg)
            mean = bg + box_means(sat[band].S, *g["boxes"])
        if g["every"]:
            val = mean.reshape(g["ok"].shape)
        else:
            val = np.full(g["ok"].shape, bg)
            val[g["ok"]] = mean
        pj = _pj_at(tab, g["heights"])
        return val * ((pj[:-1, :-1] + pj[1:, :-1] + pj[:-1, 1:] + pj[1:, 1:]) / 4)

    def source(self, band: int, radiance: np.ndarray, panel: PanelGeometry, *,
               background_radiance: float = 0.0) -> np.ndarray:
        """Step 2: the display radiance mapped onto the whole padded film grid, times ``P/J`` (W·m⁻²·nm⁻¹)."""
        self.prepare(panel)
        rad = self._display_radiance(radiance, panel)
        return self._source_region(band, rad, panel, background_radiance, None)

    def footprint(self, panel: PanelGeometry, band: int = 0) -> np.ndarray:
        """Fraction ``(H, W)`` of each film pixel whose inverse-distorted point lies on the image area."""
        self.prepare(panel)
        H, W, ss, pad = self.film.height_px, self.film.width_px, self.settings.supersample, self.pad_px
        out = np.zeros((H, W))
        step = max(1, 2**22 // (W * ss * ss))               # film rows per strip (~4 M sub-pixels)
        for q0 in range(0, H, step):
            q1 = min(H, q0 + step)
            inside = self._panel_coords(band, panel, (pad + q0 * ss, pad + q1 * ss, pad, pad + W * ss))[2]
            out[q0:q1] = inside.reshape(q1 - q0, ss, W, ss).mean(axis=(1, 3))
        return out

    def plan_tiles(self, n_bands: int | None = None, out_itemsize: int = 8, band_source_bytes: int = 0,
                   threads: int = 1) -> dict:
        """The streamed convolution's tile size and band group for the memory budget, and the memory it plans for
        (bytes).

        Fixed: the process's resident memory now, the output planes ``(B, H, W)`` and, per band of a group (the
        bands :meth:`render_bands` runs tile-major, :func:`~simcapture.psf.svconv.split_apply_tiles_bands`), the
        tail's coarse plane and ``band_source_bytes`` (what the source holds per band,
        :meth:`_band_source_bytes`); per tile: the
        core's cached eigen-PSF transforms (per band of the group when its tiles need them) and FFT buffers
        (:meth:`~simcapture.psf.svconv.LowRankSVPSF.tile_bytes`; the node-kernel transforms' cache is shared by the
        group), once more per further thread (``threads`` tiles at once). Of the tiles (64-1024 px, powers of two)
        whose working memory fits :data:`PLAN_MARGIN` of what the
        budget leaves, the one of least estimated work
        (:meth:`~simcapture.psf.svconv.LowRankSVPSF.tile_cost`: a large tile touches more nodes, one FFT each; a
        small one pays the halo) is taken (ties: the larger), in the largest group (all bands, else fewer) that fits.
        """
        budget = (self.settings.memory_gb or default_memory_gb()) * 1e9
        nb = len(self.operators) if n_bands is None else int(n_bands)
        H, W = self.film.height_px, self.film.width_px
        out_b = nb * H * W * out_itemsize
        core = max(self.operators, key=lambda op: op.core.rank).core
        # the core's tiles and the tail (after them, on the coarse grid) do not run at once: the plan holds the
        # group's coarse planes throughout and the larger of a core tile and the tail phase (SplitSVPSF.tile_bytes)
        plane_b = tail_b = 0
        for op in self.operators:
            if op.tail is not None:
                plane_b = max(plane_b, op.coarse_plane_bytes)
                tail_b = max(tail_b, op.tail_phase_bytes)
        band_b = plane_b + int(band_source_bytes)

        def work(t, g):
            fh, fw = core.fft_shape(t)
            eigen = core.rank * 16 * fh * (fw // 2 + 1)
            rings = getattr(getattr(core.weights, "nodes", None), "ring_radii_px", None)
            by_node = core.node_kernels is not None and rings is not None and rings.size > 1 and (
                (fh / float(np.mean(np.diff(rings))) + 2.0) * (fw / float(np.mean(np.diff(rings))) + 2.0) < core.rank)
            per_thread = 300 * fh * fw                      # LowRankSVPSF.tile_bytes' buffers, for each further thread
            return max(core.tile_bytes(t) + (0 if by_node else (g - 1) * eigen) + (threads - 1) * per_thread, tail_b)

        rss = current_rss_bytes()
        tile = None
        for g in range(nb, 0, -1):
            fixed = rss + out_b + g * band_b
            left = budget - fixed
            fits = [t for t in (1024, 512, 256, 128, 64) if work(t, g) <= PLAN_MARGIN * left]
            if fits:
                tile = min(fits, key=core.tile_cost)
                break
        if tile is None:
            raise ValueError(f"memory_gb = {budget / 1e9:.2f} GB is too small for this capture: the process holds "
                             f"{rss / 1e9:.2f} GB, the output planes need {out_b / 1e9:.2f} GB, "
                             f"the smallest tile {core.tile_bytes(64) / 1e9:.2f} GB and the tail "
                             f"{tail_b / 1e9:.2f} GB (each within {PLAN_MARGIN:.0%} of what is left); raise memory_gb")
        return {"tile_px": tile, "band_group": g, "threads": int(threads), "budget_bytes": budget, "fixed_bytes": fixed,
                "output_bytes": out_b,
                "tile_bytes": work(tile, g)}

    def _band_source_bytes(self, texture_shape: tuple[int, int], panel: PanelGeometry) -> int:
        """What the source holds per band while its group runs (:meth:`plan_tiles`): a float64 copy of the radiance
        (``source_filter="point"``), or the summed-area table of a display whose texels are under a third of a cell
        (the box filter's boxes then span too many texels for taps); nothing else (the caller's radiance is read)."""
        hd, wd = (int(v) for v in texture_shape)
        if self.settings.source_filter == "point":
            return hd * wd * 8
        foot_px = min(panel.width_mm / wd, panel.height_mm / hd) * self.axial_magnification / self.grid.pitch_mm
        return (hd + 1) * (wd + 1) * 8 if foot_px < 1.0 / 3.0 else 0

    def render_bands(self, radiance_bands, panel: PanelGeometry, *, background_radiance=0.0,
                     workers: int | None = -1, dtype=np.float64,
                     region: tuple[int, int, int, int] | None = None, fft_dtype=None) -> tuple[np.ndarray, dict]:
        """Film irradiance ``(B, H, W)`` W·m⁻²·nm⁻¹ from display radiance ``(B, h, w)`` W·sr⁻¹·m⁻²·nm⁻¹.

        ``background_radiance``: scalar or (B,) radiance outside the image area (panel black level).
        Returns the irradiance (``dtype``; float32 halves the output planes, the only memory that grows
        with the image) and an info dict (timings, negative-energy fraction, tile size, memory plan).
        ``workers``: threads (-1: all cores, at most 4, as the traced path's LLVM back end uses them): that many tiles
        run at once (:func:`~simcapture.psf.svconv.apply_tiles_bands`), the tail's FFTs on that many threads.
        Bands and tiles are streamed, tile-major over a group of bands (all of them when the memory plan
        allows, :meth:`plan_tiles`): each output tile's node weights and source geometry are computed once for
        the group, then per band its source, core convolution and box average on the tile alone, its source
        summed into the band's coarse tail plane; then per band the rest of the coarse source (strip by strip)
        and the tail.
        ``region``: ``(row0, row1, col0, col1)`` film pixels: only that window of the film is convolved and
        returned, ``(B, row1 - row0, col1 - col0)``, with the whole film's support, padding and tail (the
        source outside the window still feeds it): the same numbers as that window of the full render.
        ``fft_dtype``: the FFTs' precision (core and tail); ``None``: float32 (~1.7x faster at 6000x4000, ~1.2x at
        180x120; measured against float64 FFTs: rel. RMS 4e-8 on the core at 6000x4000, 2.2e-7 on the whole image at
        180x120, four orders below the fast path's ~0.85 % total error); ``np.float64`` for exactness checks.
        """
        self.prepare(panel)                                   # one-off (PSF map, operators): not in render_s
        t0 = time.perf_counter()
        bands = radiance_bands if isinstance(radiance_bands, (list, tuple)) else np.asarray(radiance_bands)
        nb = len(self.operators)
        shape_ok = len(bands) == nb and all(np.ndim(x) == 2 for x in bands)
        if not shape_ok:
            raise ValueError(f"radiance_bands: expected shape ({nb}, h, w), got {np.shape(bands)}")
        bg = np.broadcast_to(np.asarray(background_radiance, dtype=np.float64), (nb,))
        H, W = self.film.height_px, self.film.width_px
        ss = self.settings.supersample
        q_0, q_1, p_0, p_1 = (0, H, 0, W) if region is None else (int(v) for v in region)
        if not (0 <= q_0 < q_1 <= H and 0 <= p_0 < p_1 <= W):
            raise ValueError(f"region: expected (row0, row1, col0, col1) inside the {W}x{H} film with row0 < row1 "
                             f"and col0 < col1, got {region}")
        out = np.zeros((nb, q_1 - q_0, p_1 - p_0), dtype=dtype)
        fft_dtype = np.float32 if fft_dtype is None else fft_dtype
        rads: list = [None] * nb                            # each band's prepared radiance while its group runs
        threads = 1 if workers is None else min(4, os.cpu_count() or 1) if workers == -1 else max(1, int(workers))
        # a band given lazily (an object with __array__, e.g. the session's band textures) is made when its group
        # starts: the plan counts it per band of a group; an array is already resident (in the process's RSS)
        def lazy_bytes(x) -> int:
            return 0 if isinstance(x, np.ndarray) else int(np.prod(np.shape(x))) * np.dtype(
                getattr(x, "dtype", np.float64)).itemsize

        per_band = max(self._band_source_bytes(np.shape(x), panel) + lazy_bytes(x) for x in bands)
        plan = self.plan_tiles(nb, out.itemsize, per_band, threads)
        neg = 0.0
        tot = 0.0
        pad = self.pad_px
        rows, cols = (pad + q_0 * ss, pad + q_1 * ss), (pad + p_0 * ss, pad + p_1 * ss)
        tile = plan["tile_px"] // ss * ss                    # whole film pixels per tile
        release = plan["tile_bytes"] * nb > 0.25 * plan["budget_bytes"]
        threads = plan["threads"]
        # groups of consecutive bands whose cores share the node layout run tile-major (each tile's node weights
        # and source geometry once for the group); at most the plan's band group
        groups: list[list[int]] = []
        for b in range(nb):
            g = groups[-1] if groups else None
            if g and len(g) < plan["band_group"] and self.operators[g[0]].core.same_layout(self.operators[b].core):
                g.append(b)
            else:
                groups.append([b])
        n_tiles = n_node_tiles = 0
        strip = ss * -(-256 // ss)
        for g in groups:
            ops = [self.operators[b] for b in g]
            for op in ops:
                op.core.tile_px = tile
                op.core.OTF_CACHE_BYTES = max(op.core.OTF_CACHE_BYTES, op.core.tile_bytes(tile))
                # the group shares the node-kernel transforms' cache budget (LowRankSVPSF.tile_bytes holds one)
                op.core.NODE_OTF_CACHE_BYTES = type(op.core).NODE_OTF_CACHE_BYTES // len(g)
            for b in g:
                rads[b] = self._display_radiance(bands[b], panel)
            # per thread: the source geometry of its last tile, for the group's bands (summed-area tables shared)
            local, sat = threading.local(), {}

            def sources_at(j, r0, r1, c0, c1, g=g, local=local, sat=sat):
                b = g[j]
                memo = local.__dict__
                memo.setdefault("sat", sat)
                return self._source_region(b, rads[b], panel, float(bg[b]), (r0, r1, c0, c1), memo=memo)

            for j, part, r0, r1, c0, c1, img in split_apply_tiles_bands(ops, sources_at, rows, cols, workers=workers,
                                                                        strip_rows=strip, fft_dtype=fft_dtype,
                                                                        tail_fft_dtype=fft_dtype, release_tails=release,
                                                                        threads=threads):
                b, op = g[j], ops[j]
                h, w = (r1 - r0) // ss, (c1 - c0) // ss
                if ss > 1:
                    img = img.reshape(h, ss, w, ss).mean(axis=(1, 3))     # sub-pixels -> film pixel (box)
                q0, p0 = (r0 - pad) // ss - q_0, (c0 - pad) // ss - p_0
                view = out[b, q0:q0 + h, p0:p0 + w]
                if part == "core" and op.tail is not None:
                    view[...] = img                                    # the tail is added in strips below
                    continue
                if part == "tail":
                    img = view + img
                neg += float(-img[img < 0].sum())
                tot += float(np.abs(img).sum())
                view[...] = np.maximum(img, 0.0)
            for b, op in zip(g, ops):
                n_tiles += op.core.stats["tiles"]
                n_node_tiles += op.core.stats["node_tiles"]
                if release:
                    op.release()                                   # the next group's transforms take their place
                rads[b] = None
        return out, {"render_s": time.perf_counter() - t0,
                     "negative_energy_fraction": neg / tot if tot > 0 else 0.0,
                     "tile_px": int(tile), "band_group": plan["band_group"], "memory_plan": plan,
                     "node_tile_fraction": n_node_tiles / max(1, n_tiles)}


class _TexelIntegral:
    """One band's display radiance ``(h, w)`` as the integral image of its excess over the background radiance
    (:func:`~simcapture.psf.pixel_source.integral_image`), for the box-filtered source."""

    def __init__(self, rad: np.ndarray, background_radiance: float):
        from simcapture.psf.pixel_source import integral_image

        self.shape = np.shape(rad)
        self.S = integral_image(np.asarray(rad, dtype=np.float64) - float(background_radiance))


def tail_tiers(half_px: int, tail_factor: int, tail_max_half: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Binning factors of the tail's grids and the outer radii (px) of all tiers but the last.

    One tail grid, binned ``max(tail_factor, ceil(half_px / tail_max_half))`` (coarse kernels at most ~2 x
    ``tail_max_half`` + 1 wide: memory, set-up time), while that is at most ``3 tail_factor``. A wider support
    (a 6000x4000 film: ~7200 px, from the faint far light the 99.9 % support holds) would bin the bright
    near tail as coarsely (91 px: measured -45..+38 % on the tail at the film centre against the exact sum,
    ``benchmarks/fast_tail_probe.py``); the tail is then tiered: grids binned ``tail_factor * 3**i``, tier
    ``i`` reaching ``tail_factor * 3**i * tail_max_half`` px, the last one the whole support.
    """
    f0 = int(tail_factor)
    single = max(f0, int(math.ceil(half_px / tail_max_half)))
    if single <= 3 * f0 or f0 <= 1:
        return (single,), ()
    factors = [f0]
    while factors[-1] * tail_max_half < half_px:
        factors.append(3 * factors[-1])
    return tuple(factors), tuple(f * tail_max_half for f in factors[:-1])


def _node_kernels(m: PSFMap, b: int, nodes, *, pixel_pitch_um: float, half_px: int, core_half_px: int,
                  tail_factor, tier_half_px=()) -> tuple[np.ndarray, np.ndarray | list | None]:
    """Band ``b``'s PSF at every polar node (its ring's PSF turned to its azimuth): ``(core, tail)`` stacks.

    Split into a full-resolution core and a tail on the ``tail_factor``-binned grid when the support is
    wider than the core; otherwise one ``(2 half_px + 1)²`` kernel per node and ``tail = None``.
    Tiered (:func:`tail_tiers`: ``tail_factor`` a sequence, ``tier_half_px`` the tiers' outer radii): ``tail`` is
    the list of the tiers' stacks.
    """
    factors = [int(tail_factor)] if np.ndim(tail_factor) == 0 else [int(v) for v in tail_factor]
    split = factors[0] > 1 and half_px > core_half_px + factors[0]
    if split:
        parts = [m.split_kernels(b, int(i), pixel_pitch_um=pixel_pitch_um, core_half_px=core_half_px,
                                 half_px=half_px, factor=factors, angle_rad=float(a), tier_half_px=tier_half_px)
                 for i, a in zip(nodes.ring_of_node, nodes.angle_of_node)]
        core = np.stack([q[0] for q in parts])
        tails = [np.stack([q[k] for q in parts]) for k in range(1, len(factors) + 1)]
        return core, (tails[0] if len(tails) == 1 else tails)
    core = np.stack([m.kernel(b, int(i), pixel_pitch_um=pixel_pitch_um, half_px=half_px,
                              angle_rad=float(a)) for i, a in zip(nodes.ring_of_node, nodes.angle_of_node)])
    return core, None


#: heights of the inverse-distortion and ``P/J`` tables (linear interpolation of the smooth splines: measured
#: <= 1.1e-7 relative on the film irradiance of the 3 mm lens at 120x80)
_TABLE_SIZE = 8193


def _source_table(m: PSFMap, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Band ``b``'s film radius (mm), display height (mm) and ``P/J`` [sr] tabulated on :data:`_TABLE_SIZE`
    heights up to the outermost traced field, for :func:`_source_heights` and :func:`_pj_at`."""
    tab_h = np.linspace(0.0, float(m.field_heights_mm[-1]), _TABLE_SIZE)
    return m.film_radius_mm(b, tab_h), tab_h, m.irradiance_per_radiance_sr(b, tab_h)


def _source_heights(table, rad_px: np.ndarray, pitch_mm: float) -> np.ndarray:
    """Display height (mm) of each padded film pixel at radius ``rad_px``.

    From :func:`_source_table`: the inverse distortion interpolated, extended linearly beyond the
    outermost traced field.
    """
    tab_g, tab_h, _ = table
    r_mm = rad_px * pitch_mm
    slope = (tab_h[-1] - tab_h[-2]) / (tab_g[-1] - tab_g[-2])
    return np.where(r_mm > tab_g[-1], tab_h[-1] + (r_mm - tab_g[-1]) * slope, np.interp(r_mm, tab_g, tab_h))


def _pj_at(table, h_src: np.ndarray) -> np.ndarray:
    """``P/J`` [sr] at display heights ``h_src`` (mm) from :func:`_source_table` (held beyond the last field)."""
    return np.interp(h_src, table[1], table[2])


def render_bands(lens, *, sensor_z_mm: float, object_distance_mm: float, film: FilmGrid, panel: PanelGeometry,
                 radiance_bands, wavelengths_nm, settings: FastSettings | None = None,
                 background_radiance=0.0) -> tuple[np.ndarray, dict]:
    """One-shot fast image formation (builds a :class:`FastRenderer`; reuse one for many images)."""
    fr = FastRenderer(lens, sensor_z_mm=sensor_z_mm, object_distance_mm=object_distance_mm, film=film,
                      wavelengths_nm=wavelengths_nm, settings=settings, panel=panel)
    img, info = fr.render_bands(radiance_bands, panel, background_radiance=background_radiance)
    return img, {**fr.info, **info}
