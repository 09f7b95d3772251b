"""Benchmark: a full-resolution (6000x4000, 5.97 µm) fast capture within a memory budget, and the fast
path's accuracy on a native-pitch crop against a trace of the same crop (issue 12).

Run: ``python benchmarks/fullres.py`` (on 2 shared cores: ~15-30 min; ``--skip-full`` / ``--skip-crop``
run one part); writes ``benchmarks/results/fullres.json``.

1. **Full resolution.** A child process runs the CLI capture
   ``python -m simcapture.render scenes/lcd.xml --method fast -D resolution=6000x4000 -D memory_gb=4 ...``
   (all of it: display, fast bands, ground truth, sensor, ISP, files). Its peak RSS is measured by the
   parent from the kernel's accounting of the child (``os.wait4`` -> ``ru_maxrss``), its times and the fast
   path's own (``render_s``: the band images, the PSF map and operators excluded) are read from its
   ``capture.json``. The PSF-map cache is a fresh folder, so the first run traces the map; ``--twice``
   runs the capture again with the warm cache (the time "excluding a cached PSF map").
   The ground truth is a trace of the ideal lens at ``--gt-spp`` (default 4) samples per pixel.
   ``--fast-supersample`` sets ``-D fast_supersample`` (default 2; the crop check below measures what 1 changes).
2. **Crop accuracy.** A centre window (``--crop``, default 300x200 px) of the full-resolution film: the
   session is the full capture's (``resolution`` 6000x4000), the reference trace samples only the window's
   pixels (``--ref-spp`` in 8 batches, :meth:`~simcapture.render.scene.RenderScene.pixel_values`), and the
   fast path convolves only the window (``render_bands(region=)``) with the full film's kernel support,
   padding and tail (light from the display outside the window included): the numbers of that window of
   the full capture. Printed: the noise-corrected relative RMSE of the camera channels
   (:mod:`simcapture.report`) with its standard error, at each ``--supersample``, and the two fast settings
   against each other (no noise), with the time of each. ``--compare '{"tail_exact_mb": 0}'`` adds a fast run with
   those FastSettings overrides at each supersample, against the same reference (side by side).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

NATIVE_PITCH_MM = 5.97e-3


def run_capture(args, cache_dir: Path, out_dir: Path, root: Path = ROOT) -> dict:
    """One CLI capture in a child process (the package under ``root``); its record, wall time and kernel-measured
    peak RSS."""
    cmd = [sys.executable, "-m", "simcapture.render", args.scene, "--method", "fast", "--no-progress",
           "--out", str(out_dir), "-D", f"resolution={args.resolution}", "-D", f"memory_gb={args.memory_gb}",
           "-D", f"gt_spp={args.gt_spp}", "-D", f"bands={args.bands}", "-D", f"image={args.image}",
           "-D", f"fast_supersample={args.fast_supersample}"]
    cmd += [x for d in getattr(args, "define", None) or [] for x in ("-D", d)]      # further -D name=value
    env = {**os.environ, "SIMCAPTURE_PSF_CACHE": str(cache_dir), "PYTHONPATH": str(root)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = proc.stdout.read().decode(errors="replace")
    _, status, ru = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"capture failed (exit {proc.returncode}): {' '.join(cmd)}\n{out[-3000:]}")
    rec = json.loads((out_dir / "capture.json").read_text())
    return {"command": " ".join(cmd[1:]), "wall_s": wall, "peak_rss_bytes": int(ru.ru_maxrss) * 1024,
            "cpu_s": ru.ru_utime + ru.ru_stime,
            "times_s": rec["times_s"], "fast": rec["fast"], "bands": len(rec["bands"]["per_band"]),
            "self_reported_peak_rss_bytes": rec.get("peak_rss_bytes"), "total_rel_error": rec.get("total_rel_error"),
            "peak_rss_after_stage_bytes": rec.get("peak_rss_after_stage_bytes"),
            "load_average_1_5_15": os.getloadavg(),
            "stdout_tail": out[-600:]}


def full_resolution(args) -> dict:
    res = {"resolution": args.resolution, "memory_gb": args.memory_gb, "bands": args.bands, "gt_spp": args.gt_spp,
           "fast_supersample": args.fast_supersample, "runs": []}
    with tempfile.TemporaryDirectory(prefix="fullres-") as tmp:
        cache = Path(tmp) / "psf-cache"
        for i in range(2 if args.twice else 1):
            r = run_capture(args, cache, Path(tmp) / f"run{i}")
            r["psf_cache"] = "cold" if i == 0 else "warm"
            res["runs"].append(r)
            f = r["fast"]
            print(f"[full {args.resolution}, {r['bands']} bands, cache {r['psf_cache']}] wall {r['wall_s']:.0f} s "
                  f"(session load {r['times_s']['session_load']:.0f} s, render {r['times_s']['render']:.0f} s of which "
                  f"fast bands {f['render_s']:.0f} s = {f['render_s'] / r['bands']:.1f} s/band, GT {r['times_s']['gt']:.0f} s, "
                  f"total {r['times_s']['total']:.0f} s); PSF set-up {f['setup_s']}; tile {f['tile_px']} px, "
                  f"node tiles {100 * f['node_tile_fraction']:.0f} %; peak RSS {r['peak_rss_bytes'] / 1e9:.2f} GB "
                  f"(budget {args.memory_gb} GB: {'within' if r['peak_rss_bytes'] <= args.memory_gb * 1e9 else 'OVER'})",
                  flush=True)
    return res


def crop_accuracy(args) -> dict:
    """Fast vs trace on a centre window of the full-resolution film (the full capture's support and padding)."""
    from simcapture import report
    from simcapture.psf.fast import FastSettings
    from simcapture.render import CaptureSession

    w, h = (int(v) for v in args.crop.split("x"))
    with tempfile.TemporaryDirectory(prefix="fullres-crop-") as tmp:
        defines = {"resolution": args.resolution, "bands": args.crop_bands, "psf_cache": "none"}
        t0 = time.perf_counter()
        sess = CaptureSession(args.scene, defines=defines)
        t_load = time.perf_counter() - t0
        W, H = sess.params.resolution
        row0, col0 = (H - h) // 4 * 2, (W - w) // 4 * 2          # centred, even offsets (the CFA phase)
        win = (row0, row0 + h, col0, col0 + w)
        L = report.display_radiance(sess, args.image)
        ref_ch, ref_var, ref_run = report.reference(sess, L, args.ref_spp, 8, seed=7, region=win)
        out = {"defines": defines, "window": {"rows": [row0, row0 + h], "cols": [col0, col0 + w]},
               "pitch_um": sess.params.pixel_pitch_um, "session_load_s": t_load,
               "reference": {"spp": args.ref_spp, "batches": 8, "time_s": ref_run.time_s}, "fast": {}}
        print(f"[crop {w}x{h} window of the {W}x{H} film at {sess.params.pixel_pitch_um:.2f} um, rows {row0}:"
              f"{row0 + h}, cols {col0}:{col0 + w}, bands {args.crop_bands}] reference trace {args.ref_spp} spp "
              f"(8 batches): {ref_run.time_s:.1f} s", flush=True)
        chans = {}
        variants = [("", {})] + ([("_compare", json.loads(args.compare))] if args.compare else [])
        for ss, (tag, over) in ((ss, v) for ss in args.supersample for v in variants):
            fr, t_setup = report.make_fast(sess, FastSettings(**{"supersample": ss, "memory_gb": args.memory_gb,
                                                                 "cache_dir": str(Path(tmp) / "psf"), **over}))
            E, t_fast, info = report.fast_bands(fr, sess, L, region=win)
            fp = fr.footprint(sess.panel_geometry())[win[0]:win[1], win[2]:win[3]]
            masks = {"all": fp >= 1.0}
            ch = report.to_channels(sess, E)
            if not tag:
                chans[ss] = (ch, masks)
            m = report.error_metrics(ch, ref_ch, ref_var, masks)
            e = m["all"]["all"]
            out["fast"][f"supersample_{ss}{tag}"] = {
                "settings": over, "setup_s": t_setup, "prepare_s": fr.info.get("prepare_s"), "time_s": t_fast,
                "rel_rmse": e["rel_rmse"], "rel_rmse_sigma": e["rel_rmse_sigma"], "rel_rmse_raw": e["rel_rmse_raw"],
                "psnr_db": e["psnr_db"], "ref_noise_rel": e["ref_noise_rel"],
                "per_channel": {c: m["all"][c]["rel_rmse"] for c in report.CHANNELS},
                "node_tile_fraction": info["node_tile_fraction"], "ranks": fr.info["core_tail_ranks"],
                "tail_levels": fr.info.get("tail_levels"),
                "half_px": fr.half_px, "pad_px": fr.pad_px, "lit_fraction": float(masks["all"].mean())}
            pc = m["all"]
            print(f"  fast supersample {ss}{' ' + json.dumps(over) if over else ''}: R {100 * pc['R']['rel_rmse']:.2f} "
                  f"G {100 * pc['G']['rel_rmse']:.2f} B {100 * pc['B']['rel_rmse']:.2f} %, "
                  f"rel RMSE {100 * e['rel_rmse']:.2f} +- {100 * e['rel_rmse_sigma']:.2f} % "
                  f"(noise subtracted; raw {100 * e['rel_rmse_raw']:.2f} %, reference noise "
                  f"{100 * e['ref_noise_rel']:.2f} %, PSNR {e['psnr_db']:.1f} dB), window {t_fast:.1f} s "
                  f"(set-up {t_setup:.0f} s, kernel half {fr.half_px} px, padding {fr.pad_px} px)", flush=True)
        if len(chans) > 1:      # the supersampling's own effect, noise-free: fast at one setting against another
            (a, ma), (b, _) = chans[min(chans)], chans[max(chans)]
            d = report.error_metrics(a, b, np.zeros_like(b), ma)["all"]["all"]["rel_rmse"]
            out["supersample_difference_rel_rmse"] = d
            print(f"  fast supersample {min(chans)} vs {max(chans)} (no noise): rel RMSE {100 * d:.3f} %", flush=True)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/lcd.xml")
    ap.add_argument("--image", default="skimage:astronaut")
    ap.add_argument("--resolution", default="6000x4000")
    ap.add_argument("--bands", default="visible_30nm")
    ap.add_argument("--memory-gb", type=float, default=4.0)
    ap.add_argument("--gt-spp", type=int, default=4)
    ap.add_argument("--twice", action="store_true", help="run the full capture again with the warm PSF cache")
    ap.add_argument("--fast-supersample", type=int, default=2, help="-D fast_supersample of the full capture")
    ap.add_argument("--crop", default="300x200")
    ap.add_argument("--crop-bands", default="400:700:4")
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--supersample", type=int, nargs="+", default=[1, 2], help="fast-path supersampling(s) of the crop check")
    ap.add_argument("--compare", default=None, help="FastSettings overrides (JSON) of a second fast run, side by side")
    ap.add_argument("--skip-full", action="store_true")
    ap.add_argument("--skip-crop", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fullres.json"))
    args = ap.parse_args(argv)
    from simcapture.io import write_json

    res = {"machine": {"cpus": os.cpu_count()}, "argv": sys.argv[1:]}
    if args.skip_full and Path(args.out).exists():        # keep an earlier run's full-resolution part
        res["full"] = json.loads(Path(args.out).read_text()).get("full")
    if not args.skip_full:
        res["full"] = full_resolution(args)
        write_json(args.out, {**res, "partial": True})
    if not args.skip_crop:
        res["crop"] = crop_accuracy(args)
    write_json(args.out, res)
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
