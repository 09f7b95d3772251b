"""Capture parameters: read from a scene file's ``<default>`` entries, overridden by ``-D name=value``.

A scene file (``scenes/*.xml``) is a Mitsuba 3 scene whose first ``<default>`` entries are the
capture parameters below; :func:`resolve_params` reads them, applies the user's overrides, converts
and validates every value (a bad one raises :class:`ParameterError` naming the parameter, the value
and what is allowed) and returns a frozen :class:`CaptureParams`.

================== ========= ====================================================================
name               unit      meaning
================== ========= ====================================================================
image                        display image: a file (PNG/JPEG/TIFF/EXR) or ``skimage:<name>``
lens                         :mod:`simcapture.optics` preset (``peng2019_3mm_folded``, ``ideal`` ...)
sensor_z           mm        film plane z, or ``auto`` (focus solver, criterion ``focus``)
focus                        film-distance criterion: ``auto`` (``scale`` for the Peng thin-plate presets,
                             ``peak`` for other refractive lenses), ``scale`` (the PSF peak's focal length
                             equals ``focus_scale``: the prototype's calibration), ``field_peak`` (peak
                             energy in 5x5 px, equal weights on 0-25 deg), ``peak`` (on-axis encircled
                             energy), ``rms`` or ``paraxial``
focus_scale        px        target of ``scale``: |y_peak(5 deg)| / tan(5 deg) in native 5.97 µm pixels
                             (default 7294.05, the mean of the prototype's fx 7379.4 and fy 7208.7)
focus_wavelength   nm        wavelength of the ``paraxial`` focus and of the GT chief-ray mapping
display                      :mod:`simcapture.display` LCD preset
display_distance   mm        display plane distance in front of the lens' first vertex
display_x/_y       mm        display centre offset from the axis
display_yaw        deg       display rotation about +y
display_roll       deg       display rotation about the optical axis (+z), applied before the yaw
white_luminance    cd/m²     luminance of the display's white
texture                      display texture grid: ``auto`` (≈ 2 texels per film-pixel footprint,
                             area-averaged), ``native`` (the panel grid) or ``WxH``
resolution         px        film ``WxH`` (binned pixels: the film is always ``film_width`` wide)
film_width         mm        physical film width (35.82 = 6000 x 5.97 µm)
spp                          samples per pixel (split into ``batches`` independent batches)
batches                      independent sample batches for the Monte-Carlo error estimate
gt_spp                       samples per pixel of the ground-truth render
gt                           ground-truth geometry: ``lens`` (the lens' own distortion), ``none``, or
                             ``registered`` (the lab's way: checkerboard calibration + homography +
                             black/white frames, :mod:`simcapture.registration`)
colour_space                 space of capture_rgb.exr and gt_rgb.exr (both): ``srgb_linear`` (default),
                             ``adobe_rgb_linear`` (the paper's pairs: raw converted with gamma 1 to Adobe
                             RGB) or ``camera_rgb`` (white-balanced camera RGB, no colour matrix)
subpixels                    resolve the panel's RGB stripes: ``auto`` (when the texture is the native panel
                             grid and a film pixel is <= 2x the image of a panel pixel), ``on`` (whenever the
                             texture is native) or ``off``
bands                        :func:`simcapture.spectral.get_bands` name or ``START:STOP:COUNT``
exposure           s         exposure time (> 0); any number parameter also takes a fraction ``a/b``
                             (``1/30``: exactly 1/30 s, the default)
iso                          ISO speed (> 0)
seed                         seed of the sampler and of the sensor noise
out                          output folder
noise                        sensor noise sources: ``all``, ``none`` or a comma list of the ones on
                             (``shot,read,dark,prnu,dsnu,quantisation``); disabled stages are skipped
integrator                   ``lensfollow`` (fast, no ghosts) or ``path`` (Mitsuba's, ghosts)
max_depth                    path length limit (``path`` needs >= 3 for two refractions, 5 for ghosts)
memory_gb          GB        peak-memory budget of ``--method fast`` (the process's resident memory; the tile size of
                             its streamed convolution follows), or ``auto`` (half the machine's memory, 1-16 GB)
fast_supersample             ``--method fast``'s film sub-grid (``FastSettings.supersample``, 1-8, default 2): the
                             display is sampled n² times per film pixel; the core convolution costs n²
psf_cache                    folder of the fast path's PSF-map cache (:mod:`simcapture.psf.cache`), ``auto``
                             (``$SIMCAPTURE_PSF_CACHE`` or ``~/.cache/simcapture/psf``) or ``none``
dispersion                   ``continuous`` (default: every sample refracts at its own wavelength in its
                             band) or ``band`` (one IOR per band, at its centre: for comparison)
psf_model                    PSFs of ``--method fast``: ``geometric`` (default, ray hits) or ``wave``
                             (wave-optics PSFs, :mod:`simcapture.psf.wave`: diffraction, zone steps)
png_compression              zlib level 0-9 of the preview PNGs (``capture.png``, ``gt.png``; lossless at every
                             level): 1 (default) encodes a 6000x4000 preview ~5x faster than Pillow's 6 for
                             ~17 % larger files (measured, ``simcapture.io.write_png``)
exr_compression              lossless compression of the EXR files: ``zip`` (default, 16-line zlib blocks), ``zips``
                             (1-line blocks), ``piz`` (wavelet), ``rle`` or ``none`` (``simcapture.io.EXR_COMPRESSIONS``)
================== ========= ====================================================================
"""

