"""``python -m recon.train CONFIG.toml [--data D] [--out O] [--steps N] [--device cuda] [--restart]``

Methods (``method`` in the config):

- ``unet``: the U-Net generator alone with L1 / L2 (and optionally perceptual) loss;
- ``pix2pix``: U-Net + conditional PatchGAN (vanilla GAN loss, BCE on logits) + λ_L1 L1 (Isola et al. 2017;
  one discriminator step per generator step, D loss halved);
- ``gan``: the paper's GAN: U-Net + PatchGAN critic with WGAN-GP (λ = 10, ``n_critic`` = 5 critic steps,
  each on a fresh batch, per generator step) + content loss (VGG19 feature + Gram MSE, weight 10).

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
from .data import BatchStream, CaptureDataset, DatasetError
from .metrics import image_metrics
from .models import (PatchCritic, PerceptualLoss, UNetGenerator, gan_bce_loss, wgan_critic_loss,
                     wgan_generator_loss)

__all__ = ["Trainer", "train", "main", "resolve_device", "predict"]


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but torch.cuda.is_available() is False (CPU-only torch "
                         "or no GPU); use --device cpu or auto")
    return torch.device(name)


@torch.no_grad()
def predict(generator: UNetGenerator, capture_hwc: np.ndarray, device=None) -> np.ndarray:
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
        self.device = resolve_device(cfg.run.device)
        if not cfg.data.root:
            raise ValueError("data.root is empty: set it in the config or pass --data")
        d = cfg.data
        self.train_set = CaptureDataset(d.root, "train", crop_px=d.crop_px, flips=d.flips,
                                        noise_sigma=d.noise_sigma, seed=cfg.run.seed)
        self.stream = BatchStream(self.train_set, d.batch_size, seed=cfg.run.seed)
        try:
            self.val_set = CaptureDataset(d.root, d.val_split, crop_px=None, augment=False)
        except DatasetError as exc:
            print(f"[recon.train] no validation: {exc}", file=sys.stderr)
            self.val_set = None
        torch.manual_seed(cfg.run.seed)
        g = cfg.generator
        self.G = UNetGenerator(base_channels=g.base_channels, depth=g.depth, max_channels=g.max_channels,
                               norm=g.norm, dropout=g.dropout, n_dropout=g.n_dropout, residual=g.residual,
                               zero_init_output=g.zero_init_output).to(self.device)
        self.D = None
        if cfg.method in ("pix2pix", "gan"):
            c = cfg.critic
            self.D = PatchCritic(base_channels=c.base_channels, n_layers=c.n_layers, norm=c.norm,
                                 conditional=c.conditional or cfg.method == "pix2pix").to(self.device)
        L = cfg.loss
        self.perc = None
        if L.perceptual > 0:
            self.perc = PerceptualLoss(L.perceptual_layers, gram_weight=L.gram_weight,
                                       weights_path=L.vgg_weights or None).to(self.device)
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
        b = self.stream.batch(self.batches_drawn)
        self.batches_drawn += 1
        return (b["capture"].to(self.device) * 2 - 1), (b["gt"].to(self.device) * 2 - 1)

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
        if cfg.method == "gan":
            for _ in range(L.n_critic):
                x, y = self._batch()
                with torch.no_grad():
                    fake = self.G(x)
                cond = x if self.D.config["conditional"] else None
                loss_d, w, gp = wgan_critic_loss(self.D, y, fake, cond, gp_weight=L.gp_weight)
                self.opt_d.zero_grad(set_to_none=True)
                loss_d.backward()
                self.opt_d.step()
            logs.update(loss_d=loss_d.item(), wasserstein=w.item(), gp=gp.item())
        x, y = self._batch()
        fake = self.G(x)
        if cfg.method == "pix2pix":
            d_real = self.D(y, x)
            d_fake = self.D(fake.detach(), x)
            loss_d = 0.5 * (gan_bce_loss(d_real, True) + gan_bce_loss(d_fake, False))
            self.opt_d.zero_grad(set_to_none=True)
            loss_d.backward()
            self.opt_d.step()
            logs["loss_d"] = loss_d.item()
        loss_g = self._content(fake, y, logs)
        if cfg.method == "pix2pix":
            adv = gan_bce_loss(self.D(fake, x), True)
        elif cfg.method == "gan":
            adv = wgan_generator_loss(self.D, fake, x if self.D.config["conditional"] else None)
        else:
            adv = None
        if adv is not None:
            logs["adv"] = adv.item()
            loss_g = loss_g + L.adversarial * adv
        self.opt_g.zero_grad(set_to_none=True)
        loss_g.backward()
        self.opt_g.step()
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
    ckpt = out / "checkpoints" / "last.pt"
    if ckpt.is_file() and not restart:
        tr.load(ckpt)
        print(f"[recon.train] resumed from {ckpt} at step {tr.step}", file=sys.stderr)
    elif restart:
        for name in ("loss.csv", "val.csv"):
            (out / name).unlink(missing_ok=True)
    write_json(out / "config.json", cfg.to_dict())
    _rewrite_csv(out / "loss.csv", tr.step)
    _rewrite_csv(out / "val.csv", tr.step)
    loss_log = _CSVLog(out / "loss.csv", ["step", "time_s", "lr"] + Trainer.LOSS_KEYS[cfg.method])
    val_log = _CSVLog(out / "val.csv", ["step", "psnr_linear", "ssim_linear", "ssim_linear_gauss", "psnr_srgb", "ssim_srgb",
                                             "ssim_srgb_gauss"])
    from tqdm import tqdm

    bar = tqdm(total=cfg.run.steps, initial=tr.step, desc=cfg.run.name, disable=not cfg.run.progress,
               dynamic_ncols=True)
    t0 = time.perf_counter()
    val = {}
    done_here = 0
    while tr.step < cfg.run.steps:
        logs = tr.train_step()
        done_here += 1
        bar.update(1)
        s = tr.step
        if s % cfg.run.log_every == 0 or s == cfg.run.steps:
            loss_log.write({"step": s, "time_s": f"{time.perf_counter() - t0:.3f}",
                            "lr": tr.sched_g.get_last_lr()[0], **{k: f"{v:.6g}" for k, v in logs.items()}})
            bar.set_postfix(loss=f"{logs['loss_g']:.4g}")
        if s % cfg.run.val_every == 0 or s == cfg.run.steps:
            val = tr.validate()
            if val:
                val_log.write({"step": s, **{k: f"{v:.4f}" for k, v in val.items()}})
        if s % cfg.run.ckpt_every == 0 or s == cfg.run.steps:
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
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    ov = {}
    for key, val in (("data.root", a.data), ("run.out_dir", a.out), ("run.steps", a.steps),
                     ("run.device", a.device), ("run.seed", a.seed)):
        if val is not None:
            ov[key] = val
    if a.no_progress:
        ov["run.progress"] = False
    try:
        cfg = load_config(a.config, ov)
        res = train(cfg, restart=a.restart)
    except (ValueError, FileNotFoundError, CheckpointError) as exc:
        print(f"recon.train: error: {exc}", file=sys.stderr)
        return 2
    print(f"done: step {res['step']}, validation {res['val']}, outputs in {res['out_dir']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
