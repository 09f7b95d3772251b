"""Reading the dataset layout (docs/ARCHITECTURE.md, "Dataset layout") for training and evaluation.

``OUT/manifest.jsonl`` holds one JSON record per line; the last record of a ``sample_id`` wins (in
the position where that sample was first seen) and only ``status == "done"`` records are used. A
torn (unparsable) *last* line, which a job killed mid-append leaves, is ignored with a warning
(docs/ARCHITECTURE.md); an unparsable line elsewhere is an error. The parsing is simcapture's
(:func:`simcapture.dataset.manifest.read_manifest`). Each sample folder has ``capture_rgb.exr`` (linear
camera RGB after the ISP) and ``gt_rgb.exr`` (aligned ground truth on the same grid).

:class:`CaptureDataset` yields ``(capture, gt)`` pairs as float32 tensors ``(3, h, w)`` in linear
units with the paper's augmentation (Peng et al. 2019, Sec. 6): random crops (512² in the paper),
horizontal/vertical flips and additive Gaussian noise σ = 0.003 on the capture, in linear space.

Randomness is a pure function of ``(seed, epoch, index)`` (``np.random.default_rng``), so a
training run resumed at a given step sees exactly the crops and noise it would have seen.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

__all__ = ["DatasetError", "Sample", "read_manifest", "split_leaks", "source_key", "load_sample", "CaptureDataset", "BatchStream",
           "StreamSampler", "stream_loader", "collate", "CAPTURE_FILE", "GT_FILE"]

CAPTURE_FILE = "capture_rgb.exr"
GT_FILE = "gt_rgb.exr"


class DatasetError(ValueError):
    """A dataset folder, manifest or image that does not follow the layout."""


@dataclass(frozen=True)
class Sample:
    """One full-frame sample: linear RGB arrays (H, W, 3) float32 and its manifest record."""

    sample_id: str
    split: str
    capture: np.ndarray
    gt: np.ndarray
    record: dict


def read_manifest(root: str | Path) -> dict[str, dict]:
    """The manifest's records keyed by ``sample_id`` (last record wins), in first-seen order.

    A torn last line is ignored (:class:`UserWarning`); any other unparsable line raises
    :class:`DatasetError`."""
    import warnings

    from simcapture.dataset.manifest import latest_records
    from simcapture.dataset.manifest import read_manifest as _read_lines

    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"data folder {str(root)!r} does not exist")
    path = root / "manifest.jsonl"
    if not path.is_file():
        raise DatasetError(
            f"data folder {str(root)!r} has no manifest.jsonl: expected the dataset layout of "
            f"docs/ARCHITECTURE.md (OUT/manifest.jsonl + OUT/samples/<id>/), e.g. from "
            f"'python -m simcapture.dataset generate' or 'python -m recon.synthetic'")
    lines, problems = _read_lines(path)
    torn = [p for p in problems if p.startswith("torn last line")]
    bad = [p for p in problems if not p.startswith("torn last line")]
    if bad:
        raise DatasetError(f"{str(path)!r}: {bad[0]}" + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else "")
                           + "; a record needs a 'sample_id' field and one whole JSON object per line")
    for p in torn:
        warnings.warn(f"ignoring the {p} (a job killed during an append)", UserWarning, stacklevel=2)
    return latest_records(lines)


def source_key(record: dict) -> str:
    """What identifies a record's source image: its ``sha256`` (simcapture's job and
    recon.synthetic both record one), else its path or name."""
    src = record.get("source") or {}
    if isinstance(src, dict):
        return str(src.get("sha256") or src.get("path") or src.get("image") or "")
    return str(src)


def split_leaks(records) -> dict[str, list[str]]:
    """``{source key: [splits]}`` for every source image whose done samples fall in more than one
    split (train/test leakage); empty for a clean set."""
    seen: dict[str, set] = {}
    for r in (records.values() if isinstance(records, dict) else records):
        if r.get("status") == "done" and source_key(r):
            seen.setdefault(source_key(r), set()).add(r.get("split"))
    return {k: sorted(v) for k, v in seen.items() if len(v) > 1}


def _read_rgb(path: Path) -> np.ndarray:
    from simcapture.io import read_exr

    if not path.is_file():
        raise DatasetError(f"image file {str(path)!r} is missing (listed as done in the manifest)")
    ch = read_exr(path)
    if "RGB" not in ch:
        raise DatasetError(f"{str(path)!r} has channels {sorted(ch)}; expected R, G, B")
    img = ch["RGB"]
    bad = int(np.count_nonzero(~np.isfinite(img)))
    if bad:
        raise DatasetError(f"{str(path)!r} contains {bad} NaN/inf values; captures must be finite "
                           f"(re-render the sample or drop it from the manifest)")
    return img


def load_sample(root: str | Path, record: dict) -> Sample:
    """Load one sample's capture and ground truth; check shapes and finiteness."""
    d = Path(root) / "samples" / record["sample_id"]
    cap = _read_rgb(d / CAPTURE_FILE)
    gt = _read_rgb(d / GT_FILE)
    if cap.shape != gt.shape:
        raise DatasetError(f"sample {record['sample_id']!r}: {CAPTURE_FILE} is {cap.shape[:2]} but "
                           f"{GT_FILE} is {gt.shape[:2]}; the ground truth must be on the capture's grid")
    return Sample(record["sample_id"], record.get("split", ""), cap, gt, record)


