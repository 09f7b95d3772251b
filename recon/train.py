"""``python -m recon.train CONFIG.toml [--data D] [--out O] [--steps N] [--device cuda] [--restart]``

Methods (``method`` in the config):

- ``unet``: the U-Net generator alone with L1 / L2 (and optionally perceptual) loss;
- ``pix2pix``: U-Net + conditional PatchGAN (vanilla GAN loss, BCE on logits) + λ_L1 L1 (Isola et al. 2017;
  one discriminator step per generator step, D loss halved);
- ``gan``: the paper's GAN: U-Net + PatchGAN critic with WGAN-GP (λ = 10, ``n_critic`` = 5 critic steps
  per generator step) + content loss (VGG19 feature + Gram MSE, weight 10).

Architectures: ``generator.arch`` / ``critic.arch`` / ``loss.perceptual_variant`` = ``"paper"`` is
the released network to the letter (:class:`recon.models.PaperUNetGenerator`,
:func:`recon.models.build_critic`, :class:`recon.models.PerceptualLoss`); ``"ours"`` keeps this
package's variants (configurable depth/width, zero-initialised residual output, ...). The paper
perceptual loss refuses to start on random VGG weights unless ``run.allow_random_vgg`` (CLI
``--allow-random-vgg``).

Critic batches (``loss.critic_batches``): ``"fresh"`` (ours) draws a new batch for each of the
``n_critic`` critic steps and one for G, i.e. ``n_critic + 1`` = 6 batches per generator step
(one data pass per 101/6 ≈ 17 G steps on 810 pairs at batch 8); ``"shared"`` (released) reuses
one batch for the critic steps and G: one data pass per epoch of 101 G steps. Gradient penalty:
per-sample ε and the gradient norm over all of C·H·W (Gulrajani et al. 2017), not the released
code's one α per batch and norm over the channel axis only.

Data: batches stream from disk through a :class:`torch.utils.data.DataLoader`
(:func:`recon.data.stream_loader`; ``data.workers`` processes, ``data.prefetch`` batches ahead,
nothing cached): memory is bounded by the batch, not the set.

GPU: ``run.amp`` = ``bf16`` (autocast, no scaler) or ``fp16`` (autocast + ``torch.amp.GradScaler``,
CUDA only). On CUDA ``torch.backends.cudnn.benchmark = True`` (fixed crop size: cuDNN picks the
fastest kernels; results are not bit-reproducible across runs) and TF32 matmuls are allowed.
Several GPUs: ``torchrun --nproc_per_node=G -m recon.train CONFIG`` runs the same config with DDP
(NCCL on CUDA, gloo on CPU); each rank takes ``batch_size / G`` of every global batch, so the
global batch, the data order and the schedule are those of one process; rank 0 writes logs and
checkpoints.

Outputs in ``run.out_dir``: ``checkpoints/last.pt`` (every ``ckpt_every`` steps and at the end),
``loss.csv`` (every ``log_every`` steps), ``val.csv`` (PSNR/SSIM on the validation split every
``val_every`` steps), ``config.json``. A rerun with the same out_dir resumes from ``last.pt`` exactly:
models, optimizers, LR schedules, torch RNG states, step and the data-stream position are restored,
and the CSV logs are cut back to the checkpoint's step (rows logged after it are redone).
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .checkpoint import CheckpointError, check_arch, load_checkpoint, load_state, save_checkpoint
from .config import TrainConfig, load_config
from .data import BatchStream, CaptureDataset, DatasetError, stream_loader
from .metrics import image_metrics
from .models import PerceptualLoss, gan_bce_loss, wgan_critic_loss, wgan_generator_loss
from .models.critic import build_critic
from .models.unet import build_generator

__all__ = ["Trainer", "train", "main", "resolve_device", "predict"]


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but torch.cuda.is_available() is False (CPU-only torch "
                         "or no GPU); use --device cpu or auto")
    return torch.device(name)


@torch.no_grad()
def predict(generator, capture_hwc: np.ndarray, device=None) -> np.ndarray:
    """Run the generator on one linear (H, W, 3) capture; returns linear (H, W, 3) float64."""
    device = device or next(generator.parameters()).device
    x = torch.as_tensor(np.ascontiguousarray(capture_hwc), dtype=torch.float32).permute(2, 0, 1)[None]
    y = generator.forward_padded(x.to(device) * 2 - 1)
    return ((y[0].permute(1, 2, 0).double().cpu().numpy()) + 1) / 2


class Trainer:
    """Builds networks, optimizers and data from a :class:`TrainConfig`; runs/resumes training."""

    LOSS_KEYS = {"unet": ["loss_g", "l1", "l2", "perceptual"],
                 "pix2pix": ["loss_g", "loss_d", "adv", "l1"],
                 "gan": ["loss_g", "loss_d", "adv", "perceptual", "l1", "wasserstein", "gp"]}

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        torch.set_num_threads(max(1, cfg.run.num_threads))
        L = cfg.loss
        if (L.perceptual > 0 and L.perceptual_variant == "paper" and not L.vgg_weights
                and not cfg.run.allow_random_vgg):
            raise ValueError("the paper's perceptual loss needs the ImageNet VGG19 weights: set loss.vgg_weights to a "
                             "local torchvision-format state dict (features.N.weight), or pass --allow-random-vgg "
                             "(run.allow_random_vgg = true) to train on random VGG features knowingly")
        self.rank, self.world = _init_distributed(cfg.run.device)
        self.device = resolve_device(cfg.run.device)
        if self.world > 1 and self.device.type == "cuda":
            self.device = torch.device("cuda", int(__import__("os").environ.get("LOCAL_RANK", 0)))
            torch.cuda.set_device(self.device)
        if self.device.type == "cuda":
            torch.backends.cudnn.benchmark = True
            torch.backends.cuda.matmul.allow_tf32 = True
            torch.backends.cudnn.allow_tf32 = True
        if cfg.run.amp == "fp16" and self.device.type != "cuda":
            raise ValueError("run.amp 'fp16' needs CUDA (gradient scaling); use 'bf16' or 'off' on CPU")
        self.amp_dtype = {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}[cfg.run.amp]
        self.scaler = torch.amp.GradScaler("cuda") if cfg.run.amp == "fp16" else None
        if not cfg.data.root:
            raise ValueError("data.root is empty: set it in the config or pass --data")
        d = cfg.data
        self.train_set = CaptureDataset(d.root, "train", crop_px=d.crop_px, flips=d.flips,
                                        noise_sigma=d.noise_sigma, seed=cfg.run.seed, cache=False)
        self.stream = BatchStream(self.train_set, d.batch_size, seed=cfg.run.seed)
        self._loader_iter = None
        try:
            self.val_set = CaptureDataset(d.root, d.val_split, crop_px=None, augment=False)
        except DatasetError as exc:
            print(f"[recon.train] no validation: {exc}", file=sys.stderr)
            self.val_set = None
        torch.manual_seed(cfg.run.seed)
        g = cfg.generator
        gkw = dict(dropout=g.dropout, inference_dropout=g.inference_dropout) if g.arch == "paper" else dict(
            base_channels=g.base_channels, depth=g.depth, max_channels=g.max_channels, norm=g.norm, dropout=g.dropout,
            n_dropout=g.n_dropout, residual=g.residual, zero_init_output=g.zero_init_output)
        self.G = build_generator(g.arch, **gkw).to(self.device)
        self.D = None
        if cfg.method in ("pix2pix", "gan"):
            c = cfg.critic
            if c.arch == "paper" and cfg.method == "pix2pix":
                raise ValueError("critic.arch 'paper' is unconditional (the released WGAN-GP critic); pix2pix needs "
                                 "a conditional critic: use critic.arch 'ours'")
            ckw = {} if c.arch == "paper" else dict(conditional=c.conditional or cfg.method == "pix2pix", norm=c.norm)
            self.D = build_critic(c.arch, base_channels=c.base_channels, n_layers=c.n_layers, **ckw).to(self.device)
        self.perc = None
        if L.perceptual > 0:
            self.perc = PerceptualLoss(L.perceptual_layers, gram_weight=L.gram_weight,
                                       weights_path=L.vgg_weights or None, variant=L.perceptual_variant).to(self.device)
        # DDP wrappers (the bare modules stay self.G / self.D for checkpoints and the gradient penalty)
        self.G_run, self.D_run = self.G, self.D
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel as DDP

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.G_run = DDP(self.G, device_ids=ids)
            if self.D is not None:
                self.D_run = DDP(self.D, device_ids=ids)
        o = cfg.optim
        self.opt_g = torch.optim.Adam(self.G.parameters(), lr=o.lr, betas=tuple(o.betas))
        self.opt_d = torch.optim.Adam(self.D.parameters(), lr=o.critic_lr, betas=tuple(o.betas)) if self.D else None
        steps, start = cfg.run.steps, o.decay_start
        lam = lambda s: 1.0 if s < start else max(0.0, 1.0 - (s - start) / max(steps - start, 1))  # noqa: E731
        self.sched_g = torch.optim.lr_scheduler.LambdaLR(self.opt_g, lam)
        self.sched_d = torch.optim.lr_scheduler.LambdaLR(self.opt_d, lam) if self.D else None
        self.step = 0
        self.batches_drawn = 0
        self.out = Path(cfg.run.out_dir)

    # -- state ------------------------------------------------------------------------------------
    @property
    def arch(self) -> dict:
        return {"method": self.cfg.method, "generator": dict(self.G.config),
                "critic": dict(self.D.config) if self.D else None}

    def state(self) -> dict:
        models = {"generator": self.G.state_dict()}
        opts = {"generator": self.opt_g.state_dict()}
        scheds = {"generator": self.sched_g.state_dict()}
        if self.D:
            models["critic"] = self.D.state_dict()
            opts["critic"] = self.opt_d.state_dict()
            scheds["critic"] = self.sched_d.state_dict()
        rng = {"torch": torch.get_rng_state()}
        if self.device.type == "cuda":
            rng["cuda"] = torch.cuda.get_rng_state(self.device)
        return {"arch": self.arch, "config": self.cfg.to_dict(), "step": self.step,
                "batches_drawn": self.batches_drawn, "models": models, "optimizers": opts,
                "schedulers": scheds, "rng": rng}

    def save(self) -> Path:
        return save_checkpoint(self.out / "checkpoints" / "last.pt", self.state())

    def load(self, path: Path) -> None:
        ck = load_checkpoint(path, map_location=self.device)
        check_arch(ck.get("arch", {}), self.arch, path)
        load_state(self.G, ck["models"]["generator"], "generator", path)
        self.opt_g.load_state_dict(ck["optimizers"]["generator"])
        self.sched_g.load_state_dict(ck["schedulers"]["generator"])
        if self.D:
            load_state(self.D, ck["models"]["critic"], "critic", path)
            self.opt_d.load_state_dict(ck["optimizers"]["critic"])
            self.sched_d.load_state_dict(ck["schedulers"]["critic"])
        torch.set_rng_state(ck["rng"]["torch"].cpu())
        if "cuda" in ck["rng"] and self.device.type == "cuda":
            torch.cuda.set_rng_state(ck["rng"]["cuda"].cpu(), self.device)
        self.step, self.batches_drawn = int(ck["step"]), int(ck["batches_drawn"])

    # -- one step ---------------------------------------------------------------------------------
    def _batch(self):
        if self._loader_iter is None:       # created lazily: after a resume, from the checkpoint's position
            d = self.cfg.data
            self._loader_iter = iter(stream_loader(self.stream, self.batches_drawn, d.workers, d.prefetch, self.rank,
                                                   self.world, pin_memory=self.device.type == "cuda"))
        b = next(self._loader_iter)
        self.batches_drawn += 1
        nb = self.device.type == "cuda"
        return (b["capture"].to(self.device, non_blocking=nb) * 2 - 1), (b["gt"].to(self.device, non_blocking=nb) * 2 - 1)

    def _autocast(self):
        if self.amp_dtype is None:
            return torch.autocast(self.device.type, enabled=False)
        return torch.autocast(self.device.type, dtype=self.amp_dtype)

    def _step(self, loss, opt):
        opt.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(loss).backward()
            self.scaler.step(opt)
            self.scaler.update()
        else:
            loss.backward()
            opt.step()

    def _content(self, fake, real, logs):
        L = self.cfg.loss
        loss = fake.new_zeros(())
        if L.l1:
            l1 = (fake - real).abs().mean()
            logs["l1"] = l1.item()
            loss = loss + L.l1 * l1
        if L.l2:
            l2 = ((fake - real) ** 2).mean()
            logs["l2"] = l2.item()
            loss = loss + L.l2 * l2
        if self.perc is not None:
            p = self.perc(fake, real)
            logs["perceptual"] = p.item()
            loss = loss + L.perceptual * p
        return loss

    def train_step(self) -> dict:
        cfg, L = self.cfg, self.cfg.loss
        self.G.train()
        logs: dict[str, float] = {}
        shared = cfg.method == "gan" and L.critic_batches == "shared"
        if cfg.method == "gan":
            batch = self._batch() if shared else None
            for _ in range(L.n_critic):
                x, y = batch if shared else self._batch()
                with torch.no_grad(), self._autocast():
                    fake = self.G_run(x)
                cond = x if self.D.config["conditional"] else None
                with self._autocast():
                    loss_d, w, gp = wgan_critic_loss(self.D_run, y, fake.float(), cond, gp_weight=L.gp_weight,
                                                     gp_critic=self.D)
                self._step(loss_d, self.opt_d)
            logs.update(loss_d=loss_d.item(), wasserstein=w.item(), gp=gp.item())
            x, y = batch if shared else self._batch()
        else:
            x, y = self._batch()
        with self._autocast():
            fake = self.G_run(x)
            if cfg.method == "pix2pix":
                d_real = self.D_run(y, x)
                d_fake = self.D_run(fake.detach(), x)
                loss_d = 0.5 * (gan_bce_loss(d_real, True) + gan_bce_loss(d_fake, False))
        if cfg.method == "pix2pix":
            self._step(loss_d, self.opt_d)
            logs["loss_d"] = loss_d.item()
        with self._autocast():
            loss_g = self._content(fake.float(), y, logs)
            if cfg.method == "pix2pix":
                adv = gan_bce_loss(self.D_run(fake, x), True)
            elif cfg.method == "gan":
                adv = wgan_generator_loss(self.D_run, fake, x if self.D.config["conditional"] else None)
            else:
                adv = None
            if adv is not None:
                logs["adv"] = adv.item()
                loss_g = loss_g + L.adversarial * adv.float()
        self._step(loss_g, self.opt_g)
        self.sched_g.step()
        if self.sched_d:
            self.sched_d.step()
        self.step += 1
        logs["loss_g"] = loss_g.item()
        if not np.isfinite(logs["loss_g"]):
            raise FloatingPointError(f"generator loss became {logs['loss_g']} at step {self.step}")
        return logs

    @torch.no_grad()
    def validate(self) -> dict:
        if self.val_set is None:
            return {}
        self.G.eval()
        rows = []
        for i in range(min(len(self.val_set), self.cfg.run.val_max_samples)):
            s = self.val_set.sample(i)
            rows.append(image_metrics(predict(self.G, s.capture, self.device), s.gt))
        return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def _init_distributed(device: str) -> tuple[int, int]:
    """(rank, world size): from torchrun's environment (``WORLD_SIZE`` > 1 starts the process group:
    NCCL on CUDA, gloo on CPU), or (0, 1)."""
    import os

    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1 or not dist.is_available():
        return 0, 1
    if not dist.is_initialized():
        cuda = device in ("cuda", "auto") and torch.cuda.is_available()
        dist.init_process_group("nccl" if cuda else "gloo")
    return dist.get_rank(), dist.get_world_size()


def _rewrite_csv(path: Path, max_step: int) -> None:
    """Keep the header and rows with step <= max_step (atomic rewrite)."""
    from simcapture.io import atomic_path

    if not path.is_file():
        return
    lines = path.read_text().splitlines()
    if not lines:
        return
    keep = [lines[0]] + [ln for ln in lines[1:] if ln and int(ln.split(",")[0]) <= max_step]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(keep) + "\n")


class _CSVLog:
    """Append-only CSV log (a log, not a result file: lines are flushed as written; on resume it is
    cut back atomically to the checkpoint's step)."""

    def __init__(self, path: Path, columns: list[str]):
        self.path, self.columns = path, columns
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.is_file() or not path.read_text().strip():
            path.write_text(",".join(columns) + "\n")

    def write(self, row: dict) -> None:
        buf = io.StringIO()
        csv.writer(buf).writerow([row.get(c, "") for c in self.columns])
        with open(self.path, "a") as f:
            f.write(buf.getvalue())


def train(cfg: TrainConfig, restart: bool = False, stop_after: int | None = None) -> dict:
    """Train (or resume) per ``cfg``; ``stop_after`` ends early after that many steps of this call
    (used to test interruption). Returns {"step", "val": last validation metrics, "out_dir"}."""
    from simcapture.io import write_json

    tr = Trainer(cfg)
    out = tr.out
    main = tr.rank == 0                       # DDP: rank 0 writes logs and checkpoints
    ckpt = out / "checkpoints" / "last.pt"
    if ckpt.is_file() and not restart:
        tr.load(ckpt)
        print(f"[recon.train] resumed from {ckpt} at step {tr.step}", file=sys.stderr)
    elif restart and main:
        for name in ("loss.csv", "val.csv"):
            (out / name).unlink(missing_ok=True)
    if main:
        write_json(out / "config.json", cfg.to_dict())
        _rewrite_csv(out / "loss.csv", tr.step)
        _rewrite_csv(out / "val.csv", tr.step)
        loss_log = _CSVLog(out / "loss.csv", ["step", "time_s", "lr"] + Trainer.LOSS_KEYS[cfg.method])
        val_log = _CSVLog(out / "val.csv", ["step", "psnr_linear", "ssim_linear", "ssim_linear_gauss", "psnr_srgb",
                                             "ssim_srgb", "ssim_srgb_gauss"])
    from tqdm import tqdm

    bar = tqdm(total=cfg.run.steps, initial=tr.step, desc=cfg.run.name, disable=not (cfg.run.progress and main),
               dynamic_ncols=True)
    t0 = time.perf_counter()
    val = {}
    done_here = 0
    while tr.step < cfg.run.steps:
        logs = tr.train_step()
        done_here += 1
        bar.update(1)
        s = tr.step
        if not main:
            pass
        elif s % cfg.run.log_every == 0 or s == cfg.run.steps:
            loss_log.write({"step": s, "time_s": f"{time.perf_counter() - t0:.3f}",
                            "lr": tr.sched_g.get_last_lr()[0], **{k: f"{v:.6g}" for k, v in logs.items()}})
            bar.set_postfix(loss=f"{logs['loss_g']:.4g}")
        if main and (s % cfg.run.val_every == 0 or s == cfg.run.steps):
            val = tr.validate()
            if val:
                val_log.write({"step": s, **{k: f"{v:.4f}" for k, v in val.items()}})
        if main and (s % cfg.run.ckpt_every == 0 or s == cfg.run.steps):
            tr.save()
        if stop_after is not None and done_here >= stop_after:
            break
    bar.close()
    return {"step": tr.step, "val": val, "out_dir": str(out), "trainer": tr}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m recon.train", description=__doc__.split("\n\n")[0])
    p.add_argument("config")
    p.add_argument("--data", help="dataset folder (overrides data.root)")
    p.add_argument("--out", help="output folder (overrides run.out_dir)")
    p.add_argument("--steps", type=int, help="overrides run.steps")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], help="overrides run.device")
    p.add_argument("--seed", type=int)
    p.add_argument("--restart", action="store_true", help="ignore an existing checkpoint in out_dir")
    p.add_argument("--allow-random-vgg", action="store_true",
                   help="let the paper's perceptual loss run on random VGG19 weights (no loss.vgg_weights)")
    p.add_argument("--amp", choices=["off", "bf16", "fp16"], help="overrides run.amp")
    p.add_argument("--workers", type=int, help="overrides data.workers")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    ov = {}
    for key, val in (("data.root", a.data), ("run.out_dir", a.out), ("run.steps", a.steps),
                     ("run.device", a.device), ("run.seed", a.seed), ("run.amp", a.amp), ("data.workers", a.workers)):
        if val is not None:
            ov[key] = val
    if a.no_progress:
        ov["run.progress"] = False
    if a.allow_random_vgg:
        ov["run.allow_random_vgg"] = True
    try:
        cfg = load_config(a.config, ov)
        res = train(cfg, restart=a.restart)
    except (ValueError, OSError, CheckpointError) as exc:  # OSError: missing files, an unwritable --out
        print(f"recon.train: error: {exc}", file=sys.stderr)
        return 2
    print(f"done: step {res['step']}, validation {res['val']}, outputs in {res['out_dir']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
