"""A small synthetic capture set in the dataset layout, for developing and testing ``recon``.

Until the simulated 3 mm lens set exists, this writes the layout of docs/ARCHITECTURE.md
("Dataset layout") from the colour images that ship with scikit-image:

1. crop a random window (random scale 0.35-1) of a source image, decode sRGB -> linear (the
   monitor shows sRGB-encoded images), scale by a random exposure: the aligned ground truth;
   Each source image belongs to one split only (train, val and test draw from disjoint groups of
   :data:`SOURCE_IMAGES`, sized in proportion to the splits' sample counts, at least one each), so
   no test crop shares a source with a training crop;
2. blur with the spatially varying thin-plate-like PSF of :mod:`recon.psfmap` (peak + tail,
   varying with field radius, optical centre at the frame centre); the window is cut with a
   margin so the blur sees real content beyond the frame edge, not padding;
3. add signal-dependent Gaussian noise, variance ``read_sigma**2 + shot_gain * signal`` (a
   Poisson-Gaussian sensor in its Gaussian approximation, in normalised linear units).

CLI: ``python -m recon.synthetic OUT [--train 32 --val 0 --test 8 --size 128 --seed 0]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .color import srgb_decode, srgb_encode
from .psfmap import PSFMap, ThinPlateLikePSF, apply_psf_map, make_psf_map, write_psf_map

__all__ = ["SyntheticConfig", "make_synthetic_dataset", "SOURCE_IMAGES", "file_record", "split_sources"]

#: colour images bundled with scikit-image (no download).
SOURCE_IMAGES = ("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry", "hubble_deep_field", "retina",
                 "stereo_motorcycle")


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of :func:`make_synthetic_dataset` (linear units: 1 = white)."""

    n_train: int = 32
    n_val: int = 0
    n_test: int = 8
    size_px: int = 128
    seed: int = 0
    read_sigma: float = 0.008
    shot_gain: float = 2e-4
    exposure_range: tuple[float, float] = (0.7, 1.0)
    scale_range: tuple[float, float] = (0.35, 1.0)
    n_psf_radii: int = 5
    psf: ThinPlateLikePSF = field(default_factory=ThinPlateLikePSF)
    sources: tuple[str, ...] = SOURCE_IMAGES

    def __post_init__(self):
        if min(self.n_train, self.n_val, self.n_test) < 0 or self.n_train + self.n_val + self.n_test == 0:
            raise ValueError("SyntheticConfig: sample counts must be >= 0 and not all 0")
        if self.size_px < 16:
            raise ValueError(f"SyntheticConfig: size_px must be >= 16, got {self.size_px}")


def split_sources(sources: tuple[str, ...], counts: dict[str, int], seed: int) -> dict[str, tuple[str, ...]]:
    """Disjoint groups of ``sources`` for the splits with samples: sizes in proportion to
    ``counts`` (largest remainder), at least one source per split; the assignment is a seeded
    permutation. Raises ValueError when there are fewer sources than non-empty splits."""
    active = [k for k in ("train", "val", "test") if counts.get(k, 0) > 0]
    if len(sources) < len(active):
        raise ValueError(f"{len(sources)} source image(s) cannot fill {len(active)} disjoint splits {active}; "
                         f"give more sources or fewer splits")
    order = [sources[i] for i in np.random.default_rng([seed, 104729]).permutation(len(sources))]
    spare = len(sources) - len(active)
    total = sum(counts[k] for k in active)
    quota = {k: spare * counts[k] / total for k in active}
    n = {k: 1 + int(quota[k]) for k in active}
    for k in sorted(active, key=lambda k: quota[k] - int(quota[k]), reverse=True)[: len(sources) - sum(n.values())]:
        n[k] += 1
    out, i = {}, 0
    for k in active:
        out[k] = tuple(order[i:i + n[k]])
        i += n[k]
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_record(path: Path) -> dict:
    """``{"bytes": n, "sha256": hex}`` of a file, as in the manifest's ``files`` field."""
    return {"bytes": path.stat().st_size, "sha256": _sha256(path)}