from __future__ import annotations

import dataclasses
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from simcapture.io import EXR_COMPRESSIONS

__all__ = ["ParameterError", "CaptureParams", "PARAMETERS", "read_defaults", "resolve_params", "parse_defines",
           "scene_parameter_names"]


class ParameterError(ValueError):
    """A capture parameter with a bad value; the message names it, the value and what is allowed."""


def _number(name, v) -> float:
    """A number, or a fraction ``a/b`` of two numbers (``exposure=1/30``): exact to float64 rounding."""
    if isinstance(v, str) and "/" in v:
        parts = v.split("/")
        try:
            if len(parts) != 2:
                raise ValueError
            num, den = float(parts[0]), float(parts[1])
        except ValueError:
            raise ParameterError(f"parameter {name!r} = {v!r} is not a number or a fraction a/b "
                                 f"(e.g. 1/30)") from None
        if not (math.isfinite(num) and math.isfinite(den)) or den == 0:
            raise ParameterError(f"parameter {name!r} = {v!r}: a fraction a/b needs a finite a and a finite, "
                                 f"nonzero b")
        return num / den
    try:
        return float(v)
    except (TypeError, ValueError):
        raise ParameterError(f"parameter {name!r} = {v!r} is not a number (or a fraction a/b)") from None


def _float(name, v, *, positive=False, nonneg=False, finite=True):
    x = _number(name, v)
    if finite and not math.isfinite(x):
        raise ParameterError(f"parameter {name!r} = {v!r} must be finite")
    if positive and not x > 0:
        raise ParameterError(f"parameter {name!r} = {v!r} must be > 0")
    if nonneg and x < 0:
        raise ParameterError(f"parameter {name!r} = {v!r} must be >= 0")
    return x


def _int(name, v, *, minimum=None):
    try:
        f = float(v)
        x = int(f)
        if x != f:
            raise ValueError
    except (TypeError, ValueError):
        raise ParameterError(f"parameter {name!r} = {v!r} is not an integer") from None
    if minimum is not None and x < minimum:
        raise ParameterError(f"parameter {name!r} = {v!r} must be >= {minimum}")
    return x


def _choice(name, v, choices):
    v = str(v)
    if v not in choices:
        raise ParameterError(f"parameter {name!r} = {v!r} is not one of {', '.join(choices)}")
    return v


