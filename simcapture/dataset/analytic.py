"""Analytic capture renderer: an ideal lens with a Gaussian PSF, a Bayer sensor and a bilinear ISP.

This is the dataset job's closed-form renderer (``render.method = "analytic"``). It writes the same
file set as :class:`simcapture.render.CaptureSession` through :mod:`simcapture.io`, in a few
milliseconds and without Monte Carlo noise, so that the job's machinery (resume, parallelism,
manifests, checksums) can be exercised and timed on its own. It is **not** the thin-plate lens
simulator: the lens is aberration-free except for a shift-invariant Gaussian blur.

Model, per sample (the scene file is recorded but not read):

1. Display: code values -> linear relative radiance with the sRGB EOTF (IEC 61966-2-1); the
   displayed image fills the film at the nominal pose. The display plane's footprint of one film
   pixel is ``display_width_mm / width`` (default 597.8 mm: 3240 px at 0.1845 mm, DESIGN.md).
2. Pose: the display plane is shifted by ``(dx, dy, dd)`` mm, rolled about the optical axis and
   yawed about +y; each film pixel's chief ray (through the lens centre, film fixed at the nominal
   focus) is intersected with it exactly, so a shift of one footprint moves the image by one pixel
   and a distance change scales it by ``d0 / (d0 + dd)`` (defocus from ``dd`` is not modelled).
   Ground truth ``gt_rgb`` = the display radiance resampled there (bilinear, after a Gaussian
   pre-filter of sigma ``(k - 1)/2`` for ``k`` source px per film px, against aliasing); outside
   the display: 0 (black panel).
3. Lens: ``capture = gt * Gaussian(psf_sigma_px)`` per channel (energy-preserving, reflect edges).
4. Sensor (RGGB): a display white pixel collects ``white_fraction * full_well_e`` electrons at
   ``exposure_ref_s``; electrons scale with ``exposure_s``. Shot noise Poisson, read noise
   Gaussian ``read_noise_e`` (when ``noise``); gain ``(white_dn - black_dn) / full_well_e`` DN/e- at
   ISO 100, proportional to ISO; rounding to integer DN, clipping to [0, white_dn].
   Assumed constants (not the A7 II's own, which are unpublished): full well 50 000 e-, read noise
   3 e- (a few e- at base ISO, in line with photon-transfer data of Sony 24 MP full-frame sensors);
   black 512 and white 16383 DN, 14-bit (DESIGN.md).
5. ISP: ``(raw - black) / (gain * electrons_white)`` -> bilinear demosaic (colour-demosaicing):
   linear camera RGB in units of the display white, so the noise-free capture equals step 3.

``capture_raw.exr`` holds raw DN (float32, channel ``Y``), ``capture_rgb.exr`` and ``gt_rgb.exr``
linear RGB, the PNGs sRGB previews, ``capture.json`` the parameters, seed and timings.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from simcapture import io

__all__ = ["AnalyticRenderer", "ANALYTIC_DEFAULTS", "srgb_decode", "srgb_encode"]

#: Scene defines understood by the analytic renderer (strings in configs; parsed to float).
ANALYTIC_DEFAULTS = {
    "psf_sigma_px": 1.0,
    "display_width_mm": 3240 * 0.1845,
    "object_distance_mm": 1200.0,
    "full_well_e": 50000.0,
    "read_noise_e": 3.0,
    "white_fraction": 0.5,
    "exposure_ref_s": 1.0 / 30.0,
    "black_dn": 512.0,
    "white_dn": 16383.0,
    # seconds to wait per capture (default 0): lets tests and benchmarks of the job's scheduling and
    # fault handling (a worker killed mid-sample) give a sample a known duration; never changes the files
    "capture_delay_s": 0.0,
}
# Defines that select things for other renderers and carry no meaning here.
_IGNORED_DEFINES = {"lens", "spp", "bands", "method"}
_OVERRIDES = {"exposure_s", "iso", "noise", "display_shift_mm", "display_rotation_deg", "display_yaw_deg",
              "display_distance_offset_mm"}


def srgb_decode(v: np.ndarray) -> np.ndarray:
    """sRGB EOTF (IEC 61966-2-1): code values in [0, 1] -> linear relative luminance."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """Inverse of :func:`srgb_decode`, clipped to [0, 1] (for previews)."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


