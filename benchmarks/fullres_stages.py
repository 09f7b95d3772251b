"""Per-stage times of a warm full-resolution fast capture: this checkout against a baseline checkout, side by side.

``python benchmarks/fullres_stages.py --base /tmp/base_main --rounds 2`` (baseline:
``git -C /work/main archive main | tar -x -C /tmp/base_main``): fresh CLI processes of the baseline and of this
checkout, alternating (base, this, base, this, ...), each a 6000x4000 ``--method fast`` capture of
``scenes/lcd.xml`` sharing one PSF cache folder (warmed first by one untimed capture of this checkout, which also
fills the focus cache; the PSF/operator code being the same, both hit). Reports each run's ``times_s`` (session
load, render, the display stage, the fast bands, GT, and where the checkout records them sensor, ISP, files), wall
time, kernel peak RSS (``os.wait4``), its CPU time (user + system, from the same accounting: less sensitive than wall
time to other work on a shared machine) and the load average, and the per-stage ratio base/this of the round medians.
The post-render stages of a baseline without per-stage times are reported as one ``post`` = total - render;
``fast_bands`` is the fast path's own band time (``capture.json`` ``fast.render_s``) and ``per_band`` that over the
bands. Each round also compares the two captures' raw images (``capture_raw.exr``, the same seed: the same noise):
the relative RMS and largest difference of this checkout's against the baseline's.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from fullres import run_capture  # noqa: E402

import numpy as np  # noqa: E402

from simcapture.io import read_exr, write_json  # noqa: E402


def raw_difference(base_dir: Path, this_dir: Path) -> dict:
    """Relative RMS and largest difference (over the largest value) of ``capture_raw.exr``: this against base."""
    a, b = (read_exr(d / "capture_raw.exr") for d in (base_dir, this_dir))
    d2 = n2 = big = diff = 0.0
    for k in a:
        x, y = np.asarray(a[k], np.float64), np.asarray(b[k], np.float64)
        d2 += float(np.sum((y - x) ** 2))
        n2 += float(np.sum(x * x))
        big, diff = max(big, float(np.abs(x).max())), max(diff, float(np.abs(y - x).max()))
    return {"rel_rms": (d2 / n2) ** 0.5 if n2 > 0 else 0.0, "max_over_peak": diff / big if big > 0 else 0.0}


STAGES = ("session_load", "render", "display", "fast_bands", "per_band", "gt", "sensor", "isp", "files", "post", "total",
          "wall", "cpu", "peak_rss_gb")


def _stages(r: dict) -> dict:
    """A run's stage times (s; ``fast_bands``: the fast path's own ``render_s``) and its kernel peak RSS (GB)."""
    t = dict(r["times_s"])
    t["post"] = t["total"] - t["render"]
    t["wall"] = r["wall_s"]
    t["cpu"] = r["cpu_s"]
    t["fast_bands"] = r["fast"]["render_s"]
    t["per_band"] = r["fast"]["render_s"] / r["bands"]
    t["peak_rss_gb"] = r["peak_rss_bytes"] / 1e9
    return {k: t[k] for k in STAGES if k in t}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="a baseline checkout (its package is run from there)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--scene", default="scenes/lcd.xml")
    ap.add_argument("--image", default="skimage:astronaut")
    ap.add_argument("--resolution", default="6000x4000")
    ap.add_argument("--bands", default="520:580:2")
    ap.add_argument("--memory-gb", type=float, default=4.0)
    ap.add_argument("--gt-spp", type=int, default=4)
    ap.add_argument("--fast-supersample", type=int, default=1)
    ap.add_argument("--cache", default=None, help="PSF cache folder (default: a fresh one, warmed first)")
    ap.add_argument("--skip-warm-up", action="store_true", help="no warm-up capture (a --cache both sides have filled)")
    ap.add_argument("-D", "--define", action="append", default=[],
                    help="further -D name=value of both captures (e.g. noise=none: the raw images then differ only by "
                         "the band images, not by noise drawn again where the irradiance moved in the last digit)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fullres_stages.json"))
    args = ap.parse_args(argv)
    base = Path(args.base).resolve()
    if not (base / "simcapture" / "render" / "session.py").is_file():
        raise SystemExit(f"--base {str(base)!r} is not a simcapture checkout")
    runs = {"base": [], "this": []}
    with tempfile.TemporaryDirectory(prefix="fullres-stages-") as tmp:
        cache = Path(args.cache) if args.cache else Path(tmp) / "psf-cache"
        warm = None if args.skip_warm_up else run_capture(args, cache, Path(tmp) / "warm", root=ROOT)
        if warm is not None:
            print(f"[warm-up, this] wall {warm['wall_s']:.0f} s {_stages(warm)}", flush=True)
            shutil.rmtree(Path(tmp) / "warm", ignore_errors=True)
        for i in range(args.rounds):
            for side, root in (("base", base), ("this", ROOT)):
                r = run_capture(args, cache, Path(tmp) / f"{side}{i}", root=root)
                r["stages_s"] = _stages(r)
                runs[side].append(r)
                print(f"[round {i} {side}] peak RSS {r['peak_rss_bytes'] / 1e9:.2f} GB, load "
                      f"{r['load_average_1_5_15'][0]:.1f}: " +
                      ", ".join(f"{k} {v:.1f}" for k, v in r["stages_s"].items()), flush=True)
            diff = raw_difference(Path(tmp) / f"base{i}", Path(tmp) / f"this{i}")
            runs["this"][-1]["raw_vs_base"] = diff
            print(f"[round {i}] capture_raw this vs base: rel RMS {diff['rel_rms']:.2e}, largest difference "
                  f"{diff['max_over_peak']:.2e} of the peak", flush=True)
            for side in ("base", "this"):                       # ~1 GB of files per capture
                shutil.rmtree(Path(tmp) / f"{side}{i}", ignore_errors=True)
    med = {s: {k: statistics.median(r["stages_s"][k] for r in runs[s] if k in r["stages_s"])
               for k in STAGES if all(k in r["stages_s"] for r in runs[s])} for s in runs}
    ratio = {k: med["base"][k] / med["this"][k] for k in med["base"] if k in med["this"] and med["this"][k] > 0}
    print("median s (base / this, ratio): " + ", ".join(
        f"{k} {med['base'][k]:.1f} / {med['this'][k]:.1f} ({ratio[k]:.2f}x)" for k in ratio))
    peak = {s: max(r["peak_rss_bytes"] for r in runs[s]) for s in runs}
    print(f"peak RSS base / this: {peak['base'] / 1e9:.2f} / {peak['this'] / 1e9:.2f} GB (budget {args.memory_gb} GB)")
    res = {"argv": sys.argv[1:], "machine": {"cpus": os.cpu_count()}, "base": str(base), "warm_up": warm,
           "peak_rss_bytes": peak,
           "runs": runs, "median_s": med, "base_over_this": ratio}
    write_json(args.out, res)
    return res


if __name__ == "__main__":
    main()
