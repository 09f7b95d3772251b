"""Reconstruction benchmark: training-step time per method, evaluation time per megapixel per
method, and ADMM (cross-channel TV) iterations / time to a relative objective change of 1e-4.

    python benchmarks/recon.py [--threads 2] [--size 256] [--steps 3] [--quick]

Data: a synthetic capture set (recon.synthetic, thin-plate-like PSF) in a temporary folder.
Writes benchmarks/results/recon.json (through simcapture.io). The load average at the start is
recorded: on a shared machine, timings are only comparable within one run.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recon.config import config_from_dict  # noqa: E402
from recon.models import VGGWeightsWarning  # noqa: E402


def _train_cfg(root, out, method, width, depth, crop, batch):
    return config_from_dict({
        "method": method,
        "run": {"name": method, "out_dir": str(out), "steps": 10**6, "progress": False, "val_every": 10**9,
                "ckpt_every": 10**9, "log_every": 10**9},
        "data": {"root": str(root), "crop_px": crop, "batch_size": batch, "val_split": "test"},
        "generator": {"base_channels": width, "depth": depth},
        "critic": {"base_channels": 64, "n_layers": 3},
        "loss": {"l1": 1.0} if method == "unet" else
                ({"l1": 100.0} if method == "pix2pix" else {"perceptual": 10.0, "n_critic": 5}),
        "optim": {"decay_start": 10**6},
    })


def bench_training(root, tmp, steps, threads):
    from recon.train import Trainer

    cases = [("unet_paper", "unet", 64, 6, 128, 2), ("pix2pix_paper", "pix2pix", 64, 6, 128, 2),
             ("gan_paper", "gan", 64, 6, 128, 2), ("unet_tiny", "unet", 16, 3, 64, 4)]
    out = {}
    for name, method, width, depth, crop, batch in cases:
        tr = Trainer(_train_cfg(root, Path(tmp) / name, method, width, depth, crop, batch))
        torch.set_num_threads(threads)
        tr.train_step()                                        # warm-up
        ts = []
        for _ in range(steps):
            t0 = time.perf_counter()
            tr.train_step()
            ts.append(time.perf_counter() - t0)
        out[name] = {"method": method, "base_channels": width, "depth": depth, "crop_px": crop, "batch": batch,
                     "s_per_step_median": statistics.median(ts), "s_per_step_all": ts,
                     "note": "gan: 5 critic steps (WGAN-GP) + 1 generator step with VGG19 conv3_3 loss" if method == "gan" else ""}
        print(f"train {name:14s} {statistics.median(ts):8.3f} s/step", flush=True)
    return out


def bench_eval(root, tmp, threads):
    from recon.eval import EvalOptions, evaluate
    from recon.train import train

    ck = []
    for name, width, depth in (("unet_paper", 64, 6), ("unet_tiny", 16, 3)):
        cfg = _train_cfg(root, Path(tmp) / f"ck_{name}", "unet", width, depth, 64, 1)
        cfg = config_from_dict({**cfg.to_dict(), "run": {**cfg.to_dict()["run"], "steps": 1, "name": name}})
        train(cfg)
        ck.append(str(Path(tmp) / f"ck_{name}" / "checkpoints" / "last.pt"))
    methods = ["capture", "wiener", "wiener_rings", "wiener_tiles", "tv", "tv_rings"]
    res = evaluate(root, methods, ck, Path(tmp) / "eval", EvalOptions(num_threads=threads, worst_k=1, wiener_gamma=0.02))
    out = {m: {"s_per_mpix": d["s_per_mpix"], "psnr_linear_mean": d["psnr_linear"][0]} for m, d in res["summary"].items()}
    for m, d in out.items():
        print(f"eval  {m:18s} {d['s_per_mpix']:9.3f} s/MPix", flush=True)
    out["_note"] = ("s/MPix includes only the method (no I/O, no metrics); model:* are untrained networks "
                    "(inference cost only); Wiener gamma fixed 0.02; TV mu 2000, beta 1, gamma 0.5, tol 1e-4, <= 200 iterations")
    return out


def bench_admm(root, threads):
    from recon.baselines import tv_deconvolve
    from recon.data import CaptureDataset
    from recon.psfmap import read_psf_map

    torch.set_num_threads(threads)
    s = CaptureDataset(root, "test", crop_px=None, augment=False).sample(0)
    pm = read_psf_map(root)
    psf = torch.as_tensor(pm.psf_at(0.25 * float(np.hypot(*s.capture.shape[:2]))))
    b = torch.as_tensor(np.moveaxis(s.capture, -1, 0), dtype=torch.float64)
    out = {"image_px": list(s.capture.shape[:2]), "mu": 2000.0, "beta": 1.0, "gamma": 0.5}
    r = tv_deconvolve(b, psf, 2000.0, 1.0, 0.5, iters=400, tol=0)
    rel = np.asarray(r.rel_change)
    k = int(np.argmax(rel < 1e-4)) if (rel < 1e-4).any() else None
    out["objective_only"] = {"iterations": None if k is None else k + 1,
                             "time_s": None if k is None else r.time_s[k],
                             "s_per_iteration": r.time_s[-1] / len(r.time_s)}
    r2 = tv_deconvolve(b, psf, 2000.0, 1.0, 0.5, iters=400, tol=1e-4)
    out["objective_and_residuals"] = {"iterations": r2.iterations, "time_s": r2.time_s[-1], "converged": r2.converged,
                                      "final_rel_change": r2.rel_change[-1]}
    f_best = min(r.objective)
    out["objective_gap_at_stop"] = (r2.objective[-1] - f_best) / abs(f_best)   # vs the best of 400 iterations
    print(f"admm  {out}", flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=2, help="torch threads for training steps")
    p.add_argument("--baseline-threads", type=int, default=1,
                   help="torch threads for evaluation/ADMM (many small ops: 1 is faster on a busy 2-core machine)")
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="skip the training benchmark")
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "recon.json"))
    a = p.parse_args(argv)
    warnings.simplefilter("ignore", VGGWeightsWarning)
    from simcapture.io import write_json
    from recon.synthetic import SyntheticConfig, make_synthetic_dataset

    torch.set_num_threads(a.threads)
    result = {"threads": a.threads, "baseline_threads": a.baseline_threads, "cpu_count": os.cpu_count(), "load_average_start": os.getloadavg(),
              "torch": torch.__version__, "platform": platform.platform(), "frame_px": a.size}
    with tempfile.TemporaryDirectory() as tmp:
        root = make_synthetic_dataset(Path(tmp) / "data", SyntheticConfig(n_train=8, n_test=2, size_px=a.size, seed=0))
        result["admm"] = bench_admm(root, a.baseline_threads)
        result["eval"] = bench_eval(root, tmp, a.baseline_threads)
        if not a.quick:
            result["train"] = bench_training(root, tmp, a.steps, a.threads)
    result["load_average_end"] = os.getloadavg()
    write_json(a.out, result)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
