"""Benchmark: fast PSF path vs full trace on three scikit-image images, 3 mm folded lens, one run.

Run: ``python benchmarks/fast_vs_trace.py --images skimage:astronaut`` (19 min at load average ~10 on 2 cores,
the decomposition included; each further image adds its reference and traces, ~3 min); writes
``benchmarks/results/fast_vs_trace.json`` (after each image, with ``"partial": true`` until the end).

For each image (``skimage:astronaut``, ``skimage:coffee``, ``skimage:chelsea``) on the default scene
(``scenes/lcd.xml``: ``peng2019_3mm_folded``, display at 1.2 m, peak-energy focus) at a reduced
film grid and band set (``--resolution``, ``--bands``; both paths use the same), measured side by
side in this process:

1. a reference trace (``--ref-spp`` in 8 independent batches, every pixel traced);
2. the trace at ``--trace-spp`` (each an independent render), timed;
3. the fast path (``FastSettings()`` defaults; its set-up -- pilot trace, PSF map, eigen-PSFs -- is
   timed once and reported apart: a dataset reuses it for every image), timed per image as the best of
   ``--repeats`` applications to the same image (the first, which also fills the operators' transform caches,
   is reported apart): the machine's load only ever adds time.

Errors are the noise-corrected relative RMSE and PSNR of the camera channels against the reference
(:mod:`simcapture.report`). The trace's error follows ``c / sqrt(spp)`` (the fit and its measured
points are printed); the spp and time at which the trace reaches the fast path's error come from
that fit and the measured seconds per spp. Ratios are printed with and without the fast set-up
(amortised over the images), the per-image one with its uncertainty from the fast error's (the trace's time
goes as ``error⁻²``). The summary says whether the goal (<= 1 % at >= 100x less time per image) is met. The
load average of the machine is recorded at the start and the end.

**Error decomposition** (``--decompose``, on the first image): each candidate cause of the fast path's error
floor is isolated by a second fast configuration that changes only that cause, and measured as the relative
RMS difference of the two renders (camera channels, the same region, relative to the reference's RMS): a
fast-vs-fast difference carries no trace noise.

- ``psf_ray_noise``: the default with another PSF-map seed: ``D / sqrt(2)`` is the Monte Carlo noise of a
  ``rays_per_psf`` map; ``rays x4`` (same seed stream, 4x rays) checks its ``1/sqrt(rays)`` scaling.
- ``eigen_truncation``: the same map with ``max_rank`` 192 / ``tail_max_rank`` 48 / ``rank_tol`` 1e-4.
- ``core_tail_split``: the same map with twice the full-resolution core (``core_half_px`` 36, the default 18): the
  tail's binning moves out by 18 px. (``tail_factor`` 1 is no test: the binning factor is at least ``ceil(half / tail_max_half)``,
  11 for this scene's 866-px supersampled half-width, and an unsplit 1733-px kernel bank would need ~3 GB a band.)
- ``field_interpolation``: 2x the rings (``n_rings`` 20); ``band_interpolation``: 8 sub-wavelengths per band
  instead of 4. Both trace other PSFs, so their difference holds two maps' ray noise: ``2 sigma^2`` is subtracted.
- ``pixel_integral``: ``supersample`` 3 instead of 2 (the display integrated over 9 cells per film pixel): what
  the default's box-filtered source (``source_filter="box"``, :mod:`simcapture.psf.pixel_source`) leaves;
  ``pixel_integral_point_source``: the same step with the former point-sampled source (``"point"``, both
  at supersample 2 and 3), side by side.

The variants that keep the default's PSF map take it from a PSF-map cache (a temporary folder; the default's own
set-up is timed with the map traced, a miss).

**Sweep** (``--sweep``, on the first image only; ``fast_vs_trace.json`` is then left as it was): the configurations
of :data:`SWEEP` (or ``--sweep-json``: rows ``[name, FastSettings changes, sub-wavelengths or null]``) against the same
reference, each with its error, time per image (best of ``--repeats`` wall-clock applications, and the process's
CPU seconds) and **figure of merit** ``1 / (err² t)``: the trace's time goes as ``err⁻²``, so the speed-up
``t_trace(err) / t`` is proportional to it. Its ratio to the first row has a paired jackknife error (the same
reference batch left out of both errors). ``--sweep-cost cpu`` ranks by CPU seconds (a shared machine's load moves
wall-clock times by 2x between rows); ``--ref-cache`` keeps the reference in the temporary folder for the next sweep.
Writes ``benchmarks/results/fast_sweep.json`` (``--sweep-out``). Run: ``python benchmarks/fast_vs_trace.py --images
skimage:astronaut --sweep --no-decompose --ref-spp 1024`` (~10 min idle).

The **trace reference's own noise** is subtracted from every error against it (module :mod:`simcapture.report`);
the uncertainty of that noise-corrected error is the jackknife over the reference's batches. The sum of the
components' squares is compared with the total's square: what is left is a bias none of the knobs moves.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from simcapture import report
from simcapture.io import write_json
from simcapture.psf.fast import FastSettings

IMAGES = ("skimage:astronaut", "skimage:coffee", "skimage:chelsea")

#: the decomposition's configurations: (name, FastSettings changes, sub-wavelengths per band or None)
VARIANTS = (
    ("seed 1", {"seed": 1}, None),
    ("rays x4", {"rays_per_psf": 4 * FastSettings().rays_per_psf}, None),
    ("rank 192", {"max_rank": 192, "tail_max_rank": 48, "rank_tol": 1e-4}, None),
    ("core x2", {"core_half_px": 2 * FastSettings().core_half_px}, None),
    ("rings 20", {"n_rings": 20}, None),
    ("8 sub-wavelengths", {}, 8),
    ("supersample 3", {"supersample": 3}, None),
    ("point source", {"source_filter": "point"}, None),
    ("point source, supersample 3", {"source_filter": "point", "supersample": 3}, None),
)


def rel_diff(a_ch: np.ndarray, b_ch: np.ndarray, ref_ch: np.ndarray, mask: np.ndarray) -> float:
    """RMS of ``a - b`` (camera channels ``(3, H, W)``) over ``mask``, relative to the reference's RMS there."""
    d = (np.asarray(a_ch, np.float64) - b_ch)[:, mask]
    return float(np.sqrt(np.mean(d ** 2) / np.mean(np.asarray(ref_ch, np.float64)[:, mask] ** 2)))