class AnalyticRenderer:
    """Closed-form capture renderer (see the module docstring).

    ``defines``: ``resolution`` (``"WxH"`` film pixels, default ``48x32``) and the numbers of
    :data:`ANALYTIC_DEFAULTS`; ``lens``, ``spp``, ``bands`` and ``method`` are accepted and ignored.
    """

    method = "analytic"

    def __init__(self, scene: str, defines: dict[str, str] | None = None):
        self.scene = str(scene)
        self.defines = dict(defines or {})
        p = dict(ANALYTIC_DEFAULTS)
        res = str(self.defines.get("resolution", "48x32"))
        try:
            self.width, self.height = (int(x) for x in res.lower().split("x"))
        except ValueError:
            raise ValueError(f"analytic renderer: define resolution={res!r}; expected WIDTHxHEIGHT, e.g. 48x32") from None
        for k, v in self.defines.items():
            if k in _IGNORED_DEFINES or k == "resolution":
                continue
            if k not in ANALYTIC_DEFAULTS:
                raise ValueError(f"analytic renderer: unknown define {k!r}; valid: {sorted(ANALYTIC_DEFAULTS)}")
            try:
                p[k] = float(v)
            except ValueError:
                raise ValueError(f"analytic renderer: define {k}={v!r} is not a number") from None
        if self.width < 2 or self.height < 2:
            raise ValueError(f"analytic renderer: film {self.width}x{self.height} px; expected at least 2x2")
        if not p["object_distance_mm"] > 0:
            raise ValueError(f"analytic renderer: object_distance_mm = {p['object_distance_mm']}; expected > 0")
        self.p = p

    # -- stages -------------------------------------------------------------------------------
    def ground_truth(self, image: np.ndarray, overrides: dict) -> np.ndarray:
        """Display radiance (display white = 1) seen through the ideal lens on the film grid, ``(H, W, 3)`` float64.

        Exact projective mapping through the lens centre (chief rays): film pixel -> ray -> the posed
        display plane -> source pixel; bilinear interpolation, 0 outside the image.
        """
        from scipy import ndimage

        img = np.asarray(image)
        scale_max = float(np.iinfo(img.dtype).max) if img.dtype.kind in "ui" else 1.0
        lin = srgb_decode(img[..., :3] / scale_max)
        hs, ws = lin.shape[:2]
        H, W, p = self.height, self.width, self.p
        k = max(ws / W, hs / H)                      # source px per film px (the image fits the film)
        if k > 1.0:
            lin = ndimage.gaussian_filter(lin, sigma=((k - 1) / 2, (k - 1) / 2, 0), mode="nearest")
        d0 = p["object_distance_mm"]
        footprint_mm = p["display_width_mm"] / W     # display mm per film px at the nominal pose
        src_pitch_mm = footprint_mm / k              # display mm per source px
        sx, sy = (float(v) for v in overrides.get("display_shift_mm", (0.0, 0.0)))
        centre = np.array([sx, sy, d0 + float(overrides.get("display_distance_offset_mm", 0.0))])
        roll = math.radians(float(overrides.get("display_rotation_deg", 0.0)))
        yaw = math.radians(float(overrides.get("display_yaw_deg", 0.0)))
        # display axes: roll about the optical axis, then yaw about +y
        cy, sy_ = math.cos(yaw), math.sin(yaw)
        ry = np.array([[cy, 0.0, sy_], [0.0, 1.0, 0.0], [-sy_, 0.0, cy]])
        cr, sr = math.cos(roll), math.sin(roll)
        rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
        axes = ry @ rz
        e1, e2, normal = axes[:, 0], axes[:, 1], axes[:, 2]
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
        rays = np.stack([(xx + 0.5 - W / 2) * footprint_mm, (yy + 0.5 - H / 2) * footprint_mm,
                         np.full_like(xx, d0)], axis=-1)          # point on the nominal display plane
        t = (centre @ normal) / (rays @ normal)
        local = rays * t[..., None] - centre
        # rounded to 1e-9 px so that round-off never pushes an edge pixel outside the image
        u = np.round((local @ e1) / src_pitch_mm + ws / 2 - 0.5, 9)
        v = np.round((local @ e2) / src_pitch_mm + hs / 2 - 0.5, 9)
        return np.stack([ndimage.map_coordinates(lin[..., ch], [v, u], order=1, mode="constant", cval=0.0)
                         for ch in range(3)], axis=-1)

    def lens(self, gt: np.ndarray) -> np.ndarray:
        from scipy import ndimage

        sig = self.p["psf_sigma_px"]
        return ndimage.gaussian_filter(gt, sigma=(sig, sig, 0), mode="reflect") if sig > 0 else gt.copy()

    def sensor(self, irradiance: np.ndarray, seed: int, overrides: dict) -> tuple[np.ndarray, float, float]:
        """RGGB raw DN from linear camera-RGB irradiance; returns ``(raw_dn, gain_dn_per_e, electrons_white)``."""
        p = self.p
        e_white = p["white_fraction"] * p["full_well_e"] * float(overrides.get("exposure_s", p["exposure_ref_s"])) / p["exposure_ref_s"]
        gain = (p["white_dn"] - p["black_dn"]) / p["full_well_e"] * float(overrides.get("iso", 100.0)) / 100.0
        H, W = irradiance.shape[:2]
        cfa = np.empty((H, W), dtype=np.int64)      # RGGB: R at (0,0), G at (0,1),(1,0), B at (1,1)
        cfa[0::2, 0::2], cfa[0::2, 1::2], cfa[1::2, 0::2], cfa[1::2, 1::2] = 0, 1, 1, 2
        mean_e = np.take_along_axis(irradiance, cfa[..., None], axis=2)[..., 0] * e_white
        if overrides.get("noise", True):
            rng = np.random.default_rng(seed)
            electrons = rng.poisson(np.maximum(mean_e, 0.0)).astype(np.float64)
            electrons += rng.normal(0.0, p["read_noise_e"], size=electrons.shape)
        else:
            electrons = mean_e
        raw = np.clip(np.round(p["black_dn"] + electrons * gain), 0.0, p["white_dn"])
        return raw, gain, e_white

    def isp(self, raw: np.ndarray, gain: float, e_white: float) -> np.ndarray:
        from colour_demosaicing import demosaicing_CFA_Bayer_bilinear

        lin = (raw - self.p["black_dn"]) / (gain * e_white)
        return np.asarray(demosaicing_CFA_Bayer_bilinear(lin, pattern="RGGB"), dtype=np.float64)

    # -- protocol -----------------------------------------------------------------------------
    def capture(self, image, out_dir, seed: int, overrides: dict | None = None) -> dict:
        """Render one capture into ``out_dir`` and return the ``capture.json`` record."""
        t0 = time.perf_counter()
        overrides = dict(overrides or {})
        unknown = sorted(set(overrides) - _OVERRIDES)
        if unknown:
            raise ValueError(f"analytic renderer: unknown override(s) {unknown}; valid: {sorted(_OVERRIDES)}")
        if isinstance(image, (str, Path)):
            import imageio.v3 as iio
            image = iio.imread(image)
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] < 3:
            raise ValueError(f"analytic renderer: image of shape {image.shape}; expected (H, W, 3) RGB")
        out_dir = Path(out_dir)
        if self.p["capture_delay_s"] > 0:
            time.sleep(self.p["capture_delay_s"])
        gt = self.ground_truth(image, overrides)
        blurred = self.lens(gt)
        raw, gain, e_white = self.sensor(blurred, int(seed), overrides)
        rgb = self.isp(raw, gain, e_white)
        io.write_exr(out_dir / "capture_raw.exr", raw.astype(np.float32), header={"units": "DN", "cfa": "RGGB"})
        io.write_exr(out_dir / "capture_rgb.exr", rgb.astype(np.float32), header={"units": "display white = 1"})
        io.write_exr(out_dir / "gt_rgb.exr", gt.astype(np.float32), header={"units": "display white = 1"})
        io.write_png(out_dir / "capture.png", srgb_encode(rgb))
        io.write_png(out_dir / "gt.png", srgb_encode(gt))
        record = {
            "method": self.method,
            "scene": self.scene,
            "defines": self.defines,
            "overrides": overrides,
            "seed": int(seed),
            "film_px": [self.width, self.height],
            "model": {k: self.p[k] for k in sorted(self.p) if k != "capture_delay_s"},
            "gain_dn_per_e": gain,
            "electrons_white": e_white,
            "spp": None,
            "mc_rel_error": 0.0,       # closed form: no Monte Carlo noise (sensor noise is modelled, not error)
            "total_rel_error": 0.0,    # and no rendering bias: the image is the model's exact expectation
            "time_s": time.perf_counter() - t0,
        }
        io.write_json(out_dir / "capture.json", record)
        return record
