"""Dataset job benchmark: samples per hour, 1 -> 2 worker scaling, and the job's overhead per sample.

    python benchmarks/dataset.py                       # trace, 96x64, 16 spp, 12 samples per run
    python benchmarks/dataset.py --method fast --resolution 192x128 --samples 12

After a discarded warm-up run (drjit's on-disk kernel cache), runs of the same config into fresh
folders, side by side in one process:

1. ``workers=1`` (serial, in this process; Mitsuba uses all cores), ``workers=1`` with one render
   thread, and ``workers=2`` (process pool, one render thread each) with the chosen method
   (default: the real simulator, ``trace``): samples/hour from the wall time (including planning,
   pool start-up and scene loads) and in steady state (from the per-sample times), and the 2/1
   ratios. The manifests of 1 and 2 workers are compared (records exactly; image bits).
2. ``workers=1`` with the closed-form ``analytic`` renderer: its render is milliseconds, so the
   job's own per-sample cost (source decode and crop, checksums, fsync, rename, manifest append)
   shows in absolute milliseconds.
3. Ray (``--no-ray`` leaves it out), on a local multi-node cluster started for it
   (:mod:`simcapture.dataset.localcluster`): a head node with 1 CPU, then a second node with 1 CPU
   that cannot see the driver's folder (inputs shipped, outputs streamed back; ``unshare -rm``
   where available). Samples/hour of the chosen method on 1 and on 2 nodes (1 render thread per
   sample), against the pool with 1 and 2 workers x 1 thread from part 1, and the Ray executor's
   overhead per sample against the pool with the ``analytic`` renderer (wall time per sample, the
   driver already connected to the cluster, so Ray's start-up is not in it).

Overhead fraction (aim < 5 %): everything the job spends per sample outside ``renderer.capture``,
over the total sample time, with the scene load (once per worker) counted in, at the measured run
length, and also per sample without the load (the limit for long runs, where one load is shared by
thousands of samples). Results: ``benchmarks/results/dataset.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("RAY_AUTH_MODE", "token")     # Ray 2.60 clusters; read when ray is first imported

from simcapture import io  # noqa: E402
from simcapture.dataset import comparable_record, generate, latest_records, read_manifest  # noqa: E402
from simcapture.dataset.config import config_from_dict  # noqa: E402


def _config(method: str, resolution: str, spp: int) -> dict:
    w, h = (int(x) for x in resolution.lower().split("x"))
    render = {"method": method, "scenes": [str(REPO / "scenes" / "lcd.xml")], "lenses": ["peng2019_3mm_folded"],
              "spp": spp, "film_width_px": w, "film_height_px": h, "defines": {}}
    if method in ("trace", "fast"):
        render["defines"] = {"gt_spp": str(spp), "batches": "4"}
    variations = {"exposure_stops": 0.5, "iso_choices": [50.0, 100.0], "crop_scale": [0.7, 1.0]}
    if method == "analytic":
        variations.update(shift_mm=5.0, yaw_deg=2.0, rotation_deg=1.0)
    return {"job": {"output": "unused", "seed": 2019, "repeats": 1}, "sources": {"images": ["skimage"]},
            "render": render, "variations": variations}


def _run(cfg: dict, out: Path, workers: int, samples: int, threads: int | None = None, **ray) -> dict:
    t0 = time.perf_counter()
    s = generate(config_from_dict(cfg), out=out, workers=workers, limit=samples, progress=False, base=REPO,
                 threads=threads, **ray)
    wall = time.perf_counter() - t0
    if s.fatal or s.run_failed:
        raise SystemExit(f"benchmark run failed: {s.fatal or s.failures}")
    n = s.run_done
    recs = list(latest_records(read_manifest(out / "manifest.jsonl")[0]).values())
    outside = s.sample_s - s.render_s + s.commit_s           # job time outside renderer.capture (incl. loads)
    total = s.sample_s + s.commit_s
    per_sample_s = total / n
    return {
        "workers": workers, "render_threads_per_worker": threads or ("all" if workers == 1 else os.cpu_count() // workers),
        "samples": n, "wall_s": wall,
        "samples_per_hour_wall": 3600.0 * n / wall,
        "samples_per_hour_steady": 3600.0 * workers / ((total - s.load_s) / n),
        "mean_sample_s": per_sample_s, "mean_render_s": s.render_s / n,
        "scene_loads": sum((r.get("load_time_s") or 0) > 0 for r in recs), "scene_load_s_total": s.load_s,
        "overhead_fraction_incl_load": outside / total,
        "overhead_fraction_excl_load": (outside - s.load_s) / (total - s.load_s),
        "overhead_ms_per_sample_excl_load": 1000.0 * (outside - s.load_s) / n,
        "commit_ms_per_sample": 1000.0 * s.commit_s / n,
        # one scene load per worker shared by N samples per worker (the per-sample figures measured here)
        "overhead_fraction_projected": {
            str(N): ((outside - s.load_s) / n + s.load_s / workers / N) / ((total - s.load_s) / n + s.load_s / workers / N)
            for N in (10, 100, 1000)},
        "mean_mc_rel_error": s.mean_mc_rel_error,
        "disk_bytes": s.disk_bytes,
    }


#: a Ray run that stops making progress fails the benchmark instead of waiting forever
RAY_OPTIONS = {"stall_s": 60, "stall_abort_s": 240}


def _ray_figures(cfg: dict, analytic: dict, tmp: Path, samples: int, pool: dict) -> dict:
    """Part 3 (module docstring): Ray on 1 and 2 local nodes against the pool, side by side."""
    import ray

    from simcapture.dataset.localcluster import LocalCluster, can_hide_folders

    driver = tmp / "driver"                  # OUT of the Ray runs: not visible on the second node
    driver.mkdir()
    hide = [driver] if can_hide_folders() else []
    out: dict = {"second_node_sees_out": not hide}
    with LocalCluster(tmp / "cluster") as c:
        c.add_node(1, head=True)
        ray.init(address=c.address, log_to_driver=False)
        try:
            _run(cfg, driver / "ray-warmup", 1, 1, threads=1, executor="ray", ray_options=RAY_OPTIONS)     # the worker's first imports
            out["ray_1_node"] = _run(cfg, driver / "ray1", 1, samples, threads=1, executor="ray", ray_options=RAY_OPTIONS)
            out["ray_1_node_analytic"] = _run(analytic, driver / "ray1-analytic", 1, samples, executor="ray", ray_options=RAY_OPTIONS)
            c.add_node(1, hide=hide)
            deadline = time.monotonic() + 60
            while ray.cluster_resources().get("CPU", 0) < 2 and time.monotonic() < deadline:
                time.sleep(0.5)
            _run(cfg, driver / "ray-warmup2", 2, 2, threads=1, executor="ray", ray_options=RAY_OPTIONS)
            out["ray_2_nodes"] = _run(cfg, driver / "ray2", 2, samples, threads=1, executor="ray", ray_options=RAY_OPTIONS)
            out["ray_2_nodes_analytic"] = _run(analytic, driver / "ray2-analytic", 2, samples, executor="ray", ray_options=RAY_OPTIONS)
        finally:
            ray.shutdown()
    pool_analytic = {w: _run(analytic, tmp / f"pool-analytic-{w}", w, samples, threads=1) for w in (1, 2)}
    r1, r2 = out["ray_1_node"], out["ray_2_nodes"]
    out.update({
        "samples_per_hour_wall": {"ray_1_node": r1["samples_per_hour_wall"], "ray_2_nodes": r2["samples_per_hour_wall"],
                                  "pool_1x1_thread": pool["1"]["samples_per_hour_wall"],
                                  "pool_2x1_thread": pool["2"]["samples_per_hour_wall"]},
        "scaling_2_nodes_over_1_wall": r2["samples_per_hour_wall"] / r1["samples_per_hour_wall"],
        "ray_over_pool_wall": {"1": r1["samples_per_hour_wall"] / pool["1"]["samples_per_hour_wall"],
                               "2": r2["samples_per_hour_wall"] / pool["2"]["samples_per_hour_wall"]},
        "pool_analytic": pool_analytic,
        # wall time per sample of the ms-scale analytic renderer: what running a sample as a Ray task costs
        "overhead_ms_per_sample_vs_pool": {
            str(w): 1000.0 * (out[k]["wall_s"] - pool_analytic[w]["wall_s"]) / samples
            for w, k in ((1, "ray_1_node_analytic"), (2, "ray_2_nodes_analytic"))},
        "wall_ms_per_sample_analytic": {
            **{f"ray_{w}": 1000.0 * out[k]["wall_s"] / samples for w, k in ((1, "ray_1_node_analytic"), (2, "ray_2_nodes_analytic"))},
            **{f"pool_{w}": 1000.0 * pool_analytic[w]["wall_s"] / samples for w in (1, 2)}},
    })
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="trace", choices=("trace", "fast", "analytic"))
    ap.add_argument("--resolution", default="96x64")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--samples", type=int, default=12, help="samples per run (skimage has 13 colour images)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "dataset.json"))
    ap.add_argument("--no-ray", action="store_true", help="leave out the Ray figures (part 3)")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="bench-dataset-"))
    try:
        cfg = _config(args.method, args.resolution, args.spp)
        # warm-up (discarded): drjit caches compiled kernels on disk, so the first run alone would compile
        _run(cfg, tmp / "warmup", 1, 2)
        load_before = os.getloadavg()
        one = _run(cfg, tmp / "w1", 1, args.samples)
        two = _run(cfg, tmp / "w2", 2, args.samples)
        one_t1 = _run(cfg, tmp / "w1t1", 1, args.samples, threads=1)    # worker scaling at 1 render thread each
        m1, m2 = ({k: comparable_record(v) for k, v in latest_records(read_manifest(tmp / w / "manifest.jsonl")[0]).items()}
                  for w in ("w1", "w2"))
        strip = lambda r: {k: v for k, v in r.items() if k not in ("files", "data_sha256", "mc_rel_error")}  # noqa: E731
        same = {"records_except_files": {k: strip(r) for k, r in m1.items()} == {k: strip(r) for k, r in m2.items()},
                "image_files_bitwise_fraction": sum(m1[k]["data_sha256"] == m2.get(k, {}).get("data_sha256")
                                                    for k in m1) / max(1, len(m1))}
        job_only = _run(_config("analytic", args.resolution, 1), tmp / "analytic", 1, args.samples)
        on_ray = None if args.no_ray else _ray_figures(cfg, _config("analytic", args.resolution, 1), tmp, args.samples,
                                                         {"1": one_t1, "2": two})
        load_after = os.getloadavg()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    result = {
        "method": args.method, "resolution": args.resolution, "spp": args.spp, "samples_per_run": args.samples,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "loadavg_1min_before_after": [load_before[0], load_after[0]],
                    "note": "shared machine: other processes' load is in these numbers"},
        "workers_1": one, "workers_2": two,
        "scaling_2_over_1_wall": two["samples_per_hour_wall"] / one["samples_per_hour_wall"],
        "scaling_2_over_1_steady": two["samples_per_hour_steady"] / one["samples_per_hour_steady"],
        "workers_1_threads_1": one_t1,
        "scaling_2x1thread_over_1x1thread_wall": two["samples_per_hour_wall"] / one_t1["samples_per_hour_wall"],
        "scaling_2x1thread_over_1x1thread_steady": two["samples_per_hour_steady"] / one_t1["samples_per_hour_steady"],
        "manifests_identical_1_vs_2_workers": same,
        "analytic_job_overhead": job_only,
        "ray": on_ray,
    }
    io.write_json(args.out, result)
    print(f"{args.method} {args.resolution} {args.spp} spp, {args.samples} samples per run, {os.cpu_count()} cores "
          f"(load avg {load_before[0]:.1f} -> {load_after[0]:.1f})")
    for r in (one, one_t1, two):
        print(f"  {r['workers']} worker(s) x {r['render_threads_per_worker']} thread(s): {r['samples_per_hour_wall']:.0f} samples/h wall, "
              f"{r['samples_per_hour_steady']:.0f} steady; sample {r['mean_sample_s']:.2f} s (render {r['mean_render_s']:.2f} s); "
              f"overhead {100 * r['overhead_fraction_incl_load']:.1f} % incl. {r['scene_loads']} scene load(s) "
              f"({r['scene_load_s_total']:.1f} s), {100 * r['overhead_fraction_excl_load']:.2f} % without; "
              f"projected at 100 / 1000 samples per worker: {100 * r['overhead_fraction_projected']['100']:.1f} % / "
              f"{100 * r['overhead_fraction_projected']['1000']:.2f} %")
    print(f"  scaling 1 -> 2 workers: x{result['scaling_2_over_1_wall']:.2f} (wall), x{result['scaling_2_over_1_steady']:.2f} "
          f"(steady) against 1 worker with all threads; x{result['scaling_2x1thread_over_1x1thread_wall']:.2f} (wall), "
          f"x{result['scaling_2x1thread_over_1x1thread_steady']:.2f} (steady) against 1 worker x 1 thread")
    print(f"  1 vs 2 workers: records identical (minus timings and checksums): {same['records_except_files']}; "
          f"samples with bitwise-identical image files: {100 * same['image_files_bitwise_fraction']:.0f} %")
    print(f"  job overhead per sample (analytic renderer): {job_only['overhead_ms_per_sample_excl_load']:.1f} ms "
          f"(commit + manifest {job_only['commit_ms_per_sample']:.1f} ms)")
    if on_ray:
        sph = on_ray["samples_per_hour_wall"]
        print(f"  Ray ({args.method}, 1 thread per sample): {sph['ray_1_node']:.0f} samples/h on 1 node, "
              f"{sph['ray_2_nodes']:.0f} on 2 (x{on_ray['scaling_2_nodes_over_1_wall']:.2f}); pool 1 / 2 workers "
              f"{sph['pool_1x1_thread']:.0f} / {sph['pool_2x1_thread']:.0f}; Ray/pool x{on_ray['ray_over_pool_wall']['1']:.2f} "
              f"/ x{on_ray['ray_over_pool_wall']['2']:.2f}")
        ov = on_ray["overhead_ms_per_sample_vs_pool"]
        print(f"  Ray overhead per sample vs pool (analytic, wall): {ov['1']:.0f} ms (1 node vs 1 worker), "
              f"{ov['2']:.0f} ms (2 nodes vs 2 workers); second node sees OUT: {on_ray['second_node_sees_out']}")
    print(f"  -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