def _resolution(name, v) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(-?\d+)\s*[xX]\s*(-?\d+)\s*", str(v))
    if not m:
        raise ParameterError(f"parameter {name!r} = {v!r} must be WIDTHxHEIGHT in pixels, e.g. 600x400")
    w, h = int(m.group(1)), int(m.group(2))
    if w < 1 or h < 1:
        raise ParameterError(f"parameter {name!r} = {v!r}: width and height must be >= 1 pixel")
    return w, h


def _texture(name, v):
    v = str(v)
    if v in ("auto", "native"):
        return v
    return _resolution(name, v)


@dataclass(frozen=True)
class CaptureParams:
    """Validated capture parameters (see the module table). ``raw`` keeps the strings they came from."""

    scene_file: Path
    image: str = "skimage:astronaut"
    lens: str = "peng2019_3mm_folded"
    sensor_z_mm: float | None = None  # None: auto
    focus: str = "auto"
    focus_scale_px: float = 7294.05
    focus_wavelength_nm: float = 550.0
    display: str = "asus_pa32uc"
    display_distance_mm: float = 1200.0
    display_x_mm: float = 0.0
    display_y_mm: float = 0.0
    display_yaw_deg: float = 0.0
    display_roll_deg: float = 0.0
    white_luminance_cd_m2: float = 80.0
    texture: str | tuple = "auto"
    resolution: tuple[int, int] = (600, 400)
    film_width_mm: float = 35.82
    spp: int = 64
    batches: int = 4
    gt_spp: int = 64
    gt: str = "lens"
    colour_space: str = "srgb_linear"
    subpixels: str = "auto"
    bands: str = "visible_30nm"
    exposure_s: float = 1.0 / 30.0
    iso: float = 50.0
    seed: int = 0
    out: str = "out/lcd"
    integrator: str = "lensfollow"
    max_depth: int = 5
    noise: str = "all"
    dispersion: str = "continuous"
    psf_model: str = "geometric"
    memory_gb: float | None = None
    psf_cache: str = "auto"
    fast_supersample: int = 2
    png_compression: int = 1
    exr_compression: str = "zip"
    raw: Mapping[str, str] = dataclasses.field(default_factory=dict, compare=False)

    @property
    def pixel_pitch_um(self) -> float:
        return self.film_width_mm * 1000.0 / self.resolution[0]

    @property
    def isp_output(self) -> str:
        """The ISP output of ``colour_space`` (``camera_rgb`` -> ``camera``: white-balanced camera RGB)."""
        return {"camera_rgb": "camera"}.get(self.colour_space, self.colour_space)

    @property
    def film_size_mm(self) -> tuple[float, float]:
        p = self.pixel_pitch_um * 1e-3
        return self.resolution[0] * p, self.resolution[1] * p

    def replace(self, **changes) -> "CaptureParams":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "raw"}
        d["scene_file"] = str(self.scene_file)
        d["sensor_z_mm"] = "auto" if self.sensor_z_mm is None else self.sensor_z_mm
        d["resolution"] = f"{self.resolution[0]}x{self.resolution[1]}"
        if isinstance(self.texture, tuple):
            d["texture"] = f"{self.texture[0]}x{self.texture[1]}"
        d["pixel_pitch_um"] = self.pixel_pitch_um
        return d


_NOISE_SOURCES = ("shot", "dark", "read", "prnu", "dsnu", "quantisation")


def _noise(name, v):
    v = str(v).strip()
    if v in ("all", "none"):
        return v
    parts = [x.strip() for x in v.split(",") if x.strip()]
    bad = sorted(set(parts) - set(_NOISE_SOURCES))
    if bad or not parts:
        raise ParameterError(f"parameter {name!r} = {v!r}: expected all, none or a comma list of "
                             f"{', '.join(_NOISE_SOURCES)}")
    return ",".join(parts)


#: the ``colour_space`` parameter's values (see the module table; :class:`simcapture.camera.isp.IspConfig` output)
COLOUR_SPACES = ("srgb_linear", "adobe_rgb_linear", "camera_rgb")

