"""Per-stage times of a warm full-resolution fast capture: this checkout against a baseline checkout, side by side.

``python benchmarks/fullres_stages.py --base /tmp/base_main --rounds 2`` (baseline:
``git -C /work/main archive main | tar -x -C /tmp/base_main``): fresh CLI processes of the baseline and of this
checkout, alternating (base, this, base, this, ...), each a 6000x4000 ``--method fast`` capture of
``scenes/lcd.xml`` sharing one PSF cache folder (warmed first by one untimed capture of this checkout, which also
fills the focus cache; the PSF/operator code being the same, both hit). Reports each run's ``times_s`` (session
load, render, the display stage, the fast bands, GT, and where the checkout records them sensor, ISP, files), wall
time, kernel peak RSS
(``os.wait4``) and the load average, and the per-stage ratio base/this of the round medians. The post-render
stages of a baseline without per-stage times are reported as one ``post`` = total - render.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from fullres import run_capture  # noqa: E402

from simcapture.io import write_json  # noqa: E402

STAGES = ("session_load", "render", "display", "fast_bands", "gt", "sensor", "isp", "files", "post", "total", "wall",
          "peak_rss_gb")


def _stages(r: dict) -> dict:
    """A run's stage times (s; ``fast_bands``: the fast path's own ``render_s``) and its kernel peak RSS (GB)."""
    t = dict(r["times_s"])
    t["post"] = t["total"] - t["render"]
    t["wall"] = r["wall_s"]
    t["fast_bands"] = r["fast"]["render_s"]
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
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fullres_stages.json"))
    args = ap.parse_args(argv)
    base = Path(args.base).resolve()
    if not (base / "simcapture" / "render" / "session.py").is_file():
        raise SystemExit(f"--base {str(base)!r} is not a simcapture checkout")
    runs = {"base": [], "this": []}
    with tempfile.TemporaryDirectory(prefix="fullres-stages-") as tmp:
        cache = Path(args.cache) if args.cache else Path(tmp) / "psf-cache"
        warm = run_capture(args, cache, Path(tmp) / "warm", root=ROOT)
        print(f"[warm-up, this] wall {warm['wall_s']:.0f} s {_stages(warm)}", flush=True)
        for i in range(args.rounds):
            for side, root in (("base", base), ("this", ROOT)):
                r = run_capture(args, cache, Path(tmp) / f"{side}{i}", root=root)
                r["stages_s"] = _stages(r)
                runs[side].append(r)
                print(f"[round {i} {side}] peak RSS {r['peak_rss_bytes'] / 1e9:.2f} GB, load "
                      f"{r['load_average_1_5_15'][0]:.1f}: " +
                      ", ".join(f"{k} {v:.1f}" for k, v in r["stages_s"].items()), flush=True)
    med = {s: {k: statistics.median(r["stages_s"][k] for r in runs[s] if k in r["stages_s"])
               for k in STAGES if all(k in r["stages_s"] for r in runs[s])} for s in runs}
    ratio = {k: med["base"][k] / med["this"][k] for k in med["base"] if k in med["this"] and med["this"][k] > 0}
    print("median s (base / this, ratio): " + ", ".join(
        f"{k} {med['base'][k]:.1f} / {med['this'][k]:.1f} ({ratio[k]:.2f}x)" for k in ratio))
    res = {"argv": sys.argv[1:], "machine": {"cpus": os.cpu_count()}, "base": str(base), "warm_up": warm,
           "runs": runs, "median_s": med, "base_over_this": ratio}
    write_json(args.out, res)
    return res


if __name__ == "__main__":
    main()