class CaptureDataset(torch.utils.data.Dataset):
    """``done`` samples of one split, as augmented crops.

    Parameters
    ----------
    root : path
        The dataset folder (with ``manifest.jsonl``).
    split : str
        ``"train"``, ``"val"`` or ``"test"``.
    crop_px : int or None
        Square crop size; None returns the full frame (no crop).
    flips : bool
        Random horizontal and vertical flips (p = 0.5 each).
    noise_sigma : float
        Std of the additive Gaussian noise on the capture (linear units; paper: 0.003). 0 disables.
    seed : int
        Base seed; item ``i`` of epoch ``e`` uses ``default_rng([seed, e, i])``.
    augment : bool
        False: centre crop, no flips, no noise (validation).
    cache : bool
        Keep every loaded frame in RAM (small sets, evaluation). False (what training uses):
        each item reads its frame from disk and keeps only the crop, so memory does not grow
        with the set.

    Items are dicts ``{"capture": (3,h,w), "gt": (3,h,w), "sample_id": str, "origin_yx": (y, x)}``.
    """

    def __init__(self, root, split: str = "train", crop_px: int | None = 128, flips: bool = True,
                 noise_sigma: float = 0.003, seed: int = 0, augment: bool = True, cache: bool = True):
        self.root = Path(root)
        records = read_manifest(self.root)
        done = [r for r in records.values() if r.get("status") == "done"]
        self.records = [r for r in done if r.get("split") == split]
        if not self.records:
            counts = {}
            for r in done:
                counts[r.get("split")] = counts.get(r.get("split"), 0) + 1
            raise DatasetError(f"data folder {str(self.root)!r} has no done samples in split {split!r}; "
                               f"done samples per split: {counts}")
        if crop_px is not None and crop_px < 1:
            raise ValueError(f"crop_px must be a positive size or None, got {crop_px}")
        if not (noise_sigma >= 0 and np.isfinite(noise_sigma)):
            raise ValueError(f"noise_sigma must be finite and >= 0, got {noise_sigma}")
        self.split, self.crop_px, self.flips = split, crop_px, flips
        self.noise_sigma, self.seed, self.augment = float(noise_sigma), int(seed), augment
        self.epoch = 0
        self._cache: dict[int, Sample] = {}
        self._use_cache = cache

    def __len__(self) -> int:
        return len(self.records)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def sample(self, index: int) -> Sample:
        """The full-frame sample ``index`` (cached)."""
        if index in self._cache:
            return self._cache[index]
        s = load_sample(self.root, self.records[index])
        if self.crop_px is not None and min(s.capture.shape[:2]) < self.crop_px:
            raise DatasetError(f"sample {s.sample_id!r} is {s.capture.shape[:2]}, smaller than the crop "
                               f"{self.crop_px}; lower crop_px")
        if self._use_cache:
            self._cache[index] = s
        return s

    def item(self, index: int, epoch: int) -> dict:
        """Item ``index`` as augmented in ``epoch`` (pure function of seed, epoch, index)."""
        s = self.sample(index)
        cap, gt = s.capture, s.gt
        H, W = cap.shape[:2]
        c = self.crop_px
        rng = np.random.default_rng([self.seed, epoch, index])
        if c is None:
            y0 = x0 = 0
            h = w = None
        elif self.augment:
            y0, x0 = int(rng.integers(0, H - c + 1)), int(rng.integers(0, W - c + 1))
        else:
            y0, x0 = (H - c) // 2, (W - c) // 2
        if c is not None:
            cap, gt = cap[y0:y0 + c, x0:x0 + c], gt[y0:y0 + c, x0:x0 + c]
        if self.augment and self.flips:
            if rng.random() < 0.5:
                cap, gt = cap[:, ::-1], gt[:, ::-1]
            if rng.random() < 0.5:
                cap, gt = cap[::-1], gt[::-1]
        cap = np.ascontiguousarray(cap, dtype=np.float32)
        gt = np.ascontiguousarray(gt, dtype=np.float32)
        if self.augment and self.noise_sigma > 0:
            cap = cap + (self.noise_sigma * rng.standard_normal(cap.shape)).astype(np.float32)
        return {"capture": torch.from_numpy(cap).permute(2, 0, 1).contiguous(),
                "gt": torch.from_numpy(gt).permute(2, 0, 1).contiguous(),
                "sample_id": s.sample_id, "origin_yx": (y0, x0)}

    def __getitem__(self, index) -> dict:
        """``dataset[i]`` (current epoch) or ``dataset[(i, epoch)]`` (what :class:`StreamSampler` yields)."""
        if isinstance(index, tuple):
            return self.item(int(index[0]), int(index[1]))
        return self.item(index, self.epoch)