#: the ``focus`` parameter's values (see the module table)
FOCUS_CRITERIA = ("auto", "scale", "field_peak", "peak", "rms", "paraxial")


def _png_level(name, v) -> int:
    x = _int(name, v, minimum=0)
    if x > 9:
        raise ParameterError(f"parameter {name!r} = {v!r} must be a zlib level 0-9")
    return x


# name in the scene file -> (field, converter)
def _spp(n, v):
    return _int(n, v, minimum=1)


PARAMETERS = {
    "image": ("image", lambda n, v: str(v)),
    "lens": ("lens", lambda n, v: str(v)),
    "sensor_z": ("sensor_z_mm", lambda n, v: None if str(v) == "auto" else _float(n, v, positive=True)),
    "focus": ("focus", lambda n, v: _choice(n, v, FOCUS_CRITERIA)),
    "focus_scale": ("focus_scale_px", lambda n, v: _float(n, v, positive=True)),
    "focus_wavelength": ("focus_wavelength_nm", lambda n, v: _float(n, v, positive=True)),
    "display": ("display", lambda n, v: str(v)),
    "display_distance": ("display_distance_mm", lambda n, v: _float(n, v, positive=True)),
    "display_x": ("display_x_mm", lambda n, v: _float(n, v)),
    "display_y": ("display_y_mm", lambda n, v: _float(n, v)),
    "display_yaw": ("display_yaw_deg", lambda n, v: _float(n, v)),
    "display_roll": ("display_roll_deg", lambda n, v: _float(n, v)),
    "white_luminance": ("white_luminance_cd_m2", lambda n, v: _float(n, v, positive=True)),
    "texture": ("texture", _texture),
    "resolution": ("resolution", _resolution),
    "film_width": ("film_width_mm", lambda n, v: _float(n, v, positive=True)),
    "spp": ("spp", _spp),
    "batches": ("batches", lambda n, v: _int(n, v, minimum=1)),
    "gt_spp": ("gt_spp", _spp),
    "gt": ("gt", lambda n, v: _choice(n, v, ("lens", "none", "registered"))),
    "colour_space": ("colour_space", lambda n, v: _choice(n, v, COLOUR_SPACES)),
    "subpixels": ("subpixels", lambda n, v: _choice(n, v, ("auto", "on", "off"))),
    "bands": ("bands", lambda n, v: str(v)),
    "exposure": ("exposure_s", lambda n, v: _float(n, v, positive=True)),
    "iso": ("iso", lambda n, v: _float(n, v, positive=True)),
    "seed": ("seed", lambda n, v: _int(n, v, minimum=0)),
    "out": ("out", lambda n, v: str(v)),
    "integrator": ("integrator", lambda n, v: _choice(n, v, ("lensfollow", "path"))),
    "max_depth": ("max_depth", lambda n, v: _int(n, v, minimum=1)),
    "noise": ("noise", lambda n, v: _noise(n, v)),
    "dispersion": ("dispersion", lambda n, v: _choice(n, v, ("continuous", "band"))),
    "psf_model": ("psf_model", lambda n, v: _choice(n, v, ("geometric", "wave"))),
    "psf_cache": ("psf_cache", lambda n, v: str(v).strip() or "auto"),
    "memory_gb": ("memory_gb", lambda n, v: None if str(v) == "auto" else _float(n, v, positive=True)),
    "fast_supersample": ("fast_supersample", lambda n, v: _int(n, v, minimum=1)),
    "png_compression": ("png_compression", lambda n, v: _png_level(n, v)),
    "exr_compression": ("exr_compression", lambda n, v: _choice(n, v, EXR_COMPRESSIONS)),
}


