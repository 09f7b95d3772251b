"""The job's plan: which samples exist, their split, and each sample's random parameters.

Everything here is a pure function of the (resolved) configuration and the source files' bytes, so
the plan, and hence every output, is the same whatever the executor, worker count or order of
completion:

- Samples enumerate ``sources x scenes x lenses x repeats`` in sorted order; ``sample_id`` is the
  zero-padded index plus the source's file stem (readable, unique within the job).
- The **split** is decided per source image, so that the captures of one image (other lenses,
  repeats) never land in two splits: sources are ordered by ``sha256(split.seed, source sha256)``
  and the first ``round(n*val)`` go to val, the next ``round(n*test)`` to test, the rest to train.
  The counts are exact, and a change of seed reshuffles them.
- Each sample's **variations** come from ``numpy.random.default_rng(SeedSequence([job.seed,
  key(sample_id)]))``, with every variable always drawn in a fixed order (switching one variation
  on or off leaves the others' values unchanged). The render/noise seed is drawn the same way.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import DatasetConfig
from .sources import SourceFile

__all__ = ["SPLITS", "SampleSpec", "assign_splits", "sample_rng", "draw_variations", "session_call", "plan_samples"]

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SampleSpec:
    """One planned sample: everything a worker needs (and what its manifest record repeats)."""

    sample_id: str
    index: int
    split: str
    source: dict                 # {"path", "bytes", "sha256"}
    params: dict                 # method, scene, lens, defines, overrides, crop (see draw_variations)
    seed: int                    # render / sensor-noise seed
    session_key: tuple = field(compare=False, default=())


def _slug(text: str, maxlen: int = 40) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)[:maxlen].strip("._") or "img"


def _key64(*parts: str) -> int:
    return int.from_bytes(hashlib.sha256("\x1f".join(parts).encode()).digest()[:8], "little")


def assign_splits(source_keys: list[str], train: float, val: float, test: float, seed: int) -> dict[str, str]:
    """Deterministic split of source keys (sha256 of their bytes, or their path) into train/val/test.

    Returns ``{key: split}``; identical keys (duplicate images) share a split by construction.
    """
    keys = sorted(set(source_keys))
    order = sorted(keys, key=lambda k: hashlib.sha256(f"{seed}:{k}".encode()).hexdigest())
    n = len(keys)
    n_val = int(round(n * val))
    n_test = min(int(round(n * test)), n - n_val)
    out = {}
    for i, k in enumerate(order):
        out[k] = "val" if i < n_val else "test" if i < n_val + n_test else "train"
    return out


def sample_rng(job_seed: int, sample_id: str) -> np.random.Generator:
    """The RNG of one sample: keyed by the job seed and the sample id only."""
    return np.random.default_rng(np.random.SeedSequence([job_seed, _key64(sample_id)]))


def draw_variations(cfg: DatasetConfig, sample_id: str) -> tuple[dict, dict, int]:
    """Draw one sample's overrides, crop fractions and seed.

    Returns
    -------
    variation : dict
        ``exposure_s``, ``iso``, ``noise``, ``display_shift_mm`` [x, y], ``display_rotation_deg``
        (roll about the optical axis), ``display_yaw_deg`` (about +y), ``display_distance_offset_mm``
        (how they reach the renderer: :func:`session_call`).
    crop : dict
        ``{"scale", "u", "v"}``: see :func:`simcapture.dataset.sources.crop_box`.
    seed : int
        Render and sensor-noise seed, ``0 <= seed < 2**31``.
    """
    v, s = cfg.variations, cfg.sensor
    rng = sample_rng(cfg.job.seed, sample_id)
    d = rng.uniform(-1.0, 1.0, size=6)          # shift x, shift y, roll, distance, exposure stops, yaw
    iso_u = rng.uniform()
    crop_u = rng.uniform(size=3)                 # scale, u, v
    seed = int(rng.integers(0, 2**31 - 1))
    iso = s.iso if not v.iso_choices else v.iso_choices[min(int(iso_u * len(v.iso_choices)), len(v.iso_choices) - 1)]
    overrides = {
        "exposure_s": float(s.exposure_s * 2.0 ** (v.exposure_stops * d[4])),
        "iso": float(iso),
        "noise": bool(s.noise),
        "display_shift_mm": [float(v.shift_mm * d[0]), float(v.shift_mm * d[1])],
        "display_rotation_deg": float(v.rotation_deg * d[2]),
        "display_yaw_deg": float(v.yaw_deg * d[5]),
        "display_distance_offset_mm": float(v.distance_mm * d[3]),
    }
    lo, hi = v.crop_scale
    crop = {"scale": float(lo + (hi - lo) * crop_u[0]), "u": float(crop_u[1]), "v": float(crop_u[2])}
    return overrides, crop, seed


#: What CaptureSession.capture accepts per sample without reloading (render.session.PER_CAPTURE_OVERRIDES).
_SESSION_OVERRIDES = ("exposure_s", "iso")
#: Display pose (scene parameters of simcapture.render.params): absolute values, need a new session.
_POSE_PARAMS = ("display_x", "display_y", "display_roll", "display_yaw", "display_distance")


def _scene_base(scene: str, defines: dict[str, str]) -> dict[str, float]:
    from simcapture.render.params import read_defaults

    vals = dict(read_defaults(scene))
    vals.update(defines)
    return {k: float(vals.get(k, 0.0)) for k in _POSE_PARAMS}


def session_call(method: str, scene: str, defines: dict[str, str], variation: dict,
                 base: dict[str, float] | None = None) -> tuple[dict, dict]:
    """Split one sample's drawn variation into ``(session defines, capture overrides)`` for ``method``.

    ``analytic`` takes the whole variation per capture. ``trace``/``fast`` take exposure and ISO per
    capture; the display pose becomes scene parameters (``display_x``, ``display_y``,
    ``display_roll``, ``display_yaw``, ``display_distance``: the scene's values plus the drawn
    offsets), and ``sensor.noise = false`` the parameter ``noise = none``. Those need a session of
    their own: with a non-zero pose variation every sample loads its own scene.
    """
    if method == "analytic":
        return dict(defines), dict(variation)
    out = dict(defines)
    if not variation.get("noise", True):
        out["noise"] = "none"
    dx, dy = variation.get("display_shift_mm", (0.0, 0.0))
    pose = {"display_x": dx, "display_y": dy, "display_roll": variation.get("display_rotation_deg", 0.0),
            "display_yaw": variation.get("display_yaw_deg", 0.0),
            "display_distance": variation.get("display_distance_offset_mm", 0.0)}
    if any(pose.values()):
        base = base if base is not None else _scene_base(scene, defines)
        for k, off in pose.items():
            if off:
                out[k] = repr(base[k] + float(off))
    return out, {k: variation[k] for k in _SESSION_OVERRIDES if k in variation}


def plan_samples(cfg: DatasetConfig, sources: list[SourceFile], scene_hashes: dict[str, str] | None = None) -> list[SampleSpec]:
    """All samples of a (path-resolved) configuration, in a fixed order grouped by render session."""
    r = cfg.render
    keys = {src.path: (src.sha256 or f"path:{src.path}") for src in sources}
    splits = assign_splits(list(keys.values()), cfg.split.train, cfg.split.val, cfg.split.test, cfg.split.seed)
    defines_base = {str(k): str(v) for k, v in sorted(r.defines.items())}
    specs = []
    index = 0
    # Session-major order: a worker that gets consecutive samples keeps one session loaded.
    for scene in r.scenes:
        for lens in r.lenses:
            lens_defines = dict(defines_base, lens=lens, spp=str(r.spp), resolution=f"{r.film_width_px}x{r.film_height_px}")
            if r.bands:
                lens_defines["bands"] = r.bands
            base = None
            v = cfg.variations
            if r.method != "analytic" and any((v.shift_mm, v.rotation_deg, v.yaw_deg, v.distance_mm)):
                base = _scene_base(scene, lens_defines)
            for src in sources:
                for rep in range(cfg.job.repeats):
                    sample_id = f"{index:06d}-{_slug(Path(src.path).stem)}"
                    variation, crop, seed = draw_variations(cfg, sample_id)
                    defines, overrides = session_call(r.method, scene, lens_defines, variation, base)
                    params = {
                        "method": r.method,
                        "scene": scene,
                        "scene_sha256": (scene_hashes or {}).get(scene),
                        "lens": lens,
                        "defines": defines,
                        "overrides": overrides,
                        "variation": variation,
                        "crop": crop,
                        "film_aspect": r.film_width_px / r.film_height_px,
                        "min_size_px": cfg.sources.min_size_px,
                        "repeat": rep,
                    }
                    specs.append(SampleSpec(sample_id, index, splits[keys[src.path]], src.to_dict(), params, seed,
                                            session_key=(r.method, scene, tuple(sorted(defines.items())))))
                    index += 1
    return specs
