"""Training checkpoints: one ``torch.save`` dict, written atomically (temp name + rename).

Contents (``format = "recon-checkpoint/1"``): ``arch`` (method, generator and critic constructor
arguments: enough to rebuild the networks), ``config`` (the whole training config), ``step``,
``batches_drawn`` (the data stream position), ``models``/``optimizers``/``schedulers`` state dicts and
the torch RNG states (CPU, and CUDA where used). Loaded with ``weights_only=True``.
"""

from __future__ import annotations

from pathlib import Path

import torch

__all__ = ["CheckpointError", "FORMAT", "save_checkpoint", "load_checkpoint", "load_generator", "check_arch"]

FORMAT = "recon-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that is unreadable, not ours, or for another architecture."""


def save_checkpoint(path: str | Path, payload: dict) -> Path:
    from simcapture.io import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **payload}, tmp)
    return path


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read as a torch file: {exc}") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"{str(path)!r} is not a recon checkpoint (expected format {FORMAT!r}, "
                              f"got {ck.get('format') if isinstance(ck, dict) else type(ck).__name__!r})")
    return ck


def check_arch(saved: dict, wanted: dict, path) -> None:
    """Raise if the architecture a checkpoint was written for differs from ``wanted``."""
    diffs = []
    for part in sorted(set(saved) | set(wanted)):
        a, b = saved.get(part), wanted.get(part)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [f"{part}.{k}: checkpoint {a.get(k)!r} vs config {b.get(k)!r}"
                      for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif a != b:
            diffs.append(f"{part}: checkpoint {a!r} vs config {b!r}")
    if diffs:
        raise CheckpointError(f"checkpoint {str(path)!r} is for another architecture: " + "; ".join(diffs)
                              + ". Use a fresh out_dir (or --restart) for a new architecture.")


def load_state(module: torch.nn.Module, state: dict, what: str, path) -> None:
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise CheckpointError(f"checkpoint {str(path)!r}: the {what} weights do not fit this architecture "
                              f"({' '.join(first[:3])[:400]})") from None


def load_generator(path: str | Path, map_location="cpu"):
    """Rebuild the generator a checkpoint was trained with and load its weights (eval mode)."""
    from .models.unet import PaperUNetGenerator, UNetGenerator

    ck = load_checkpoint(path, map_location)
    arch = ck.get("arch", {})
    if "generator" not in arch or "generator" not in ck.get("models", {}):
        raise CheckpointError(f"checkpoint {str(path)!r} has no generator")
    try:
        gcfg = dict(arch["generator"])
        if gcfg.pop("arch", "ours") == "paper":
            g = PaperUNetGenerator(dropout=gcfg.get("dropout", 0.5), inference_dropout=gcfg.get("inference_dropout", False))
        else:
            g = UNetGenerator(**gcfg)
    except TypeError as exc:
        raise CheckpointError(f"checkpoint {str(path)!r}: unknown generator arguments ({exc})") from None
    load_state(g, ck["models"]["generator"], "generator", path)
    g.eval()
    return g, ck