def _scene_files(path: Path, seen=()) -> list[Path]:
    """``path`` and the files it ``<include>``s, depth first in document order."""
    if path in seen:
        raise ParameterError(f"scene file {str(path)!r} includes itself")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ParameterError(f"scene file {str(path)!r} is not valid XML: {exc}") from None
    except OSError as exc:
        raise FileNotFoundError(f"scene file {str(path)!r} cannot be read: {exc.strerror}") from None
    if root.tag != "scene":
        raise ParameterError(f"scene file {str(path)!r}: root element is <{root.tag}>, expected <scene>")
    out = [path]
    for el in root.iter("include"):
        inc = (path.parent / el.get("filename", "")).resolve()
        if not inc.is_file():
            raise FileNotFoundError(f"scene file {str(path)!r} includes {el.get('filename')!r}, which does not exist")
        out += _scene_files(inc, seen + (path,))
    return out


def scene_files(scene_file: str | Path) -> list[Path]:
    """Every file a scene needs on disk: the scene file, its ``<include>``s and the files they name
    (``filename`` attributes and ``<string name="filename" value=...>``, relative to the naming file),
    absolute, scene file first. A name with a ``$`` parameter is left out (it is set per load).

    This is what another machine needs to load the scene (the dataset job ships it to Ray nodes).
    """
    out: list[Path] = []
    for f in _scene_files(Path(scene_file).resolve()):
        out.append(f)
        for el in ET.parse(f).getroot().iter():
            name = el.get("filename") if el.tag == "include" else (
                el.get("value") if el.tag == "string" and el.get("name") == "filename" else None)
            if el.tag == "include" or not name or "$" in name:
                continue
            q = (f.parent / name).resolve()
            if q.is_file() and q not in out:
                out.append(q)
    return out


def read_defaults(scene_file: str | Path) -> dict[str, str]:
    """The ``<default name=... value=...>`` entries of a scene file and its ``<include>``s.

    As in Mitsuba's parser, the first definition of a name wins: a file that sets
    ``<default name="lens" .../>`` before ``<include filename="lcd.xml"/>`` overrides lcd.xml's.
    """
    path = Path(scene_file)
    if not path.is_file():
        raise FileNotFoundError(f"scene file {str(path)!r} does not exist")
    out: dict[str, str] = {}
    for f in _scene_files(path.resolve()):
        for el in ET.parse(f).getroot().iter("default"):
            out.setdefault(el.get("name"), el.get("value"))
    return out


def scene_parameter_names(scene_file: str | Path) -> set[str]:
    """Every ``$name`` the scene file (and its includes) substitutes."""
    names: set[str] = set()
    for f in _scene_files(Path(scene_file).resolve()):
        names |= set(re.findall(r"\$([A-Za-z_][A-Za-z0-9_]*)", f.read_text()))
    return names


def parse_defines(items) -> dict[str, str]:
    """``["spp=64", "lens=ideal"]`` -> ``{"spp": "64", "lens": "ideal"}`` (the ``-D`` convention)."""
    out = {}
    for it in items or ():
        if "=" not in it:
            raise ParameterError(f"-D {it!r}: expected name=value")
        k, v = it.split("=", 1)
        k = k.strip()
        if not k:
            raise ParameterError(f"-D {it!r}: empty parameter name")
        out[k] = v.strip()
    return out


def resolve_params(scene_file: str | Path, defines: Mapping[str, object] | None = None) -> CaptureParams:
    """Scene-file defaults + ``defines`` -> validated :class:`CaptureParams`.

    ``defines`` may only name capture parameters (see :data:`PARAMETERS`); derived values (e.g.
    ``sensor_z_mm``) are computed, never set by hand.
    """
    defaults = read_defaults(scene_file)
    defines = {str(k): str(v) for k, v in (defines or {}).items()}
    unknown = sorted(set(defines) - set(PARAMETERS))
    if unknown:
        raise ParameterError(f"unknown parameter(s) {unknown}; valid: {', '.join(sorted(PARAMETERS))}")
    raw = {k: v for k, v in defaults.items() if k in PARAMETERS}
    raw.update(defines)
    kw = {}
    for name, value in raw.items():
        field_name, conv = PARAMETERS[name]
        kw[field_name] = conv(name, value)
    return CaptureParams(scene_file=Path(scene_file), raw=dict(raw), **kw)