class BatchStream:
    """Deterministic batches over epochs: batch ``b`` holds sample positions ``b*B ... b*B+B-1`` of
    the concatenation of per-epoch permutations ``default_rng([seed, epoch]).permutation(N)``.

    The training state is just the number of batches drawn, so resuming is exact.
    """

    def __init__(self, dataset: CaptureDataset, batch_size: int, seed: int = 0):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.dataset, self.batch_size, self.seed = dataset, int(batch_size), int(seed)
        self._perm: dict[int, np.ndarray] = {}

    def _permutation(self, epoch: int) -> np.ndarray:
        if epoch not in self._perm:
            self._perm = {epoch: np.random.default_rng([self.seed, 7919, epoch]).permutation(len(self.dataset))}
        return self._perm[epoch]

    def indices(self, b: int) -> list[tuple[int, int]]:
        """``[(sample index, epoch), ...]`` of batch ``b``."""
        N = len(self.dataset)
        return [(int(self._permutation(pos // N)[pos % N]), pos // N)
                for pos in range(b * self.batch_size, (b + 1) * self.batch_size)]

    def batch(self, b: int) -> dict:
        return collate([self.dataset.item(i, e) for i, e in self.indices(b)])


def collate(items: list[dict]) -> dict:
    """Stack items into a batch ``{"capture": (B,3,h,w), "gt": ..., "sample_id": [...]}``."""
    return {"capture": torch.stack([it["capture"] for it in items]),
            "gt": torch.stack([it["gt"] for it in items]),
            "sample_id": [it["sample_id"] for it in items]}


class StreamSampler(torch.utils.data.Sampler):
    """Batch sampler for :class:`torch.utils.data.DataLoader`: the batches of a :class:`BatchStream`
    from ``start`` on, endless; with ``world > 1`` each rank takes its contiguous share
    ``[rank·B/world, (rank+1)·B/world)`` of every global batch (DDP: the ranks' shares together are
    the single-process batch)."""

    def __init__(self, stream: BatchStream, start: int = 0, rank: int = 0, world: int = 1):
        if stream.batch_size % world:
            raise ValueError(f"batch size {stream.batch_size} is not divisible by the world size {world}")
        self.stream, self.start, self.rank, self.world = stream, int(start), int(rank), int(world)

    def __iter__(self):
        b = self.start
        k = self.stream.batch_size // self.world
        while True:
            yield self.stream.indices(b)[self.rank * k:(self.rank + 1) * k]
            b += 1

    def __len__(self):  # endless; DataLoader only needs it for len()
        return 2**62


def stream_loader(stream: BatchStream, start: int = 0, workers: int = 0, prefetch: int = 2, rank: int = 0,
                  world: int = 1, pin_memory: bool = False) -> torch.utils.data.DataLoader:
    """A DataLoader that streams ``stream``'s batches from disk from batch ``start`` on (workers
    read and crop frames; nothing is cached, so memory is bounded by the batches in flight:
    ``workers x prefetch`` batches plus one frame per worker, independent of the set size)."""
    # own generator: creating the iterator must not draw from the global torch RNG (exact resume)
    kw = dict(num_workers=workers, collate_fn=collate, pin_memory=pin_memory, generator=torch.Generator().manual_seed(0))
    if workers > 0:
        kw.update(prefetch_factor=prefetch, persistent_workers=True)
    return torch.utils.data.DataLoader(stream.dataset, batch_sampler=StreamSampler(stream, start, rank, world), **kw)
