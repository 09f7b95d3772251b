"""The capture: band loop, sensor, ISP, aligned ground truth and the output files.

:class:`CaptureSession` loads a scene once (:mod:`simcapture.render.scene`) and renders any number of
captures (:meth:`CaptureSession.capture`), as the dataset job does across samples.

Outline of one capture
----------------------
1. Display: decode the image, place it on the panel grid (:mod:`simcapture.display`), linear drive
   ``lin (H, W, 3)``; band radiance ``L_b = black_b + lin · P_b`` (W·sr⁻¹·m⁻²·nm⁻¹), for the kept
   bands only (:func:`simcapture.spectral.select_bands`, threshold 1e-3 of the strongest band in
   every camera channel, on the display white × camera QE).
2. For each kept band: the lens IOR and ``L_b`` are written into the loaded scene (no reload; the
   ``lensfollow`` integrator's IOR is opaque, so only band 1 compiles); ``batches`` independent batches
   of ``spp / batches`` samples trace every film pixel. Result: band-averaged film irradiance
   ``E_b (H, W)`` W·m⁻²·nm⁻¹ and its Monte-Carlo standard error (spread of the batch means / √K).

   **Estimator (dispersion=continuous, the default).** The band irradiance is
   ``E_b(x) = (1/Δλ) ∫_b dλ ∫ T(x, ω; λ) L(y(x, ω; λ), λ) dω`` (T: the lens transport at λ, PMMA
   dispersion of :mod:`simcapture.optics.materials` relative to air). Each sample draws its wavelength
   from the density ``p(λ) = S(λ) / ∫_b S`` with ``S`` the display white's spectral radiance in the band
   (:func:`simcapture.spectral.band_inverse_cdf`; stratified over the samples of a pixel) and refracts at
   ``n(λ)``. With the texel radiance written as ``L(y, λ) = L_b(y) S(λ) / S̄_b`` the sample weight
   ``L(y, λ) / (p(λ) Δλ)`` is ``L_b(y)``: the uploaded band texture. That is exact (unbiased) for every
   grey texel and for the black level, and the camera QE is then photon-weighted by the same ``S``
   (:func:`simcapture.camera.display_band_qe`), so grey texels are exact through the sensor too. A
   saturated texel whose in-band spectrum differs in shape from the white's is weighted by the white's
   shape inside its band: the error is the product of that shape difference and the in-band change of
   ``T`` (second order; both vanish as the band narrows). ``dispersion=band``: ``n(λ_b)`` at the band
   centre for every sample (the in-band dispersion is the bias this mode keeps; for comparison).
3. Sensor (:func:`simcapture.camera.compute_raw`, EMVA 1288 stages, seeded): raw DN, RGGB, with the
   band QE photon-weighted by the display white (:func:`simcapture.camera.display_band_qe`; the plain
   band average for a scene of spectrally flat emitters).
4. ISP (:func:`simcapture.camera.isp.process_raw`): linear sRGB (display white balance, colour matrix,
   both from the display-weighted QE).
5. Ground truth: the same display through the ideal lens of the same focal length and pose on the
   same pixel grid (``gt_camera``), with the thin-plate lens' chief-ray mapping (``gt=lens``,
   default: pixel-aligned with the capture) or undistorted (``gt=none``). The ideal lens has no
   dispersion, so its band images are linear in the display's channels:
   ``E_gt,b = black_b G_1 + Σ_c P_b,c G_c`` with four renders ``G_1, G_R, G_G, G_B`` of the unit
   drive images. Camera RGB from the same QE, gains, white balance and colour matrix as the capture,
   without noise, mosaic, full-well clip or dark signal. Radiometric scale: the GT is multiplied by the
   capture / GT film irradiance of a uniform display at the film centre
   (:meth:`RenderScene.flat_field_ratio`, measured once per session, ``capture.json`` →
   ``gt_radiometric_scale``), so a white display gives the same level in both there (the capture's
   flat-field level) for every lens: the ideal lens' throughput is not the pinhole's nor the thin plate's.
6. Files (all atomic, :mod:`simcapture.io`; ``capture.json`` last, so its presence marks a complete
   capture): ``capture_raw.exr``, ``capture_rgb.exr``, ``gt_rgb.exr``, ``capture.png``, ``gt.png``
   (previews share one scale: GT's 99.5th percentile -> 0.95, then sRGB), ``bands.exr`` with
   ``--save-bands``, ``capture.json``.
"""

from __future__ import annotations

import contextlib
import platform
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Mapping, NamedTuple

import numpy as np

from .params import CaptureParams, ParameterError, resolve_params
from .scene import RenderScene, plan_scene

#: Entries - 1 of a band's per-sample IOR table (u in [0, 1] -> eta(lambda(u)); PMMA changes by < 0.005 per band)
_ETA_TABLE_SIZE = 64
#: Sub-wavelengths per band of the fast path's PSFs (dispersion=continuous): equal-probability strata
_FAST_SUB_WAVELENGTHS = 4

__all__ = ["CaptureSession", "ImageError", "mc_relative_error", "load_image", "PER_CAPTURE_OVERRIDES"]

#: Parameters that :meth:`CaptureSession.capture` may change without reloading the scene.
PER_CAPTURE_OVERRIDES = ("exposure_s", "iso", "spp", "batches", "gt_spp", "seed")
#: Preview scale: the GT's 99.5th percentile maps to this value before sRGB encoding.
_PREVIEW_PERCENTILE, _PREVIEW_LEVEL = 99.5, 0.95


class ImageError(ValueError):
    """The display image cannot be found or read."""


def load_image(spec):
    """An image given as an array, a file path, or ``skimage:<name>`` (a scikit-image sample)."""
    if isinstance(spec, np.ndarray):
        return spec
    s = str(spec)
    if s.startswith("skimage:"):
        import skimage.data

        name = s.split(":", 1)[1]
        fn = getattr(skimage.data, name, None)
        if fn is None or not callable(fn):
            raise ImageError(f"image {s!r}: scikit-image has no sample image {name!r} "
                             f"(try skimage:astronaut, skimage:coffee, skimage:chelsea)")
        return np.asarray(fn())
    p = Path(s)
    if not p.exists():
        raise ImageError(f"image file {s!r} does not exist")
    if not p.is_file():
        raise ImageError(f"image {s!r} is not a file")
    return p


def mc_relative_error(batches: np.ndarray, mask: np.ndarray | None = None) -> float:
    """RMS relative standard error of the batch mean: ``sqrt(mean(se²)) / mean(estimate)`` over ``mask``.

    ``batches``: (K, H, W) independent batch estimates (K >= 2); ``se = std(ddof=1) / sqrt(K)``.
    """
    b = np.asarray(batches, dtype=np.float64)
    K = b.shape[0]
    if K < 2:
        return float("nan")
    mean = b.mean(axis=0)
    se2 = b.var(axis=0, ddof=1) / K
    m = np.ones(mean.shape, bool) if mask is None else mask
    denom = mean[m].mean()
    return float(np.sqrt(se2[m].mean()) / denom) if denom > 0 else float("nan")