def _load_source(name: str) -> np.ndarray:
    import skimage.data

    img = getattr(skimage.data, name)()
    if isinstance(img, tuple):             # stereo_motorcycle: (left, right, disparity); the left view
        img = img[0]
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"source image {name!r} is not an RGB image (shape {img.shape})")
    return img[..., :3].astype(np.float64) / 255.0


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def _config_toml(cfg: SyntheticConfig) -> str:
    d = asdict(cfg)
    psf = d.pop("psf")
    lines = ["# recon.synthetic: synthetic thin-plate-like captures", "[synthetic]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in d.items()]
    lines += ["", "[synthetic.psf]"] + [f"{k} = {_toml_value(v)}" for k, v in psf.items()]
    return "\n".join(lines) + "\n"


def make_synthetic_dataset(out: str | Path, cfg: SyntheticConfig = SyntheticConfig()) -> Path:
    """Write a synthetic capture set to ``out`` in the dataset layout; returns ``out``.

    Writes ``config.toml``, ``manifest.jsonl``, ``psf/`` (the PSF map, see :mod:`recon.psfmap`) and
    ``samples/<id>/{capture_rgb.exr, gt_rgb.exr, capture.png, gt.png, capture.json}``. The output is a
    pure function of ``cfg`` (seeded per sample: ``default_rng([seed, sample_index])``).
    """
    from skimage.transform import rescale

    from simcapture.io import atomic_path, write_exr, write_json, write_png

    out = Path(out)
    S = cfg.size_px
    psf_map = make_psf_map((S, S), cfg.psf, n_radii=cfg.n_psf_radii)
    write_psf_map(out, psf_map, note="recon.synthetic thin-plate-like PSF (peak + disc tail)")
    margin = cfg.psf.size_px
    sources = {name: _load_source(name) for name in cfg.sources}
    splits = ["train"] * cfg.n_train + ["val"] * cfg.n_val + ["test"] * cfg.n_test
    counters = {"train": 0, "val": 0, "test": 0}
    groups = split_sources(tuple(cfg.sources), {"train": cfg.n_train, "val": cfg.n_val, "test": cfg.n_test}, cfg.seed)
    records = []
    for i, split in enumerate(splits):
        t0 = time.perf_counter()
        rng = np.random.default_rng([cfg.seed, i])
        name = groups[split][counters[split] % len(groups[split])]
        src = sources[name]
        scale = rng.uniform(*cfg.scale_range)
        need = S + 2 * margin
        scale = max(scale, need / min(src.shape[:2]))
        img = rescale(src, scale, channel_axis=-1, anti_aliasing=True, order=1) if scale < 0.999 else src
        y0 = int(rng.integers(0, img.shape[0] - need + 1))
        x0 = int(rng.integers(0, img.shape[1] - need + 1))
        window = srgb_decode(img[y0:y0 + need, x0:x0 + need]) * rng.uniform(*cfg.exposure_range)
        # same PSFs and radii as the S x S frame, centre moved to the window's centre (= frame centre)
        big_map = PSFMap(((need - 1) / 2.0, (need - 1) / 2.0), psf_map.field_radius_px, psf_map.psfs)
        blurred = apply_psf_map(window, big_map)[margin:margin + S, margin:margin + S]
        gt = window[margin:margin + S, margin:margin + S]
        var = cfg.read_sigma**2 + cfg.shot_gain * np.clip(blurred, 0, None)
        capture = blurred + np.sqrt(var) * rng.standard_normal(blurred.shape)
        sid = f"{split}_{counters[split]:04d}"
        counters[split] += 1
        d = out / "samples" / sid
        params = {"source_image": name, "scale": scale, "window_xy": [x0, y0], "noise": {
            "read_sigma": cfg.read_sigma, "shot_gain": cfg.shot_gain}}
        write_exr(d / "capture_rgb.exr", capture.astype(np.float32), header={"units": "linear camera RGB, 1 = white"})
        write_exr(d / "gt_rgb.exr", gt.astype(np.float32), header={"units": "linear camera RGB, 1 = white"})
        write_png(d / "capture.png", srgb_encode(capture))
        write_png(d / "gt.png", srgb_encode(gt))
        write_json(d / "capture.json", {"generator": "recon.synthetic", "params": params, "seed": [cfg.seed, i]})
        files = {n: file_record(d / n) for n in ("capture_rgb.exr", "gt_rgb.exr", "capture.png", "gt.png", "capture.json")}
        records.append({
            "sample_id": sid, "split": split,
            "source": {"image": f"skimage.data.{name}", "sha256": hashlib.sha256(sources[name].tobytes()).hexdigest()},
            "params": params, "seed": [cfg.seed, i], "status": "done", "error": None, "files": files,
            "time_s": time.perf_counter() - t0, "mc_rel_error": 0.0,
        })
    with atomic_path(out / "config.toml") as tmp:
        tmp.write_text(_config_toml(cfg))
    with atomic_path(out / "manifest.jsonl") as tmp:
        tmp.write_text("".join(json.dumps(r) + "\n" for r in records))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m recon.synthetic", description=__doc__.split("\n\n")[0])
    p.add_argument("out")
    p.add_argument("--train", type=int, default=32)
    p.add_argument("--val", type=int, default=0)
    p.add_argument("--test", type=int, default=8)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    make_synthetic_dataset(a.out, SyntheticConfig(n_train=a.train, n_val=a.val, n_test=a.test, size_px=a.size, seed=a.seed))
    print(f"wrote {a.train + a.val + a.test} samples to {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