def batches_error(test_ch: np.ndarray, ref_batches_ch: np.ndarray, mask: np.ndarray) -> float:
    """Noise-corrected relative RMSE of ``test_ch`` against the mean of ``ref_batches_ch (K, 3, H, W)`` (its
    variance-of-the-mean the noise subtracted)."""
    var = ref_batches_ch.var(axis=0, ddof=1) / ref_batches_ch.shape[0]
    return report.error_metrics(test_ch, ref_batches_ch.mean(axis=0), var, {"all": mask})["all"]["all"]["rel_rmse"]


def leave_one_out_errors(test_ch: np.ndarray, ref_batches_ch: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """:func:`batches_error` against each leave-one-out set of the K reference batches (kept to pair two
    configurations' errors on the same reference)."""
    return np.array([batches_error(test_ch, np.delete(ref_batches_ch, i, axis=0), mask)
                     for i in range(ref_batches_ch.shape[0])])


def jackknife_se(loo: np.ndarray) -> float:
    """Jackknife standard error of a statistic from its K leave-one-out values."""
    K = loo.size
    return float(np.sqrt((K - 1) / K * np.sum((loo - loo.mean()) ** 2)))


def jackknife_error(test_ch: np.ndarray, ref_batches_ch: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """Noise-corrected relative RMSE of ``test_ch`` against the mean of ``ref_batches_ch (K, 3, H, W)`` and its
    jackknife standard error over the K batches (leave one out: mean and variance-of-the-mean of K - 1)."""
    return batches_error(test_ch, ref_batches_ch, mask), jackknife_se(leave_one_out_errors(test_ch, ref_batches_ch, mask))


def measure_config(sess, L, base: FastSettings, change: dict, sub: int | None, ref_b_ch: np.ndarray,
                   mask: np.ndarray, repeats: int = 1, keep: list | None = None) -> tuple[np.ndarray, dict]:
    """One fast configuration (``base`` with ``change``; ``sub`` sub-wavelengths per band or None) on radiance
    ``L``: its camera channels and a row with its set-up, time per image (best of ``repeats``), noise-corrected
    error against the reference batches ``ref_b_ch`` (jackknife) and operator ranks. ``keep``: a list the
    renderer is appended to (to time it again later)."""
    from dataclasses import replace

    fr, t_setup = report.make_fast(sess, replace(base, **change), sub_wavelengths=sub)
    E, t_img, _ = report.fast_bands(fr, sess, L)
    t_img, cpu = [t_img], []
    for _ in range(repeats - 1):
        c0 = time.process_time()
        t_img.append(report.fast_bands(fr, sess, L)[1])
        cpu.append(time.process_time() - c0)
    ch = report.to_channels(sess, E)
    loo = leave_one_out_errors(ch, ref_b_ch, mask)
    if keep is not None:
        keep.append(fr)
    return ch, {"change": change | ({"sub_wavelengths": sub} if sub else {}), "setup_s": t_setup,
                "time_s": min(t_img), "times_s": t_img, "cpu_s": min(cpu) if cpu else float("nan"),
                "rel_rmse": batches_error(ch, ref_b_ch, mask), "rel_rmse_se": jackknife_se(loo),
                "rel_rmse_leave_one_out": loo.tolist(), "core_tail_ranks": fr.info["core_tail_ranks"],
                "n_nodes": fr.info["n_nodes"][0]}


def cached_reference(sess, L, spp: int, seed: int, key: dict | None, folder=None):
    """:func:`simcapture.report.reference` (8 batches), kept in ``folder`` (default: the system's temporary folder)
    under a hash of ``key`` (the scene file's text, its defines and the image), ``spp`` and ``seed`` when ``key`` is
    given (``--ref-cache``: repeated sweeps on one reference); ``None``: traced."""
    if not key:
        return report.reference(sess, L, spp, 8, seed=seed)
    from simcapture.io import atomic_path, sha256_json

    path = Path(folder or tempfile.gettempdir()) / "fast_vs_trace_ref" / (sha256_json(
        {**key, "spp": spp, "seed": seed})[:24] + ".npz")
    if path.exists():
        z = np.load(path)
        run = report.TraceRun(z["mean"], z["batches"], float(z["time_s"]), spp)
        print(f"  reference from {path}")
    else:
        run = report.trace_bands(sess, L, spp, 8, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, mean=run.mean, batches=run.batches, time_s=run.time_s)
    ch_b = report.to_channels(sess, run.batches)
    return report.to_channels(sess, run.mean), ch_b.var(axis=0, ddof=1) / ch_b.shape[0], run


def decompose(sess, L, E_default, ref_ch, ref_b_ch, mask, log=print, base: FastSettings | None = None,
              variants=VARIANTS, repeats: int = 1) -> dict:
    """The error decomposition of the module docstring, for one image (radiance ``L``; ``E_default`` its render
    with ``base``, default ``FastSettings()``); each variant's time per image is the best of ``repeats``."""
    base = base or FastSettings()
    ch0 = report.to_channels(sess, E_default)
    rows, chans = {}, {}
    for name, change, sub in variants:
        ch, rows[name] = measure_config(sess, L, base, change, sub, ref_b_ch, mask, repeats)
        chans[name] = ch
        r = rows[name]
        r["diff_to_default"] = rel_diff(ch, ch0, ref_ch, mask)
        log(f"  [{name:>18s}] set-up {r['setup_s']:6.1f} s, {r['time_s']:5.2f} s/image: differs from the default by "
            f"{100 * r['diff_to_default']:.3f} %; vs reference {100 * r['rel_rmse']:.3f} ± {100 * r['rel_rmse_se']:.3f} %",
            flush=True)
    sig = rows["seed 1"]["diff_to_default"] / np.sqrt(2)
    d4 = rows["rays x4"]["diff_to_default"]

    def less_noise(d, n2):   # a difference with n2 maps' worth of ray noise removed
        return float(np.sqrt(max(d * d - n2 * sig * sig, 0.0)))

    comp = {"psf_ray_noise": float(sig),
            "psf_ray_noise_at_4x_rays": float(np.sqrt(max(d4 * d4 - sig * sig, 0.0))),
            "eigen_truncation": rows["rank 192"]["diff_to_default"],
            "core_tail_split": rows["core x2"]["diff_to_default"],
            "field_interpolation": less_noise(rows["rings 20"]["diff_to_default"], 2),
            "band_interpolation": less_noise(rows["8 sub-wavelengths"]["diff_to_default"], 2),
            "pixel_integral": rows["supersample 3"]["diff_to_default"]}
    extra = {}
    if "point source" in chans and "point source, supersample 3" in chans:
        extra["pixel_integral_point_source"] = rel_diff(chans["point source"], chans["point source, supersample 3"],
                                                        ref_ch, mask)
    return {"variants": rows, "components": comp, "before_after": extra}


#: the sweep's configurations (``--sweep``): (name, FastSettings changes, sub-wavelengths per band or None)
SWEEP = (
    ("default", {}, None),
    ("core 18", {"core_half_px": 18}, None),
    ("core 24", {"core_half_px": 24}, None),
    ("core 36", {"core_half_px": 36}, None),
    ("tail rank 48", {"tail_max_rank": 48}, None),
    ("core 24, tail rank 48", {"core_half_px": 24, "tail_max_rank": 48}, None),
    ("core 24, tail rank 48, rank 64", {"core_half_px": 24, "tail_max_rank": 48, "max_rank": 64}, None),
    ("core 24, tail rank 48, rank 80", {"core_half_px": 24, "tail_max_rank": 48, "max_rank": 80}, None),
    ("core 24, tail rank 48, rank 128", {"core_half_px": 24, "tail_max_rank": 48, "max_rank": 128}, None),
    ("rings 14, core 24, tail rank 48", {"n_rings": 14, "core_half_px": 24, "tail_max_rank": 48}, None),
    ("rings 20, core 24, tail rank 48", {"n_rings": 20, "core_half_px": 24, "tail_max_rank": 48}, None),
    ("rings 20, core 24, tail rank 48, rank 80", {"n_rings": 20, "core_half_px": 24, "tail_max_rank": 48,
                                                  "max_rank": 80}, None),
)


def sweep(sess, L, base: FastSettings, ref_b_ch, mask, fit: dict, configs=SWEEP, repeats: int = 3,
          cost: str = "wall", rounds: int = 0, log=print) -> dict:
    """Each configuration's error, time per image and figure of merit ``1 / (err² t)`` (s⁻¹), with the speed-up
    over the trace it implies (``fit``: the trace's ``c`` of ``err = c / sqrt(spp)`` and ``s_per_spp``, measured in
    this run: ``t_trace = s_per_spp (c / err)²``). The ratio of a configuration's figure to the first one's has a
    paired jackknife error (the same reference batches left out of both errors). ``cost``: ``"wall"`` (the best
    wall-clock time: the figure on an idle machine) or ``"cpu"`` (the process's CPU seconds of the best repeat, all
    FFT threads) ranks the configurations; both are recorded. ``rounds`` > 0: all renderers are kept (memory: their
    transform caches) and, after the last is built, applied once each in turn for ``rounds`` rounds; the time is
    then the best over the repeats and the rounds (a shared machine's load drifts between rows, not within a round)."""
    if cost not in ("wall", "cpu"):
        raise ValueError(f"cost must be 'wall' or 'cpu', got {cost!r}")
    rows, kept = {}, [] if rounds > 0 else None
    for name, change, sub in configs:
        _, rows[name] = measure_config(sess, L, base, change, sub, ref_b_ch, mask, max(2, repeats), keep=kept)
        r = rows[name]
        log(f"  [{name:>42s}] set-up {r['setup_s']:5.1f} s, {r['time_s']:5.2f} s/image ({r['cpu_s']:5.2f} CPU s), "
            f"rel RMSE {100 * r['rel_rmse']:.3f} ± {100 * r['rel_rmse_se']:.3f} %, ranks {r['core_tail_ranks'][0]}, "
            f"{r['n_nodes']} nodes", flush=True)
    for _ in range(rounds):
        for r, fr in zip(rows.values(), kept):
            c0 = time.process_time()
            r["times_s"].append(report.fast_bands(fr, sess, L)[1])
            r["cpu_s"] = min(r["cpu_s"], time.process_time() - c0)
            r["time_s"] = min(r["times_s"])
    first = next(iter(rows.values()))
    t0 = first["time_s"] if cost == "wall" else first["cpu_s"]
    loo0 = np.array(first["rel_rmse_leave_one_out"])
    for name, row in rows.items():
        e, t = row["rel_rmse"], row["time_s"] if cost == "wall" else row["cpu_s"]
        row["merit_per_s"] = 1.0 / (e * e * t) if e > 0 else float("inf")
        row["speedup_per_image"] = fit["s_per_spp"] * (fit["c"] / e) ** 2 / row["time_s"] if e > 0 else float("inf")
        row["merit_vs_first"] = first["rel_rmse"] ** 2 * t0 / (e * e * t)
        row["merit_vs_first_se"] = jackknife_se(loo0 ** 2 / np.array(row["rel_rmse_leave_one_out"]) ** 2) * t0 / t
        log(f"  [{name:>42s}] {row['time_s']:5.2f} s/image ({row['cpu_s']:5.2f} CPU s), rel RMSE "
            f"{100 * row['rel_rmse']:.3f} %: 1/(err² t) = {row['merit_vs_first']:.2f} ± {row['merit_vs_first_se']:.2f} "
            f"x the first ({cost} time), speed-up {row['speedup_per_image']:.0f}x (wall)", flush=True)
    best = max(rows, key=lambda k: rows[k]["merit_per_s"])
    return {"configs": rows, "best": best, "trace_fit": fit, "cost": cost, "rounds": rounds}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/lcd.xml")
    ap.add_argument("--resolution", default="180x120")
    ap.add_argument("--bands", default="400:700:4")
    ap.add_argument("--ref-spp", type=int, default=512)
    ap.add_argument("--trace-spp", default="16,64,256")
    ap.add_argument("--images", default=",".join(IMAGES), help="comma-separated display images")
    ap.add_argument("--repeats", type=int, default=3, help="fast applications per image; the best is its time")
    ap.add_argument("--decompose", action=argparse.BooleanOptionalAction, default=True,
                    help="measure the fast error's causes on the first image (see the module docstring)")
    ap.add_argument("--sweep", action=argparse.BooleanOptionalAction, default=False,
                    help="on the first image, measure 1/(err² t) of the configurations of SWEEP (or --sweep-json) "
                         "and write them to --sweep-out")
    ap.add_argument("--sweep-json", default=None,
                    help="a JSON file of [name, FastSettings changes, sub-wavelengths or null] rows to sweep instead")
    ap.add_argument("--sweep-cost", choices=("wall", "cpu"), default="wall",
                    help="the time in the sweep's figure of merit: wall clock (idle machine) or CPU seconds (shared)")
    ap.add_argument("--sweep-rounds", type=int, default=0,
                    help="after building all the sweep's renderers, time them in turn for this many rounds")
    ap.add_argument("--sweep-out", default=str(Path(__file__).parent / "results" / "fast_sweep.json"))
    ap.add_argument("--ref-cache", action=argparse.BooleanOptionalAction, default=False,
                    help="keep the reference trace in the temporary folder and reuse it (sweeps on one reference)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "fast_vs_trace.json"))
    args = ap.parse_args(argv)
    configs = SWEEP
    if args.sweep_json:
        import json

        configs = tuple((str(n), dict(c), None if sub is None else int(sub))
                        for n, c, sub in json.loads(Path(args.sweep_json).read_text()))
        for _, c, _ in configs:
            bad = set(c) - set(FastSettings.__dataclass_fields__)
            if bad:
                raise SystemExit(f"--sweep-json: unknown FastSettings fields {sorted(bad)}")
    if args.repeats < 1:
        raise SystemExit(f"--repeats must be >= 1, got {args.repeats}")
    from simcapture.render import CaptureSession

    t_all = time.perf_counter()
    load_start = os.getloadavg()
    cache = tempfile.TemporaryDirectory(prefix="fast_vs_trace_psf_")
    base = FastSettings(cache_dir=cache.name)
    defines = {"resolution": args.resolution, "bands": args.bands, "lens": "peng2019_3mm_folded"}
    sess = CaptureSession(args.scene, defines=defines)
    fr, t_setup = report.make_fast(sess, base)
    print(f"scene {args.scene} {defines}: {sess.variant}, sensor_z {sess.plan.sensor_z_mm:.3f} mm, "
          f"pitch {sess.params.pixel_pitch_um:.1f} um, bands {sess.bands.center_nm.tolist()} nm")
    print(f"fast set-up (one-off): {t_setup:.1f} s; ranks {fr.info['ranks']}, kernel half-width {fr.half_px} px, "
          f"captured PSF energy >= {fr.info['captured_energy_min']:.4f}, tracer {fr.info['tracer']}", flush=True)
    spps = [int(s) for s in args.trace_spp.split(",") if s]
    out = {"defines": defines, "ref_spp": args.ref_spp, "fast_setup_s": t_setup, "fast_info": {
        k: v for k, v in fr.info.items() if k != "settings"}, "fast_settings": fr.info["settings"], "images": {}}
    images = [x for x in args.images.split(",") if x]
    for i, img in enumerate(images):
        L = report.display_radiance(sess, img)
        ref_ch, ref_var, ref_run = cached_reference(sess, L, args.ref_spp, 100 + i,
                                                    args.ref_cache and {"scene": Path(args.scene).read_text(),
                                                                       "defines": defines, "image": img})
        masks = report.regions(fr.footprint(sess.panel_geometry()))
        E, t_first, info = report.fast_bands(fr, sess, L)
        t_reps = [t_first] + [report.fast_bands(fr, sess, L)[1] for _ in range(args.repeats - 1)]
        t_fast = min(t_reps)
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
        if not e_fast > 0:
            print(f"  the fast error is below the {args.ref_spp}-spp reference's noise: no speed-up (raise --ref-spp)")
        spp_needed = (c / e_fast) ** 2 if e_fast > 0 else float("nan")
        t_needed = s_per_spp * spp_needed
        amort = t_fast + t_setup / len(images)
        rec = {"fast": {"time_s": t_fast, "times_s": t_reps, "rel_rmse": e_fast, "psnr_db": mf["all"]["all"]["psnr_db"],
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
        reps = ", ".join(f"{t:.2f}" for t in t_reps)
        print(f"  fast            {t_fast:7.2f} s  (best of {len(t_reps)}: {reps} s) rel RMSE {100 * e_fast:6.2f} %  PSNR {mf['all']['all']['psnr_db']:.1f} dB "
              f"(R {100 * mf['all']['R']['rel_rmse']:.2f}, G {100 * mf['all']['G']['rel_rmse']:.2f}, "
              f"B {100 * mf['all']['B']['rel_rmse']:.2f} %; centre {100 * rec['fast']['centre']:.2f}, "
              f"outer {100 * rec['fast']['outer']:.2f} %)")
        print(f"  trace error fit {c:.3f}/sqrt(spp) (measured slope {slope:.2f}); it reaches {100 * e_fast:.2f} % at "
              f"{spp_needed:.0f} spp = {t_needed:.1f} s -> {t_needed / t_fast:.0f}x the fast path per image, "
              f"{t_needed / amort:.0f}x with the set-up amortised over {len(images)} images", flush=True)
        e_fast_j, e_fast_se = jackknife_error(report.to_channels(sess, E), report.to_channels(sess, ref_run.batches),
                                              masks["all"])
        rec["fast"]["rel_rmse_jackknife_se"] = e_fast_se
        rec["speedup_per_image_se"] = (2.0 * e_fast_se / e_fast * rec["speedup_per_image"] if e_fast > 0
                                       else float("nan"))
        print(f"  speed-up per image {rec['speedup_per_image']:.0f} ± {rec['speedup_per_image_se']:.0f}x "
              f"(trace {t_needed:.1f} s to reach {100 * e_fast:.2f} % on its fit vs fast {t_fast:.2f} s, side by side)",
              flush=True)
        print(f"  fast rel RMSE {100 * e_fast_j:.3f} ± {100 * e_fast_se:.3f} % (jackknife over the reference's "
              f"{ref_run.batches.shape[0]} batches; raw {100 * mf['all']['all']['rel_rmse_raw']:.2f} %, "
              f"reference noise {100 * mf['all']['all']['ref_noise_rel']:.2f} % subtracted)", flush=True)
        if args.decompose and i == 0:
            print("  error decomposition (fast vs fast, no trace noise):", flush=True)
            dec = decompose(sess, L, E, ref_ch, report.to_channels(sess, ref_run.batches), masks["all"], base=base,
                            repeats=args.repeats)
            c = dec["components"]
            quad = float(np.sqrt(sum(v * v for k, v in c.items() if k != "psf_ray_noise_at_4x_rays")))
            dec["total"] = {"fast_rel_rmse": e_fast_j, "fast_rel_rmse_se": e_fast_se,
                            "reference_noise_rel": mf["all"]["all"]["ref_noise_rel"], "components_quadrature": quad,
                            "unexplained": float(np.sqrt(max(e_fast_j ** 2 - quad ** 2, 0.0))),
                            "dominant": max((k for k in c if k != "psf_ray_noise_at_4x_rays"), key=c.get)}
            rec["decomposition"] = dec
            for k, v in c.items():
                print(f"    {k:28s} {100 * v:6.3f} %", flush=True)
            for k, v in dec["before_after"].items():
                print(f"    {k:28s} {100 * v:6.3f} %  (before; the default's box source leaves pixel_integral "
                      f"{100 * c['pixel_integral']:.3f} %)", flush=True)
            print(f"    {'quadrature sum':28s} {100 * quad:6.3f} %  of the total {100 * e_fast_j:.3f} ± "
                  f"{100 * e_fast_se:.3f} %; unexplained {100 * dec['total']['unexplained']:.3f} %; dominant: "
                  f"{dec['total']['dominant']}", flush=True)
        if args.sweep and i == 0:
            print("  sweep (the same reference; figure of merit 1/(err² t), the trace's time going as err⁻²):",
                  flush=True)
            sw = sweep(sess, L, base, report.to_channels(sess, ref_run.batches), masks["all"],
                       rec["trace_fit"], configs=configs, repeats=args.repeats, cost=args.sweep_cost,
                       rounds=args.sweep_rounds)
            sw.update(defines=defines, ref_spp=args.ref_spp, image=img, load_average_start=list(load_start),
                      load_average_end=list(os.getloadavg()), total_time_s=time.perf_counter() - t_all)
            write_json(args.sweep_out, sw)
            print(f"  best: {sw['best']}; load average {load_start[0]:.1f} -> {os.getloadavg()[0]:.1f}; "
                  f"wrote {args.sweep_out} (the sweep measures the first image only; {args.out} is left as it was)")
            return {**out, "sweep": sw}
        write_json(args.out, {**out, "partial": True})          # keep what is measured so far
    errs = [r["fast"]["rel_rmse"] for r in out["images"].values()]
    sp = [r["speedup_per_image"] for r in out["images"].values()]
    sp2 = [r["speedup_incl_setup"] for r in out["images"].values()]
    ses = [r["fast"]["rel_rmse_jackknife_se"] for r in out["images"].values()]
    out["summary"] = {"max_fast_rel_rmse": max(errs), "max_fast_rel_rmse_se": ses[int(np.argmax(errs))],
                      "min_speedup_per_image": min(sp), "min_speedup_incl_setup": min(sp2),
                      "total_time_s": time.perf_counter() - t_all, "load_average_start": list(load_start),
                      "load_average_end": list(os.getloadavg()),
                      "meets_1pct": max(errs) <= 0.01, "meets_100x_per_image": min(sp) >= 100,
                      "meets_goal": max(errs) <= 0.01 and min(sp) >= 100}
    sm = out["summary"]
    print(f"\nsummary: fast rel RMSE <= {100 * max(errs):.2f} ± {100 * sm['max_fast_rel_rmse_se']:.2f} % "
          f"({'meets' if sm['meets_1pct'] else 'misses'} <= 1 %), speed-up >= {min(sp):.0f}x per image "
          f"({'meets' if sm['meets_100x_per_image'] else 'misses'} >= 100x), >= {min(sp2):.0f}x incl. set-up; "
          f"total {sm['total_time_s']:.0f} s, load average {load_start[0]:.1f} -> {sm['load_average_end'][0]:.1f}")
    write_json(args.out, out)
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