def _footprint_means(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Exact means of a piecewise-constant image (texels covering the unit square) over a ``shape`` grid of
    equal cells: bilinear interpolation of its integral image, which is exact for texels (bilinear per cell)."""
    from simcapture.psf.pixel_source import integral_image

    h, w = img.shape
    S = integral_image(img)
    ys, xs = np.linspace(0.0, h, shape[0] + 1), np.linspace(0.0, w, shape[1] + 1)

    def interp_rows(y):  # S at fractional row y, every integer column
        i = np.minimum(np.floor(y).astype(int), h - 1)
        f = (y - i)[:, None]
        return S[i] * (1 - f) + S[i + 1] * f

    Sy = interp_rows(ys)                                      # (shape0 + 1, w + 1)
    j = np.minimum(np.floor(xs).astype(int), w - 1)
    g = xs - j
    Sxy = Sy[:, j] * (1 - g) + Sy[:, j + 1] * g               # (shape0 + 1, shape1 + 1)
    area = np.diff(ys)[:, None] * np.diff(xs)[None, :]
    return (Sxy[1:, 1:] - Sxy[:-1, 1:] - Sxy[1:, :-1] + Sxy[:-1, :-1]) / area


def _luminance_mean_and_gradient(rgb: np.ndarray, strip_rows: int = 256) -> tuple[float, float]:
    """Mean of the luminance ``rgb.mean(-1)`` (or of a 2-D image) and the mean of its gradient magnitude
    ``|np.gradient|`` (px⁻¹), by row strips with one row of context (the same per-pixel numbers as the whole
    image; float64 work arrays of a strip only)."""
    h = rgb.shape[0]
    total = grad = 0.0
    for r0 in range(0, h, strip_rows):
        r1 = min(h, r0 + strip_rows)
        a0, a1 = max(0, r0 - 1), min(h, r1 + 1)
        lum = rgb[a0:a1].mean(axis=-1) if rgb.ndim == 3 else rgb[a0:a1]
        gy, gx = np.gradient(lum.astype(np.float64))
        total += float(lum[r0 - a0:r1 - a0].sum(dtype=np.float64))
        grad += float(np.hypot(gx, gy)[r0 - a0:r1 - a0].sum())
    n = rgb.shape[0] * rgb.shape[1]
    return total / n, grad / n


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("mitsuba", "drjit", "numpy", "scipy", "colour-science", "colour-demosaicing", "scikit-image",
                "OpenEXR", "simcapture"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


#: ISP output -> how the files state their space
_COLOUR_SPACE_NAMES = {"srgb_linear": "linear sRGB", "adobe_rgb_linear": "linear Adobe RGB (1998)",
                       "camera_rgb": "white-balanced camera RGB"}


def _colour_space_entry(isp_info: dict) -> dict:
    """``capture.json`` -> ``isp.colour_space``: the space both capture_rgb.exr and gt_rgb.exr are in."""
    out = isp_info["output"]
    return {"name": out, "description": _COLOUR_SPACE_NAMES[out], "white": "D65" if out != "camera_rgb" else None,
            "transfer": "linear", "applies_to": ["capture_rgb.exr", "gt_rgb.exr"]}


class _GroundTruth(NamedTuple):
    """The ground truth's band irradiance ``E_gt,b = Σ_c mix[b, c] basis[c]`` (W·m⁻²·nm⁻¹): the ideal lens'
    renders ``basis (C, H, W)`` float32 (C = 4 for a display: white, R, G, B drive) and their ``mix (B, C)``."""

    basis: np.ndarray
    mix: np.ndarray

    def band(self, b: int) -> np.ndarray:
        return np.tensordot(self.mix[b], self.basis, axes=1)


class _Display(NamedTuple):
    """One capture's display stage: linear drive ``lin (H, W, 3)`` the emitter shows (sub-pixel stripes when
    resolved), primaries' band radiance ``P (B, 3)``, black-level band radiance ``black (B,)``
    (W·sr⁻¹·m⁻²·nm⁻¹), the texture's resampling bias entry, the angular emission factors ``angular (H, W, 4)``
    (R, G, B, black at each texel's angle to the lens; None: Lambertian) and the ground truth's drive
    ``lin_gt`` (the pixels' drive, no stripes)."""

    lin: np.ndarray
    P: np.ndarray
    black: np.ndarray
    texture_bias: dict
    angular: np.ndarray | None = None
    lin_gt: np.ndarray | None = None

    def emission(self) -> np.ndarray:
        """The drive as the emitter sends it towards the lens, ``lin_c a_c`` ``(H, W, 3)`` float32 (``lin`` itself when
        Lambertian): the band-independent part of :meth:`band_texture`, to compute once for all bands."""
        return self.lin if self.angular is None else self.lin * self.angular[..., :3]

    def band_texture(self, b: int, emission: np.ndarray | None = None, rows: slice = slice(None)) -> np.ndarray:
        """The emitter's radiance of band ``b`` ``(H, W)``: ``black_b a_k + Σ_c lin_c a_c P_b,c``.

        ``emission``: :meth:`emission`, when the caller holds it for several bands (the same numbers);
        ``rows``: only those texture rows (the same numbers as those rows of the whole)."""
        if self.angular is None:
            return self.black[b] + self.lin[rows] @ self.P[b]
        emit = self.emission()[rows] if emission is None else emission[rows]
        return self.black[b] * self.angular[rows, :, 3] + emit @ self.P[b]

    def band_textures(self) -> list:
        """Every band's :meth:`band_texture` as float32, each computed only when it is read (``np.asarray``) and
        not kept: one band's texture in memory at a time, not all ``B`` (0.75 GB for 9 bands of the sub-pixel
        texture at 6000x4000). The emission is computed once for all of them."""
        emit = self.emission()
        return [_BandTexture(self, b, emit) for b in range(len(self.P))]


class _BandTexture:
    """One band's display radiance ``(H, W)`` float32, made on demand by ``np.asarray`` (the array protocol:
    ``shape``, ``ndim``, ``dtype`` and ``__array__``) from the display stage, without keeping it."""

    def __init__(self, disp: "_Display", b: int, emission: np.ndarray):
        self._disp, self._b, self._emit = disp, b, emission
        self.shape = emission.shape[:2]
        self.ndim = 2
        self.dtype = np.dtype(np.float32)

    def __array__(self, dtype=None, copy=None):
        """The float32 texture (as ``dtype``: exact for float64), by row strips of ~1 M texels: the float64 work
        arrays are a strip's, not five full planes on top of the running fast path."""
        out = np.empty(self.shape, np.float32 if dtype is None else dtype)
        step = max(1, 2**20 // max(1, self.shape[1]))
        for r0 in range(0, self.shape[0], step):
            rows = slice(r0, r0 + step)
            out[rows] = np.asarray(self._disp.band_texture(self._b, self._emit, rows), np.float32)
        return out

    def __len__(self):
        return self.shape[0]


def _peak_rss_bytes() -> int:
    """Peak resident memory of this process so far (bytes; ``ru_maxrss``, KiB on Linux)."""
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) & 0xFFFFFFFF for p in parts]).generate_state(1)[0])


