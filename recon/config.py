"""Training configuration: TOML files -> frozen dataclasses, unknown keys rejected.

Sections: ``[run]``, ``[data]``, ``[generator]``, ``[critic]``, ``[loss]``, ``[optim]`` and the top-level
``method`` ("unet" | "pix2pix" | "gan"). Defaults are the paper's settings (shared/DESIGN.md):
Adam 1e-4, betas (0.5, 0.999), batch 8, 512² crops, σ = 0.003, 64-channel 6-down U-Net. Relative
paths in the file are relative to the working directory.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["RunConfig", "DataConfig", "GeneratorConfig", "CriticConfig", "LossConfig", "OptimConfig",
           "TrainConfig", "load_config", "config_from_dict", "METHODS"]

METHODS = ("unet", "pix2pix", "gan")


@dataclass(frozen=True)
class RunConfig:
    name: str = "run"
    out_dir: str = "out/recon/run"
    seed: int = 0
    steps: int = 25250            # paper: 100 + 150 decay epochs of ~101 steps (810 pairs / batch 8)
    device: str = "auto"          # "auto" | "cpu" | "cuda"
    num_threads: int = 2
    log_every: int = 10
    val_every: int = 500
    ckpt_every: int = 500
    val_max_samples: int = 8
    progress: bool = True
    amp: str = "off"              # "off" | "bf16" | "fp16" (fp16: CUDA only, with a gradient scaler)
    allow_random_vgg: bool = False


@dataclass(frozen=True)
class DataConfig:
    root: str = ""
    crop_px: int = 512
    batch_size: int = 8
    noise_sigma: float = 0.003
    flips: bool = True
    val_split: str = "val"
    workers: int = 0              # DataLoader worker processes (0: load in the training process)
    prefetch: int = 2             # batches each worker loads ahead


@dataclass(frozen=True)
class GeneratorConfig:
    arch: str = "ours"            # "ours" (UNetGenerator) | "paper" (PaperUNetGenerator, the released network)
    inference_dropout: bool = False
    base_channels: int = 64
    depth: int = 6
    max_channels: int = 512
    norm: str = "instance"
    dropout: float = 0.5
    n_dropout: int = 2
    residual: bool = True
    zero_init_output: bool = True


@dataclass(frozen=True)
class CriticConfig:
    arch: str = "ours"            # "ours" | "paper" (released NLayerDiscriminator: padding 2, N(0, 0.02))
    base_channels: int = 64
    n_layers: int = 3
    norm: str = "instance"
    conditional: bool = False


@dataclass(frozen=True)
class LossConfig:
    l1: float = 0.0
    l2: float = 0.0
    perceptual: float = 0.0
    perceptual_layers: tuple[str, ...] = ("conv3_3",)
    perceptual_variant: str = "ours"   # "ours" | "paper" (conv3_3 before ReLU, [-1, 1] unnormalised, batch Gram)
    gram_weight: float = 1.0
    vgg_weights: str = ""
    adversarial: float = 1.0
    gp_weight: float = 10.0
    n_critic: int = 5
    critic_batches: str = "fresh"      # "fresh": a new batch per critic step and for G; "shared": one batch per G step (released)


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 1e-4
    betas: tuple[float, float] = (0.5, 0.999)
    critic_lr: float = 1e-4
    decay_start: int = 10100      # linear decay to 0 from this step to run.steps


@dataclass(frozen=True)
class TrainConfig:
    method: str = "unet"
    run: RunConfig = field(default_factory=RunConfig)
    data: DataConfig = field(default_factory=DataConfig)
    generator: GeneratorConfig = field(default_factory=GeneratorConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.method == "unet" and not (self.loss.l1 or self.loss.l2 or self.loss.perceptual):
            raise ValueError("method 'unet' needs a content loss: set loss.l1, loss.l2 or loss.perceptual > 0")
        if self.run.steps < 1 or self.data.batch_size < 1:
            raise ValueError("run.steps and data.batch_size must be >= 1")
        if self.run.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"run.device must be 'auto', 'cpu' or 'cuda', got {self.run.device!r}")
        for name, v, ok in (("generator.arch", self.generator.arch, ("ours", "paper")),
                            ("critic.arch", self.critic.arch, ("ours", "paper")),
                            ("loss.perceptual_variant", self.loss.perceptual_variant, ("ours", "paper")),
                            ("loss.critic_batches", self.loss.critic_batches, ("fresh", "shared")),
                            ("run.amp", self.run.amp, ("off", "bf16", "fp16"))):
            if v not in ok:
                raise ValueError(f"{name} must be one of {ok}, got {v!r}")
        depth = 6 if self.generator.arch == "paper" else self.generator.depth
        if self.generator.arch == "paper" and self.data.crop_px < 128:
            raise ValueError(f"generator.arch 'paper' needs data.crop_px >= 128, got {self.data.crop_px}")
        if self.data.crop_px % (2 ** depth):
            raise ValueError(f"data.crop_px {self.data.crop_px} must be a multiple of 2**generator.depth = {2 ** depth}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _build(cls, d: dict, where: str):
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in [{where}]; valid: {sorted(names)}")
    kw = {}
    for k, v in d.items():
        if isinstance(v, list):
            v = tuple(v)
        kw[k] = v
    return cls(**kw)


def config_from_dict(d: dict) -> TrainConfig:
    d = dict(d)
    sections = {"run": RunConfig, "data": DataConfig, "generator": GeneratorConfig, "critic": CriticConfig,
                "loss": LossConfig, "optim": OptimConfig}
    unknown = sorted(set(d) - set(sections) - {"method"})
    if unknown:
        raise ValueError(f"unknown top-level key(s) {unknown}; valid: ['method'] + {sorted(sections)}")
    kw = {name: _build(cls, d.get(name, {}), name) for name, cls in sections.items()}
    return TrainConfig(method=d.get("method", "unet"), **kw)


def load_config(path: str | Path, overrides: dict | None = None) -> TrainConfig:
    """Read a TOML config; ``overrides`` = {"section.key": value} applied on top."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {str(path)!r} does not exist")
    try:
        d = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config {str(path)!r} is not valid TOML: {exc}") from None
    for key, value in (overrides or {}).items():
        sec, _, k = key.partition(".")
        if not k:
            d[sec] = value
        else:
            d.setdefault(sec, {})[k] = value
    return config_from_dict(d)
