"""Benchmark: fast PSF path vs full trace on three scikit-image images, 3 mm folded lens, one run.

Run: ``python benchmarks/fast_vs_trace.py`` (about 20 min on 2 idle cores); writes
``benchmarks/results/fast_vs_trace.json``.

For each image (``skimage:astronaut``, ``skimage:coffee``, ``skimage:chelsea``) on the default scene
(``scenes/lcd.xml``: ``peng2019_3mm_folded``, display at 1.2 m, peak-energy focus) at a reduced
film grid and band set (``--resolution``, ``--bands``; both paths use the same), measured side by
side in this process:

1. a reference trace (``--ref-spp`` in 8 independent batches, every pixel traced);
2. the trace at ``--trace-spp`` (each an independent render), timed;
3. the fast path (``FastSettings()`` defaults; its set-up -- pilot trace, PSF map, eigen-PSFs -- is
   timed once and reported apart: a dataset reuses it for every image), timed per image.

Errors are the noise-corrected relative RMSE and PSNR of the camera channels against the reference
(:mod:`simcapture.report`). The trace's error follows ``c / sqrt(spp)`` (the fit and its measured
points are printed); the spp and time at which the trace reaches the fast path's error come from
that fit and the measured seconds per spp. Ratios are printed with and without the fast set-up
(amortised over the three images).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from simcapture import report
from simcapture.io import write_json
from simcapture.psf.fast import FastSettings

IMAGES = ("skimage:astronaut", "skimage:coffee", "skimage:chelsea")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/lcd.xml")
    ap.add_argument("--resolution", default="180x120")
    ap.add_argument("--bands", default="400:700:4")
    ap.add_argument("--ref-spp", type=int, default=512)
    ap.add_argument("--trace-spp", default="16,64,256")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "fast_vs_trace.json"))
    args = ap.parse_args(argv)
    from simcapture.render import CaptureSession

    t_all = time.perf_counter()
    defines = {"resolution": args.resolution, "bands": args.bands, "lens": "peng2019_3mm_folded"}
    sess = CaptureSession(args.scene, defines=defines)
    fr, t_setup = report.make_fast(sess, FastSettings())
    print(f"scene {args.scene} {defines}: {sess.variant}, sensor_z {sess.plan.sensor_z_mm:.3f} mm, "
          f"pitch {sess.params.pixel_pitch_um:.1f} um, bands {sess.bands.center_nm.tolist()} nm")
    print(f"fast set-up (one-off): {t_setup:.1f} s; ranks {fr.info['ranks']}, kernel half-width {fr.half_px} px, "
          f"captured PSF energy >= {fr.info['captured_energy_min']:.4f}, tracer {fr.info['tracer']}", flush=True)
    spps = [int(s) for s in args.trace_spp.split(",") if s]
    out = {"defines": defines, "ref_spp": args.ref_spp, "fast_setup_s": t_setup, "fast_info": {
        k: v for k, v in fr.info.items() if k != "settings"}, "fast_settings": fr.info["settings"], "images": {}}
    for i, img in enumerate(IMAGES):
        L = report.display_radiance(sess, img)
        ref_ch, ref_var, ref_run = report.reference(sess, L, args.ref_spp, 8, seed=100 + i)
        masks = report.regions(fr.footprint(report._panel(sess)))
        E, t_fast, info = report.fast_bands(fr, sess, L)
        mf = report.error_metrics(report.to_channels(sess, E), ref_ch, ref_var, masks)
        e_fast = mf["all"]["all"]["rel_rmse"]
        tr = []
        for j, spp in enumerate(spps):
            run = report.trace_bands(sess, L, spp, 1, seed=1000 + 10 * i + j)
            m = report.error_metrics(report.to_channels(sess, run.mean), ref_ch, ref_var, masks)
            tr.append({"spp": spp, "time_s": run.time_s, "rel_rmse": m["all"]["all"]["rel_rmse"],
                       "psnr_db": m["all"]["all"]["psnr_db"], "metrics": m})
        spp_a = np.array([t["spp"] for t in tr], float)
        err_a = np.array([t["rel_rmse"] for t in tr])
        t_a = np.array([t["time_s"] for t in tr])
        c = float(np.exp(np.mean(np.log(err_a * np.sqrt(spp_a)))))          # err = c / sqrt(spp)
        slope = float(np.polyfit(np.log(spp_a), np.log(err_a), 1)[0])
        s_per_spp = float(np.sum(t_a * spp_a) / np.sum(spp_a**2))          # least squares t = a * spp
        spp_needed = (c / e_fast) ** 2
        t_needed = s_per_spp * spp_needed
        amort = t_fast + t_setup / len(IMAGES)
        rec = {"fast": {"time_s": t_fast, "rel_rmse": e_fast, "psnr_db": mf["all"]["all"]["psnr_db"],
                        "per_channel": {c_: mf["all"][c_]["rel_rmse"] for c_ in report.CHANNELS},
                        "centre": mf["centre"]["all"]["rel_rmse"], "outer": mf["outer"]["all"]["rel_rmse"],
                        "negative_energy_fraction": info["negative_energy_fraction"], "metrics": mf},
               "reference": {"spp": args.ref_spp, "time_s": ref_run.time_s,
                             "noise_rel": mf["all"]["all"]["ref_noise_rel"]},
               "trace": tr, "trace_fit": {"c": c, "measured_log_slope": slope, "s_per_spp": s_per_spp},
               "trace_spp_for_fast_error": spp_needed, "trace_time_for_fast_error_s": t_needed,
               "speedup_per_image": t_needed / t_fast, "speedup_incl_setup": t_needed / amort}
        out["images"][img] = rec
        print(f"\n[{img}] reference {args.ref_spp} spp {ref_run.time_s:.0f} s (noise {rec['reference']['noise_rel']:.4f})")
        for t in tr:
            print(f"  trace {t['spp']:5d} spp {t['time_s']:7.2f} s  rel RMSE {100 * t['rel_rmse']:6.2f} %  PSNR {t['psnr_db']:.1f} dB")
        print(f"  fast            {t_fast:7.2f} s  rel RMSE {100 * e_fast:6.2f} %  PSNR {mf['all']['all']['psnr_db']:.1f} dB "
              f"(R {100 * mf['all']['R']['rel_rmse']:.2f}, G {100 * mf['all']['G']['rel_rmse']:.2f}, "
              f"B {100 * mf['all']['B']['rel_rmse']:.2f} %; centre {100 * rec['fast']['centre']:.2f}, "
              f"outer {100 * rec['fast']['outer']:.2f} %)")
        print(f"  trace error fit {c:.3f}/sqrt(spp) (measured slope {slope:.2f}); it reaches {100 * e_fast:.2f} % at "
              f"{spp_needed:.0f} spp = {t_needed:.1f} s -> {t_needed / t_fast:.0f}x the fast path per image, "
              f"{t_needed / amort:.0f}x with the set-up amortised over {len(IMAGES)} images", flush=True)
        write_json(args.out, {**out, "partial": True})          # keep what is measured so far
    errs = [r["fast"]["rel_rmse"] for r in out["images"].values()]
    sp = [r["speedup_per_image"] for r in out["images"].values()]
    sp2 = [r["speedup_incl_setup"] for r in out["images"].values()]
    out["summary"] = {"max_fast_rel_rmse": max(errs), "min_speedup_per_image": min(sp),
                      "min_speedup_incl_setup": min(sp2), "total_time_s": time.perf_counter() - t_all,
                      "meets_2pct": max(errs) <= 0.02, "meets_50x_per_image": min(sp) >= 50,
                      "meets_50x_incl_setup": min(sp2) >= 50}
    print(f"\nsummary: fast rel RMSE <= {100 * max(errs):.2f} %, speed-up >= {min(sp):.0f}x per image, "
          f">= {min(sp2):.0f}x incl. set-up; total {out['summary']['total_time_s']:.0f} s")
    write_json(args.out, out)
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
