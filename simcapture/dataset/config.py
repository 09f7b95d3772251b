"""The dataset job's configuration: a TOML file read with :mod:`tomllib` into frozen dataclasses.

Example (``configs/dataset/tiny.toml`` is a complete one)::

    [job]
    output = "out/dataset"      # OUT folder (``--out`` overrides it)
    seed = 2019                 # keys every per-sample random draw (with the sample id)
    repeats = 1                 # samples per (source image, scene, lens)

    [sources]
    images = ["skimage"]        # "skimage" (the colour images bundled with scikit-image), folders, globs, files
    min_size_px = 16            # smaller sources are recorded as failed

    [render]
    method = "trace"            # "trace" | "fast" (simcapture.render.CaptureSession) | "analytic"
    scenes = ["scenes/lcd.xml"]
    lenses = ["peng2019_3mm_folded"]
    spp = 16
    bands = ""                  # "": the scene's default; a simcapture.spectral band set or "START:STOP:COUNT"
    film_width_px = 48
    film_height_px = 32
    defines = {}                # any further scene defines (strings), passed to every session
    psf = true                  # write OUT/psf (per-channel PSF map for recon) for refractive (thin-plate)
                                # lenses of trace/fast jobs (simcapture.dataset.psf_export)

    [sensor]
    exposure_s = 0.0333
    iso = 50
    noise = true

    [variations]                # each sample draws its own values from an RNG keyed by (job.seed, sample id)
    shift_mm = 2.0              # display translation, uniform in [-shift_mm, shift_mm] along x and y
    rotation_deg = 0.0          # display roll about the optical axis, uniform in [-r, r]
    yaw_deg = 0.5               # display rotation about +y, uniform in [-r, r]
    distance_mm = 0.0           # object distance change, uniform in [-d, d]
    exposure_stops = 0.5        # exposure_s * 2**u, u uniform in [-stops, stops]
    iso_choices = []            # empty: sensor.iso; else one is drawn uniformly
    crop_scale = [0.7, 1.0]     # crop side / largest centred crop with the film's aspect, uniform

    [split]                     # per source image (never one image in two splits), seeded
    train = 0.8
    val = 0.1
    test = 0.1
    seed = 7

Relative paths are resolved against the current working folder when the job starts and stored
absolute in ``OUT/job.json`` and in every manifest record.

Only the *content* keys (everything except ``job.output``) define the dataset: a rerun into the same
OUT must use the same content, or it is refused (see :func:`content_dict`). How the job runs
(executor, worker count, Ray address) is given on the command line and never changes the output.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

from simcapture.io import sha256_json

__all__ = [
    "RENDER_METHODS",
    "ConfigError",
    "JobConfig",
    "SourcesConfig",
    "RenderConfig",
    "SensorConfig",
    "VariationsConfig",
    "SplitConfig",
    "DatasetConfig",
    "load_config",
    "config_from_dict",
    "content_dict",
    "content_sha256",
]

#: Render methods understood by :mod:`simcapture.dataset.renderers` (see its registry).
RENDER_METHODS = ("trace", "fast", "analytic")


class ConfigError(ValueError):
    """An invalid dataset configuration: names the table.key, the value and what was expected."""


@dataclass(frozen=True)
class JobConfig:
    output: str = "out/dataset"
    seed: int = 0
    repeats: int = 1

    def validate(self) -> None:
        if not self.output:
            raise ConfigError("job.output: empty; expected the dataset's output folder")
        if self.repeats < 1:
            raise ConfigError(f"job.repeats: got {self.repeats}, expected an integer >= 1")
        if not 0 <= self.seed < 2**63:
            raise ConfigError(f"job.seed: got {self.seed}, expected 0 <= seed < 2**63")


@dataclass(frozen=True)
class SourcesConfig:
    images: tuple[str, ...] = ("skimage",)
    min_size_px: int = 16

    def validate(self) -> None:
        if not self.images:
            raise ConfigError("sources.images: empty; expected 'skimage', folders, globs or files")
        if self.min_size_px < 2:
            raise ConfigError(f"sources.min_size_px: got {self.min_size_px}, expected >= 2")


@dataclass(frozen=True)
class RenderConfig:
    method: str = "trace"
    scenes: tuple[str, ...] = ("scenes/lcd.xml",)
    lenses: tuple[str, ...] = ("peng2019_3mm_folded",)
    spp: int = 16
    bands: str = ""
    film_width_px: int = 48
    film_height_px: int = 32
    defines: dict[str, str] = field(default_factory=dict)
    psf: bool = True

    def validate(self) -> None:
        if self.method not in RENDER_METHODS:
            raise ConfigError(f"render.method: got {self.method!r}, expected one of {list(RENDER_METHODS)}")
        if not self.scenes:
            raise ConfigError("render.scenes: empty; expected at least one scene file")
        if not self.lenses:
            raise ConfigError("render.lenses: empty; expected at least one lens preset name")
        for name in ("spp", "film_width_px", "film_height_px"):
            if getattr(self, name) < 1:
                raise ConfigError(f"render.{name}: got {getattr(self, name)}, expected an integer >= 1")
        for k, v in self.defines.items():
            if not isinstance(v, (str, int, float, bool)):
                raise ConfigError(f"render.defines.{k}: got {v!r}, expected a string or number")


@dataclass(frozen=True)
class SensorConfig:
    exposure_s: float = 1.0 / 30.0
    iso: float = 50.0
    noise: bool = True

    def validate(self) -> None:
        if not self.exposure_s > 0:
            raise ConfigError(f"sensor.exposure_s: got {self.exposure_s}, expected > 0")
        if not self.iso > 0:
            raise ConfigError(f"sensor.iso: got {self.iso}, expected > 0")


@dataclass(frozen=True)
class VariationsConfig:
    shift_mm: float = 0.0
    rotation_deg: float = 0.0
    yaw_deg: float = 0.0
    distance_mm: float = 0.0
    exposure_stops: float = 0.0
    iso_choices: tuple[float, ...] = ()
    crop_scale: tuple[float, float] = (1.0, 1.0)

    def validate(self) -> None:
        for name in ("shift_mm", "rotation_deg", "yaw_deg", "distance_mm", "exposure_stops"):
            if getattr(self, name) < 0:
                raise ConfigError(f"variations.{name}: got {getattr(self, name)}, expected a half-range >= 0")
        if any(not iso > 0 for iso in self.iso_choices):
            raise ConfigError(f"variations.iso_choices: got {list(self.iso_choices)}, expected positive ISO values")
        lo, hi = self.crop_scale if len(self.crop_scale) == 2 else (None, None)
        if lo is None or not 0 < lo <= hi <= 1:
            raise ConfigError(f"variations.crop_scale: got {list(self.crop_scale)}, expected [lo, hi] with 0 < lo <= hi <= 1")


@dataclass(frozen=True)
class SplitConfig:
    train: float = 0.8
    val: float = 0.1
    test: float = 0.1
    seed: int = 0

    def validate(self) -> None:
        fr = (self.train, self.val, self.test)
        if any(f < 0 for f in fr) or abs(sum(fr) - 1.0) > 1e-9:
            raise ConfigError(f"split: got train={self.train}, val={self.val}, test={self.test}; "
                              "expected non-negative fractions that sum to 1")


@dataclass(frozen=True)
class DatasetConfig:
    job: JobConfig = field(default_factory=JobConfig)
    sources: SourcesConfig = field(default_factory=SourcesConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    variations: VariationsConfig = field(default_factory=VariationsConfig)
    split: SplitConfig = field(default_factory=SplitConfig)

    def validate(self) -> "DatasetConfig":
        for f in dataclasses.fields(self):
            getattr(self, f.name).validate()
        return self


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against a dataclass field's type hint; int is accepted for float; lists become tuples."""
    origin = getattr(hint, "__origin__", None)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: got {value!r}, expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: got {value!r}, expected an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: got {value!r}, expected a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: got {value!r}, expected a string")
        return value
    if origin is tuple:
        if isinstance(value, str) and hint.__args__[0] is str:
            value = [value]  # images = "skimage" is accepted for ["skimage"]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: got {value!r}, expected a list")
        return tuple(_coerce(v, hint.__args__[0], f"{where}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: got {value!r}, expected a table")
        return {str(k): v for k, v in value.items()}
    raise TypeError(f"unsupported config field type {hint!r} at {where}")  # programming error


def _section(cls, table: Any, name: str):
    if not isinstance(table, dict):
        raise ConfigError(f"[{name}]: expected a table, got {table!r}")
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise ConfigError(f"[{name}]: unknown key(s) {unknown}; valid keys are {names}")
    return cls(**{k: _coerce(v, hints[k], f"{name}.{k}") for k, v in table.items()})


def config_from_dict(data: dict) -> DatasetConfig:
    """Build and validate a :class:`DatasetConfig` from a parsed TOML document (or :func:`content_dict`)."""
    hints = get_type_hints(DatasetConfig)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        raise ConfigError(f"unknown table(s) {unknown}; valid tables are {sorted(hints)}")
    return DatasetConfig(**{k: _section(hints[k], v, k) for k, v in data.items()}).validate()


def load_config(path: str | Path) -> DatasetConfig:
    """Read and validate a dataset configuration file (TOML).

    Raises
    ------
    ConfigError
        For a missing file, invalid TOML, an unknown table or key, or a value out of range.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {exc}") from None
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _plain(obj: Any) -> Any:
    if isinstance(obj, tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in sorted(obj.items())}
    return obj


def content_dict(cfg: DatasetConfig) -> dict:
    """The part of a config that defines the dataset's content (everything but ``job.output``), as plain data."""
    out = {f.name: {k: _plain(v) for k, v in dataclasses.asdict(getattr(cfg, f.name)).items()}
           for f in dataclasses.fields(cfg)}
    out["job"].pop("output")
    if out["render"].get("psf") is True:
        # the default: left out, so datasets made before the key existed keep their content hash
        out["render"].pop("psf")
    return out


def content_sha256(cfg: DatasetConfig) -> str:
    """sha256 of :func:`content_dict` in canonical JSON: equal for configs that make the same dataset."""
    return sha256_json(content_dict(cfg))