class CaptureSession:
    """Load a scene once, then render captures.

    Parameters
    ----------
    scene_file
        A scene file (``scenes/lcd.xml`` ...).
    defines
        ``-D`` overrides (``{"spp": "64", "lens": "ideal"}``), see :mod:`simcapture.render.params`.
    method
        ``"trace"`` (Mitsuba) or ``"fast"`` (:mod:`simcapture.psf.fast`, PSF-based).
    progress
        Show a tqdm bar (band k/N, spp, ETA).
    """

    def __init__(self, scene_file, defines: Mapping | None = None, *, method: str = "trace", progress: bool = False):
        from simcapture.camera import get_sensor
        from simcapture.spectral import band_inverse_cdf, get_bands, select_bands

        t0 = time.perf_counter()
        if method not in ("trace", "fast"):
            raise ParameterError(f"method {method!r} is not one of trace, fast")
        self.method = method
        self.progress = progress
        self.params: CaptureParams = resolve_params(scene_file, defines)
        p = self.params
        try:
            self.all_bands = get_bands(p.bands)
        except ValueError as exc:
            raise ParameterError(f"parameter 'bands': {exc}") from None
        self.plan = plan_scene(p)
        self.lcd = self.plan.display["lcd"]
        H, W = p.resolution[1], p.resolution[0]
        # a film pixel coarser than the native 5.97 µm pitch is box-averaged irradiance read by ONE native
        # pixel: exposure, noise and clipping are those of the real camera (a subsampled view of its raw)
        self.sensor_config = get_sensor("sony_ilce7m2", width_px=W, height_px=H,
                                        iso=p.iso, exposure_s=p.exposure_s)
        from simcapture.camera.sensitivities import get_camera_sensitivity
        from simcapture.display import display_spectra

        self.scene = RenderScene(self.plan)
        cam = get_camera_sensitivity(self.sensor_config.sensitivity, peak_qe=self.sensor_config.peak_qe)
        if self.scene.has_display:
            spec = display_spectra(self.lcd)
            white = (spec.wavelength_nm, spec.white[:, None])
        else:
            # a scene of its own emitters: their radiance is taken as spectrally flat (equal energy)
            white = (np.array([300.0, 1000.0]), np.ones((2, 1)))
        self.selection = select_bands(white, cam.table, self.all_bands)
        self.bands = self.selection.bands
        self.variant = self.scene.variant
        # the lens IOR per band: at its centre (``eta``, dispersion=band) and, for dispersion=continuous,
        # at the band's inverse-CDF wavelengths of the display white (``eta_tables``, see set_band_ior)
        self.eta, self.eta_tables, self.lambda_tables = [], [], []
        for (lo, hi), lam in zip(self.bands.edges_nm, self.bands.center_nm):
            lam_u = band_inverse_cdf(white, float(lo), float(hi), n=_ETA_TABLE_SIZE)
            self.lambda_tables.append(lam_u)
            self.eta.append(self.scene.lens_eta(float(lam)))
            self.eta_tables.append(np.asarray(self.scene.lens_eta(lam_u), dtype=np.float64))
        # the GT's radiometric scale: the capture's flat-field level at the film centre (see
        # RenderScene.flat_field_ratio), with the lens IOR of the band that holds the focus wavelength;
        # measured once per session with fixed seeds
        t1 = time.perf_counter()
        ref_band = int(np.argmin(np.abs(self.bands.center_nm - p.focus_wavelength_nm)))
        self.set_band_ior(ref_band, batch=0, batches=1, seed=0)
        self.gt_scale = self.scene.flat_field_ratio()
        self.gt_scale["band_nm"] = float(self.bands.center_nm[ref_band])
        self.gt_scale["time_s"] = time.perf_counter() - t1
        self._fast = None
        self.registration = None   # gt=registered: the lab's registration, made on the first capture
        self.load_time_s = time.perf_counter() - t0

    def set_band_ior(self, b: int, *, batch: int, batches: int, seed: int) -> float:
        """The lens IOR of band ``b`` for the next render; returns the IOR recorded for it.

        ``dispersion=continuous`` with ``lensfollow``: every sample its own wavelength (the eta table).
        With ``path`` (one IOR per render): batch ``j`` of ``K`` refracts at one wavelength drawn in the
        stratum ``[j, j + 1) / K`` of the band's inverse CDF: unbiased over the seeds, and the batch spread
        (the MC error estimate) then holds the in-band dispersion too. ``dispersion=band``: the centre IOR.
        """
        if self.params.dispersion == "band":
            self.scene.set_eta(self.eta[b])
            return self.eta[b]
        table = self.eta_tables[b]
        if self.scene.per_sample_dispersion:
            self.scene.set_eta_table(table)
            return self.eta[b]
        u = (batch + np.random.default_rng(_seed(seed, b, batch, 3)).uniform()) / max(1, batches)
        eta = float(np.interp(u * (len(table) - 1), np.arange(len(table)), table))
        self.scene.set_eta(eta)
        return eta

    # ------------------------------------------------------------------------------------------------
    def _display_linear(self, image) -> np.ndarray:
        """The displayed image's linear drive on the texture grid (see :meth:`_display_images`)."""
        return self._display_images(image)[0]

    def _display_images(self, image) -> tuple[np.ndarray, dict]:
        """Linear drive on the texture grid ``(h, w, 3)`` and the texture's resampling bias entry.

        The panel shows the image on its own pixels; where the texture grid is coarser, each texel is the
        exact area mean of the panel pixels' linear light under it (:func:`_footprint_means`), as a camera
        pixel integrates them. The bias entry compares film-pixel-footprint means of the texture against
        those of the panel (0 when the texture is the panel grid).
        """
        from simcapture.display import ImageFileError, linear_rgb, load_display_image

        img = load_image(image)
        native = self.lcd.replace(texture_resolution_px=None)
        try:
            lin_native = linear_rgb(load_display_image(img, native), native)
        except ImageFileError as exc:
            raise ImageError(str(exc)) from None
        tw, th = self.lcd.grid_px
        if (tw, th) == tuple(native.grid_px):
            return lin_native, {"rel": 0.0, "method": "texture = the panel's native grid"}
        if self.params.subpixels == "on":
            raise ParameterError("subpixels=on needs the native panel texture (-D texture=native)")
        # (clipped at 0: the integral image's differences leave ~1e-17 round-off on black areas)
        lin = np.clip(np.stack([_footprint_means(lin_native[..., c], (th, tw)) for c in range(3)], axis=-1), 0.0, 1.0)
        m = max(float(self.plan.display["magnification"]), 1e-9)
        foot_mm = self.params.pixel_pitch_um * 1e-3 / m
        w_mm, h_mm = self.lcd.shown_size_mm
        shape = (max(1, int(round(h_mm / foot_mm))), max(1, int(round(w_mm / foot_mm))))
        fa, fb = _footprint_means(lin.mean(axis=-1), shape), _footprint_means(lin_native.mean(axis=-1), shape)
        mean = float(fb.mean())
        bias = {"rel": float(np.sqrt(np.mean((fa - fb) ** 2)) / mean) if mean > 0 else 0.0,
                "texture_px": [tw, th], "panel_px": list(native.grid_px),
                "method": "texels are exact area means of the panel pixels; film-pixel-footprint means of the "
                          "texture vs the panel (partial texels at footprint edges; before the lens blur: an "
                          "upper bound)"}
        return lin.astype(np.float32), bias

    def subpixel_decision(self) -> dict:
        """Whether the capture resolves the panel's sub-pixels (``params.subpixels``, the film pixel against the
        image of a panel pixel, the texture grid) and why."""
        p, lcd = self.params, self.lcd
        m = max(float(self.plan.display["magnification"]), 1e-9)
        panel_image_um = lcd.pixel_pitch_mm * m * 1e3
        native = tuple(lcd.grid_px) == tuple(lcd.shown_resolution_px)
        fine = p.pixel_pitch_um <= 2.0 * panel_image_um
        on = (lcd.subpixel_layout != "none" and native and
              (p.subpixels == "on" or (p.subpixels == "auto" and fine)))
        return {"resolved": bool(on), "layout": lcd.subpixel_layout if on else "none", "mode": p.subpixels,
                "film_pixel_um": p.pixel_pitch_um, "panel_pixel_image_um": panel_image_um,
                "texture_native": native,
                "rule": "auto: texture = native panel grid and film pixel <= 2x the image of a panel pixel"}

    def angular_factors(self, shape_hw: tuple[int, int]) -> np.ndarray | None:
        """Angular emission factors ``(h, w, 4)`` on a texture grid of ``shape_hw`` (None: Lambertian).

        Each texel's angle is taken to the centre of the lens' stop: the aperture subtends ±0.6° at 1.2 m, so
        one angle per texel: the profile's first-order change cancels over the symmetric aperture, the second-order
        term is ~2e-5 of the radiance for ``ips`` (cos² θ) at the panel corner (17°)."""
        from simcapture.display import angular_factors, get_angular, view_cosines

        model = get_angular(self.lcd.angular)
        if model.is_lambertian:
            return None
        key = (tuple(shape_hw), model)
        if getattr(self, "_angular_cache", (None,))[0] != key:
            p = self.params
            eye_z = float(self.plan.lens.stop.z_mm) if self.plan.lens.stop is not None else 0.0
            c = view_cosines(shape_hw, self.lcd.shown_size_mm,
                             center_mm=(p.display_x_mm, p.display_y_mm, -p.display_distance_mm),
                             yaw_deg=p.display_yaw_deg, roll_deg=p.display_roll_deg, eye_mm=(0.0, 0.0, eye_z))
            self._angular_cache = (key, angular_factors(c, model).astype(np.float32))
        return self._angular_cache[1]

    def display_model_info(self) -> dict:
        """What the capture's display was: calibration, EOTF, angular emission, sub-pixels (``capture.json``)."""
        lcd = self.lcd
        return {"preset": lcd.name, "primaries": lcd.primaries, "gamut": lcd.gamut, "eotf": lcd.eotf_method,
                "white_luminance_cd_m2": lcd.white_luminance_cd_m2, "black_luminance_cd_m2": lcd.black_luminance_cd_m2,
                "angular": lcd.angular, "angular_in_gt": False, "subpixels": self.subpixel_decision()}

    def _band_radiance(self):
        from simcapture.display import black_band_radiance, primaries_band_radiance

        return primaries_band_radiance(self.bands, self.lcd), black_band_radiance(self.bands, self.lcd)

    def fast_wavelengths_nm(self, sub: int | None = None) -> np.ndarray:
        """Wavelengths the fast path traces: (B,) band centres for ``dispersion=band``, else (B, S) the
        centres of ``S`` equal-probability strata of each band's sampling density (the traced path's);
        ``sub``: S (default ``_FAST_SUB_WAVELENGTHS``)."""
        if self.params.dispersion == "band":
            return np.asarray(self.bands.center_nm, dtype=np.float64)
        S = _FAST_SUB_WAVELENGTHS if sub is None else int(sub)
        if S < 1:
            raise ParameterError(f"fast_wavelengths_nm: sub = {sub!r} must be >= 1")
        u = (np.arange(S) + 0.5) / S * _ETA_TABLE_SIZE
        return np.stack([np.interp(u, np.arange(_ETA_TABLE_SIZE + 1), t) for t in self.lambda_tables])

    def panel_geometry(self):
        """The displayed image's rectangle and pose for the fast path (the traced scene's pose)."""
        from simcapture.psf.fast import PanelGeometry

        p = self.params
        w_mm, h_mm = self.lcd.shown_size_mm
        return PanelGeometry(w_mm, h_mm, center_x_mm=p.display_x_mm, center_y_mm=p.display_y_mm,
                             yaw_deg=p.display_yaw_deg, roll_deg=p.display_roll_deg)

    def _fast_renderer(self):
        if self._fast is None:
            try:
                from simcapture.psf.cache import resolve_cache_dir
                from simcapture.psf.fast import FastRenderer, FastSettings, FilmGrid
            except ImportError as exc:
                raise ParameterError(f"--method fast needs simcapture.psf.fast ({exc})") from None
            p = self.params
            cache = resolve_cache_dir(p.psf_cache)
            cache_dir = None if cache is None else str(cache)
            # the same lens-crossing limit and the same exit-aperture disc as the traced film-plane camera
            # (for a curved last surface, e.g. the 10 mm design, the disc sits at the surface's largest z
            # and is padded; FastRenderer's own default, last vertex + clear diameter, clips the rim)
            self._fast = FastRenderer(self.plan.lens, sensor_z_mm=self.plan.sensor_z_mm,
                                      object_distance_mm=p.display_distance_mm,
                                      film=FilmGrid(p.resolution[0], p.resolution[1], p.pixel_pitch_um),
                                      wavelengths_nm=self.fast_wavelengths_nm(),
                                      settings=FastSettings(max_interfaces=max(1, p.max_depth - 1),
                                                            psf_model=p.psf_model, memory_gb=p.memory_gb,
                                                            supersample=p.fast_supersample,
                                                            cache_dir=cache_dir),
                                      exit_aperture_mm=(self.plan.aperture_z_mm, self.plan.aperture_diameter_mm),
                                      image_point=self.image_point())
        return self._fast

    def image_point(self):
        """The plan's image point (:meth:`simcapture.render.scene.ScenePlan.image_point`)."""
        return self.plan.image_point()

    def capture(self, image=None, out_dir=None, seed: int | None = None, overrides: Mapping | None = None, *,
                save_bands: bool = False) -> dict:
        """Render one capture of ``image`` and write its files into ``out_dir``; returns the record.

        ``gt=registered``: the first capture first captures the lab's calibration targets through this
        session and registers them (:func:`simcapture.registration.calibrate_session`, kept in
        :attr:`registration`; set it beforehand to reuse one); ``gt_rgb.exr`` is then the source warped into
        the capture frame in the black/white frames' units (:meth:`simcapture.registration.Registration.ground_truth`).
        """
        if self.params.gt == "registered" and self.registration is None:
            from simcapture.registration import calibrate_session

            t0 = time.perf_counter()
            self.registration = calibrate_session(self, seed=_seed(self.params.seed, 0x7E6))
            self.registration.corners["time_s"] = time.perf_counter() - t0
        return self._capture(image, out_dir, seed, overrides, save_bands, self.params.gt == "registered")

    def capture_unregistered(self, image=None, out_dir=None, seed: int | None = None,
                             overrides: Mapping | None = None) -> dict:
        """:meth:`capture` with the rendered ground truth whatever ``gt`` says (the calibration targets)."""
        return self._capture(image, out_dir, seed, overrides, False, False)

    def _capture(self, image, out_dir, seed, overrides, save_bands: bool, registered: bool) -> dict:
        """:meth:`capture`'s body; ``registered``: the GT from :attr:`registration` instead of the ideal lens.

        ``overrides`` may change :data:`PER_CAPTURE_OVERRIDES` (no reload); anything else needs a new
        session. The stages, in the order of the pipeline diagram (README): :meth:`_apply_overrides`,
        :meth:`_display_stage`, :meth:`_bands_fast` or :meth:`_bands_trace`, :meth:`_ground_truth`,
        :meth:`_sensor_stage`, :meth:`_isp_stage`, :meth:`_write_files` and :meth:`_record`.
        """
        import dataclasses

        from simcapture import io

        t_start = time.perf_counter()
        p = self._apply_overrides(seed, overrides)
        out = Path(out_dir if out_dir is not None else p.out)
        io.ensure_writable_dir(out)  # fail before rendering, not after
        cfg = dataclasses.replace(self.sensor_config, iso=p.iso, exposure_s=p.exposure_s)
        td = time.perf_counter()
        disp = self._display_stage(image, p)
        display_time = time.perf_counter() - td
        K = max(1, min(p.batches, p.spp))

        bar = self._progress_bar(K)
        import drjit as dr

        jit = self.scene.jit
        if jit:
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            dr.kernel_history()
        try:
            if self.method == "fast":
                E, per_band, rel_total, biases = self._bands_fast(disp, p, bar, K)
            else:
                E, per_band, rel_total, biases = self._bands_trace(disp, p, bar, K)
            peaks = {"bands": _peak_rss_bytes()}
            tg = time.perf_counter()
            E_gt = None if registered else self._ground_truth(disp, p, bar)
            peaks["ground_truth"] = _peak_rss_bytes()
            gt_time = time.perf_counter() - tg
        finally:
            if bar:
                bar.close()
            if jit:
                dr.set_flag(dr.JitFlag.KernelHistory, False)
        render_time = time.perf_counter() - t_start

        stage_s = {}                            # the stages after the render, each on the same clock
        t0 = time.perf_counter()
        sens, switches, qe, qe_display = self._sensor_stage(E, cfg, p)
        stage_s["sensor"] = time.perf_counter() - t0
        E = E if save_bands else None          # the band planes are not needed after the sensor (1 GB at full res)
        peaks["sensor"] = _peak_rss_bytes()
        t0 = time.perf_counter()
        rgb, isp_info, gt_rgb = self._isp_stage(sens, E_gt, cfg, qe, qe_display)
        stage_s["isp"] = time.perf_counter() - t0
        if registered:   # the lab's GT: the displayed drive warped into the capture frame (simcapture.registration)
            if disp is None:
                raise ParameterError("gt=registered needs a display scene (the lab registers displayed images)")
            tg = time.perf_counter()
            gt_rgb = self.registration.ground_truth(disp.lin_gt if disp.lin_gt is not None else disp.lin)
            gt_time += time.perf_counter() - tg
        del E_gt
        peaks["isp"] = _peak_rss_bytes()
        t0 = time.perf_counter()
        files, scale = self._write_files(out, sens, rgb, gt_rgb, E, output=isp_info["output"])
        stage_s["files"] = time.perf_counter() - t0
        peaks["files"] = _peak_rss_bytes()
        budget = self._error_budget(p, rel_total, biases, gt_rgb, disp)
        total_time = time.perf_counter() - t_start
        record = self._record(
            p, image, K, cfg, sens, switches, isp_info, per_band, rel_total, scale, out, files,
            {"session_load": self.load_time_s, "render": render_time, "display": display_time,
             "gt": gt_time, **stage_s, "total": total_time})
        record.update(error_budget=budget, total_rel_error=budget["total_rel_error"])
        if disp is not None:
            record["display_model"] = self.display_model_info()
        record["peak_rss_bytes"] = _peak_rss_bytes()
        record["peak_rss_after_stage_bytes"] = peaks      # the process's peak so far, after each stage
        if self.method == "fast":
            record["fast"] = self._fast_record
        if registered:
            record["registration"] = self.registration.to_dict()
        io.write_json(out / "capture.json", record)
        return record

    # -- stages of one capture, in pipeline order ----------------------------------------------------
    def _apply_overrides(self, seed, overrides) -> CaptureParams:
        """Validate the per-capture ``overrides`` (and ``seed``); the session's parameters with them applied."""
        ov = dict(overrides or {})
        bad = sorted(set(ov) - set(PER_CAPTURE_OVERRIDES))
        if bad:
            raise ParameterError(f"capture overrides {bad} need a new CaptureSession; per-capture overrides: "
                                 f"{', '.join(PER_CAPTURE_OVERRIDES)}")
        for k in ("exposure_s", "iso"):
            if k in ov and not float(ov[k]) > 0:
                raise ParameterError(f"override {k!r} = {ov[k]!r} must be > 0")
        for k in ("spp", "batches", "gt_spp"):
            if k in ov and (int(ov[k]) != float(ov[k]) or int(ov[k]) < 1):
                raise ParameterError(f"override {k!r} = {ov[k]!r} must be an integer >= 1")
        if seed is not None:
            ov["seed"] = seed
        if "seed" in ov and int(ov["seed"]) < 0:
            raise ParameterError(f"seed = {ov['seed']!r} must be >= 0")
        return self.params.replace(**{k: (int(v) if k in ("spp", "batches", "gt_spp", "seed") else float(v))
                                      for k, v in ov.items()})

    def _display_stage(self, image, p: CaptureParams) -> "_Display | None":
        """Linear drive and band radiance of the displayed ``image``; None for a scene of its own emitters."""
        if self.scene.has_display:
            lin, tex_bias = self._display_images(image if image is not None else p.image)
            P, black = self._band_radiance()
            lin_gt = lin
            if self.subpixel_decision()["resolved"]:
                from simcapture.display import subpixel_linear_rgb

                lin = subpixel_linear_rgb(lin, self.lcd).astype(np.float32)
                tex_bias = dict(tex_bias, method=tex_bias["method"] + f"; sub-pixels resolved "
                                f"({self.lcd.subpixel_layout}, texels pitch/3 wide)")
            return _Display(lin, P, black, tex_bias, self.angular_factors(lin.shape[:2]), lin_gt)
        if image is not None:
            raise ParameterError(f"scene {str(p.scene_file)!r} has no display: it renders its own emitters, "
                                 f"an image cannot be shown")
        return None

    def _progress_bar(self, K: int):
        if not self.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=len(self.bands) * K + (4 if self.scene.has_display else 1), unit="pass",
                    dynamic_ncols=True, bar_format="{desc} {bar} {n_fmt}/{total_fmt} [{elapsed}<{remaining}]")

    def _bands_fast(self, disp: "_Display | None", p: CaptureParams, bar, K: int):
        """Band film irradiance ``E (B, H, W)`` by the PSF-based path (:mod:`simcapture.psf.fast`)."""
        t0 = time.perf_counter()
        if disp is None:
            raise ParameterError("--method fast renders a display image; this scene has no display")
        B = len(self.bands)
        # the display's band textures (angular emission and sub-pixels included: _Display.band_texture), float32,
        # each made when render_bands reads it (one band in memory at a time)
        Lb = disp.band_textures()
        E, info = self._fast_renderer().render_bands(Lb, self.panel_geometry(), background_radiance=0.0,
                                                     dtype=np.float32)
        del Lb
        self._fast_record = {"render_s": info["render_s"], "tile_px": info["tile_px"],
                             "node_tile_fraction": info["node_tile_fraction"], "memory_plan": info["memory_plan"],
                             "setup_s": {k: self._fast.info[k] for k in ("pilot_s", "psf_map_s", "prepare_s")
                                         if k in self._fast.info}}
        per_band = [{"center_nm": float(c), "time_s": (time.perf_counter() - t0) / B} for c in self.bands.center_nm]
        if bar:
            bar.update(B * K)
        fr = self._fast
        extra = {
            "fast_psf_support": {"rel": float(max(0.0, 1.0 - fr.info["captured_energy_min"])),
                                 "method": "PSF energy beyond the kernel support (worst field and band): light "
                                           "the fast path drops that the trace keeps"},
            "fast_eigen_psf_truncation": {"rel": float(max(fr.info["rank_residuals"] or [0.0]))
                                          if info["node_tile_fraction"] < 1.0 else 0.0,
                                          "method": "relative Frobenius residual of the eigen-PSF truncation "
                                                    "(worst band): a kernel-space bound; 0 when every tile "
                                                    "convolved its node kernels exactly"},
            "fast_negative_energy": {"rel": float(info["negative_energy_fraction"]),
                                     "method": "energy of the negative values set to 0"},
        }
        return E, per_band, float("nan"), extra

    def _bands_trace(self, disp: "_Display | None", p: CaptureParams, bar, K: int):
        """Band film irradiance ``E (B, H, W)`` traced by Mitsuba in ``K`` independent batches per band.

        Returns ``E``, the per-band records, the RMS relative Monte-Carlo error of the band-width-weighted
        irradiance (nan for ``K = 1``) and the measured bias entries (``band_discretisation`` in band mode).
        """
        import drjit as dr

        H, W = p.resolution[1], p.resolution[0]
        B = len(self.bands)
        jit = self.scene.jit
        spp_b = [p.spp // K + (1 if j < p.spp % K else 0) for j in range(K)]
        # float32 band images: a 6000x4000 capture with 10 bands holds ~1 GB here, not 2
        E = np.zeros((B, H, W), np.float32)
        total_batches = np.zeros((K, H, W), np.float32)
        control = np.zeros((2, H, W)) if (p.dispersion == "band" and self.scene.per_sample_dispersion
                                          and self.plan.lens_mode == "mesh") else None
        per_band = []
        emit = disp.emission() if disp is not None else None
        for b in range(B):
            tb = time.perf_counter()
            lam = float(self.bands.center_nm[b])
            if disp is not None:
                self.scene.set_display(disp.band_texture(b, emit))
            imgs = np.zeros((K, H, W), np.float32)
            for j in range(K):
                if bar:
                    bar.set_description(f"band {b + 1}/{B} {lam:.0f} nm, {p.spp} spp")
                self.set_band_ior(b, batch=j, batches=K, seed=p.seed)
                imgs[j] = self.scene.render_pixels("camera", None, spp_b[j], _seed(p.seed, b, j, 1))
                if bar:
                    bar.update(1)
            E[b] = np.tensordot(np.asarray(spp_b, float), imgs, axes=1) / p.spp
            total_batches += imgs * self.bands.width_nm[b]
            if control is not None:
                # dispersion=band's own bias: batch 0 again with per-sample wavelengths and the same
                # random numbers (common random numbers: the difference is the dispersion, little noise)
                self.scene.set_eta_table(self.eta_tables[b])
                control[0] += imgs[0] * self.bands.width_nm[b]
                control[1] += self.scene.render_pixels("camera", None, spp_b[0], _seed(p.seed, b, 0, 1)) \
                    * self.bands.width_nm[b]
            hits = None
            if jit:
                hist = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
                hits = {"kernels": len(hist), "cache_hits": int(sum(bool(k.get("cache_hit")) for k in hist)),
                        "codegen_backend_ms": float(sum(k.get("codegen_time", 0) + k.get("backend_time", 0)
                                                        for k in hist))}
            t_band = time.perf_counter() - tb
            per_band.append({"center_nm": lam, "width_nm": float(self.bands.width_nm[b]),
                             "eta": np.asarray(self.eta[b]).tolist(), "time_s": t_band,
                             "camera_samples_per_s": float(H * W * p.spp / t_band) if t_band > 0 else None,
                             "mc_rel_error": mc_relative_error(imgs, E[b] > 0)
                             if K > 1 else None, "jit": hits})
        m = total_batches.mean(axis=0) > 0
        rel_total = mc_relative_error(total_batches, m) if K > 1 else float("nan")
        extra = {}
        if control is not None:
            ref = control[1][m].mean() if m.any() else 0.0
            extra["band_discretisation"] = {
                "rel": float(np.sqrt(np.mean((control[0] - control[1])[m] ** 2)) / ref) if ref > 0 else 0.0,
                "method": f"dispersion=band against per-sample wavelengths, batch 0 ({spp_b[0]} spp) re-rendered "
                          f"with the same random numbers; RMS over lit pixels of the band-width-weighted "
                          f"difference / mean (includes the difference's own noise: an upper bound)"}
        return E, per_band, rel_total, extra

    def _ground_truth(self, disp: "_Display | None", p: CaptureParams, bar) -> "_GroundTruth":
        """Band film irradiance of the ideal lens, ``E_gt,b = Σ_c mix[b, c] basis[c]``, from four linear renders.

        Kept as the renders and their ``(B, 4)`` mix (``[black_b, P_b,R, P_b,G, P_b,B]``), not as the
        ``(B, H, W)`` stack: at 6000x4000 that stack alone would be 1.9 GB.
        """
        H, W = p.resolution[1], p.resolution[0]
        B = len(self.bands)
        # the GT shows the pixels' drive (no sub-pixel stripes) and no angular emission: the image as meant,
        # the capture's panel falloff is a property of the capture (the lab flat-fields it, the recon learns it)
        lin = disp.lin_gt if (disp is not None and disp.lin_gt is not None) else (disp.lin if disp is not None else None)
        basis = ([np.ones(lin.shape[:2], np.float32)] + [lin[..., c] for c in range(3)]) \
            if disp is not None else [None]
        G = np.zeros((len(basis), H, W), np.float32)
        for c, img in enumerate(basis):
            if bar:
                bar.set_description(f"ground truth {c + 1}/{len(basis)}, {p.gt_spp} spp")
            if img is not None:
                self.scene.set_display(img)
            img = self.scene.render_pixels("gt_camera", None, p.gt_spp, _seed(p.seed, c, 2))   # (H, W) float64
            for r0 in range(0, H, 256):      # scaled by row strips: no second full-resolution float64 plane
                G[c, r0:r0 + 256] = img[r0:r0 + 256] * self.gt_scale["ratio"]
            del img
            if bar:
                bar.update(1)
        # the capture's flat-field level (capture/GT for a uniform display) is in G
        if disp is not None:
            return _GroundTruth(G, np.concatenate([np.asarray(disp.black, float)[:, None], np.asarray(disp.P, float)],
                                                  axis=1))
        return _GroundTruth(G, np.ones((B, 1)))

    def _sensor_stage(self, E: np.ndarray, cfg, p: CaptureParams):
        """Raw DN of the film irradiance ``E`` (seeded noise); returns ``(sens, switches, qe, qe_display)``."""
        from simcapture.camera import NoiseSwitches, compute_raw, display_band_qe, sensor_band_qe

        switches = (NoiseSwitches() if p.noise == "all" else NoiseSwitches.none() if p.noise == "none"
                    else NoiseSwitches.only(*p.noise.split(",")))
        rng = np.random.default_rng(_seed(p.seed, 0x5E45))
        # band QE: photon-weighted by the display white for a display scene (exact for greys, < 1 % for pure
        # primaries at 30-nm bands; the plain band average errs ~3 % in red for the spiky LCD white); the plain
        # average for a scene of spectrally flat emitters (exact there). The ISP calibrates on the lab display,
        # so its white balance and colour matrix always use the display-weighted QE.
        qe_display = display_band_qe(self.bands, self.lcd, cfg)
        qe = qe_display if self.scene.has_display else sensor_band_qe(self.bands, cfg)
        sens = compute_raw(E, self.bands, cfg, rng, switches, qe=qe, keep_electrons=False)   # by row strips
        return sens, switches, qe, qe_display

    def _isp_stage(self, sens, E_gt: np.ndarray, cfg, qe: np.ndarray, qe_display: np.ndarray):
        """Linear sRGB of the raw, and of the ground truth with the same gains; ``(rgb, isp_info, gt_rgb)``."""
        from simcapture.camera import photons_per_pixel
        from simcapture.camera.isp import IspConfig, apply_colour_matrix, process_raw

        # display white balance and colour matrix: the lab's calibration display (also for 3-D scenes)
        output = self.params.isp_output
        rgb, isp_info = process_raw(sens.raw_dn, cfg, IspConfig(output=output), bands=self.bands, lcd=self.lcd,
                                    qe=qe_display)
        isp_info["colour_space"] = _colour_space_entry(isp_info)
        if E_gt is None:   # gt=registered: the GT comes from the registration, not from a render
            return rgb, isp_info, None
        # e_gt[h, w, k] = Σ_b photons_b qe[b, k] = Σ_c M[k, c] basis[c]: linear in the renders, no (B, H, W) stack
        per_w_nm = photons_per_pixel(np.ones((len(self.bands), 1, 1)), self.bands, cfg.pixel_pitch_um,
                                     cfg.exposure_s)[:, 0, 0]                                  # (B,)
        M = (per_w_nm[:, None] * np.asarray(qe, float)).T @ E_gt.mix                          # (3, C)
        scale = cfg.conversion_gain_dn_per_e / (cfg.white_level_dn - cfg.black_level_dn)
        norm = np.empty(E_gt.basis.shape[1:] + (3,), np.float32)
        wb = np.asarray(isp_info["wb_gains"], np.float32)[None, None, :]
        h = norm.shape[0]
        step = max(1, min(h, 2**20 // max(1, norm.shape[1])))   # rows per strip: float64 work arrays of ~1 M pixels
        for r0 in range(0, h, step):                            # (the same per-pixel operations as whole planes)
            basis = E_gt.basis[:, r0:r0 + step]
            for k in range(3):
                acc = np.zeros(basis.shape[1:])
                for c in range(basis.shape[0]):
                    acc += M[k, c] * basis[c]
                norm[r0:r0 + step, :, k] = acc * scale
            norm[r0:r0 + step] *= wb
        if isp_info["colour_matrix"] is not None:      # in place, by row strips: no float64 copy of the image
            apply_colour_matrix(norm, np.asarray(isp_info["colour_matrix"]), out=norm)
        return rgb, isp_info, norm

    def _error_budget(self, p: CaptureParams, rel_mc: float, biases: dict, gt_rgb: np.ndarray,
                      disp: "_Display | None") -> dict:
        """Every known error of the capture, each estimated, and their total (root sum of squares).

        Entries are relative to the mean signal (RMS over pixels). ``culling``: 0, nothing is culled (every
        pixel traced, the whole panel uploaded). ``band_discretisation``: 0 with per-sample wavelengths; for
        ``dispersion=band`` measured (a re-rendered batch). ``texture_resampling``: the displayed image at the
        texture grid against the panel's native grid, both averaged over film-pixel footprints (0 at
        ``texture=native``). ``gt_fit_residual``: the GT remap's RMS misfit of the image-point mapping, as a
        displacement times the GT's mean relative gradient. ``mc_noise``: the batch estimate (trace).
        """
        entries = {"mc_noise": {"rel": float(rel_mc) if np.isfinite(rel_mc) else None,
                                "method": "standard error of the mean of the independent batches (trace); "
                                          "the fast path has no per-capture noise estimate"}}
        entries["culling"] = {"rel": 0.0, "method": "nothing culled: every film pixel is traced and the whole panel "
                                                    "uploaded (the exit-aperture disc is conservative, tested)"}
        entries["band_discretisation"] = biases.pop("band_discretisation", None) or {
            "rel": 0.0, "method": f"dispersion={p.dispersion}: every sample refracts at its own wavelength"
            if p.dispersion == "continuous" else "no refractive lens: no dispersion"}
        entries["texture_resampling"] = disp.texture_bias if disp is not None else {
            "rel": 0.0, "method": "no display: the scene's own emitters"}
        pitch_px = float(self.plan.gt.get("fit_rms_error_um", 0.0)) / p.pixel_pitch_um
        mean, mean_grad = _luminance_mean_and_gradient(gt_rgb)
        if p.gt == "registered" and self.registration is not None:
            # the lab's GT: its misalignment is the registered mapping against the exact one, across the crop
            from simcapture.registration import field_residual

            res = self.registration.corners.get("field_residual") or field_residual(self.registration, self.plan)
            self.registration.corners["field_residual"] = res
            entries["gt_registration_residual"] = {
                "rel": float(res["rms_px"] * mean_grad / mean) if mean > 0 else 0.0,
                "px": res["rms_px"], "max_px": res["max_px"],
                "method": "RMS of the registered mapping (corners, 2-coefficient calibration, RANSAC homography) "
                          "against the exact image-point mapping over the crop x the GT's mean |gradient| / mean"}
        else:
            entries["gt_fit_residual"] = {
                "rel": float(pitch_px * mean_grad / mean) if mean > 0 else 0.0,
                "px": pitch_px, "px_native": float(self.plan.gt.get("fit_rms_error_um", 0.0)) / 5.97,
                "method": "RMS misfit of the GT remap to the image-point mapping (plan.gt) x the GT's mean |gradient| "
                          "/ mean (first order in the displacement)"}
            n_map = self.plan.mapping.get("n_pupil")
            if n_map:
                from simcapture.optics.image_point import NATIVE_NOISE_PX, NATIVE_RAYS, noise_native_px

                noise_native = noise_native_px(n_map)
                noise_px = noise_native * 5.97 / p.pixel_pitch_um
                entries["image_point_noise"] = {
                    "rel": float(noise_px * mean_grad / mean) if mean > 0 else 0.0,
                    "px": noise_px, "px_native": noise_native,
                    "method": f"Monte Carlo noise of the PSF-peak image point ({n_map} rays per field; "
                              f"{NATIVE_NOISE_PX} native px at {NATIVE_RAYS}, measured, ~1/sqrt(rays)) x the GT's mean "
                              "|gradient| / mean; the misalignment is common to all captures of this plan"}
        entries.update(biases)
        rels = [e["rel"] for e in entries.values() if isinstance(e.get("rel"), (int, float))]
        total = float(np.sqrt(np.sum(np.square(rels)))) if rels else None
        return {"entries": entries, "total_rel_error": total,
                "method": "root sum of squares of the entries (independent errors), relative to the mean signal"}

    def _write_files(self, out: Path, sens, rgb, gt_rgb, E: np.ndarray | None, *, output: str = "srgb_linear"):
        """The data files (atomic; ``bands.exr`` when ``E`` is given); returns ``(files, preview_scale)``.

        The files are independent, so they are written by a thread pool of one thread per usable core (zlib in
        OpenEXR and Pillow and numpy's ufuncs release the GIL): the same bytes as one after the other. The EXRs'
        codec is ``exr_compression``, the PNGs' zlib level ``png_compression`` (both lossless)."""
        from concurrent.futures import ThreadPoolExecutor

        from simcapture import io
        from simcapture.camera.isp import srgb_preview
        from simcapture.dataset.executors import default_workers

        scale = float(np.percentile(gt_rgb, _PREVIEW_PERCENTILE))
        scale = _PREVIEW_LEVEL / scale if scale > 0 else 1.0
        hdr = {"simcapture": "capture", "units": "raw DN (black 512, white 16383)"}
        space = _COLOUR_SPACE_NAMES[output]
        exr = {"compression": self.params.exr_compression}
        png = {"compress_level": self.params.png_compression}
        # name -> writer, the longest first (the pool's threads then finish together; measured at 6000x4000:
        # the noisy capture_rgb.exr's zlib ~4.6 s, a preview ~3 s, gt_rgb.exr ~2 s, the raw ~1 s);
        # the previews are encoded inside their job (uint8, by strips)
        jobs = {
            "capture_rgb.exr": lambda: io.write_exr(out / "capture_rgb.exr", rgb,
                                                    header={"units": f"{space}, 1 = raw white level before WB"}, **exr),
            "capture.png": lambda: io.write_png(out / "capture.png", srgb_preview(rgb, scale), **png),
            "gt.png": lambda: io.write_png(out / "gt.png", srgb_preview(gt_rgb, scale), **png),
            "gt_rgb.exr": lambda: io.write_exr(out / "gt_rgb.exr", gt_rgb,
                                               header={"units": f"{space}, same scale as capture_rgb"}, **exr),
            "capture_raw.exr": lambda: io.write_exr(out / "capture_raw.exr", {"raw": sens.raw_dn}, header=hdr, **exr),
        }
        if E is not None:
            chans = {f"E_{c:.1f}nm": E[b] for b, c in enumerate(self.bands.center_nm)}   # write_exr: float32
            jobs["bands.exr"] = lambda: io.write_exr(out / "bands.exr", chans, **exr,
                                                     header={"units": "film irradiance W m^-2 nm^-1 (band average)"})
        with ThreadPoolExecutor(max_workers=min(default_workers(), len(jobs))) as pool:
            running = {name: pool.submit(job) for name, job in jobs.items()}
            files = {name: f.result() for name, f in running.items()}   # re-raises a writer's error
        return files, scale

    def _record(self, p, image, K, cfg, sens, switches, isp_info, per_band, rel_total, scale, out, files,
                times_s) -> dict:
        """The capture's record (``capture.json``)."""
        import dataclasses

        has_display = self.scene.has_display
        return {
            "scene_file": str(p.scene_file), "method": self.method, "params": p.to_dict(),
            "defines": dict(p.raw), "seed": p.seed, "spp": p.spp, "batches": K, "gt_spp": p.gt_spp,
            "image": (image if isinstance(image, str) else (p.image if image is None else "array"))
            if has_display else None,
            "variant": self.variant, "versions": _versions(), "scene": self.plan.to_dict(),
            "lens_mesh": self.scene.mesh_info, "gt_radiometric_scale": self.gt_scale,
            "bands": {"all": self.all_bands.to_dict(), "selection": self.selection.to_dict(), "per_band": per_band},
            "sensor": dataclasses.asdict(cfg), "isp": isp_info,
            "saturated_fraction": sens.saturated_fraction, "noise_switches": dataclasses.asdict(switches),
            "mc_rel_error": rel_total if np.isfinite(rel_total) else None,
            "mc_error_method": f"RMS over the pixels that receive light of the standard error of the mean of {K} independent batches, "
                               f"of the band-width-weighted irradiance, relative to its mean",
            "times_s": times_s,
            "preview_scale": scale, "out_dir": str(out),
            "files": {k: str(v) for k, v in files.items()} | {"capture.json": str(out / "capture.json")},
        }
