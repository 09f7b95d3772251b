"""Render benchmark: film-plane sensor vs perspective, time per band, time/error vs spp, memory.

Run: ``python benchmarks/render.py [--quick]`` (writes ``benchmarks/results/render.json``).

1. **Sensor cost.** The same scene (scenes/lcd.xml: folded 3 mm lens mesh, display texture) rendered
   by Mitsuba's C++ ``path`` integrator (max_depth 5) through (a) the Python ``filmplane`` sensor and
   (b) Mitsuba's built-in ``perspective`` sensor at the film position with the film's field of
   view, same film and spp; rays/s of each (median of runs in alternation, compile excluded) and their ratio. Also the
   ``lensfollow`` integrator through :meth:`RenderScene.render_pixels` (what the capture uses).
2. **Time per band** of a capture (band 1 includes the kernel compile, later bands reuse it).
3. **Time and MC error vs spp** (4 independent batches), with log-log slopes (expected ~1 and -0.5).
4. **Continuous vs band dispersion**: time per sample of per-sample wavelengths against one IOR per band
   (same scene, same band, renders in alternation).
5. **Peak memory** (max RSS of a fresh process) of a one-band render at 1024x683 and 6000x4000
   (samples in chunks of 2^22 lanes: memory is bounded by the chunk, not the film).
6. **Throughput** (``--parts throughput``): camera samples/s per band of a default-scene capture
   (600x400, 64 spp in 4 batches, GT at 64 spp; ``--throughput-bands`` sets the band list), each capture in a
   fresh process; with ``--baseline-src DIR`` (a checkout of an earlier commit, e.g. ``git worktree add
   /tmp/base main``) the same capture of that code runs in alternation with this one (``--throughput-rounds``
   rounds each), so the before/after ratio is measured side by side on the same machine state.
7. **Lens mesh A/B** (``--parts mesh --baseline-src DIR``): the baseline checkout's lens tessellation against this
   one's in one process and one loaded scene (only the lens buffers swap), 600x400 x 16 spp renders in
   alternation with the same seeds: triangles, measured sag error, pairwise samples/s ratios (wall and process
   CPU time: on a shared machine the CPU-time ratio is the steadier), and the change of the image mean.
8. **Flat face A/B** (``--parts flat``): ``lensfollow`` with the plate's plane front in closed form (the default)
   against the mesh alone, in one process and one loaded scene, 600x400 x 16 spp renders in alternation with the
   same seeds and a random display texture: pairwise samples/s ratios (wall, CPU) and how far the images differ.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_MEM_CHILD = r"""
import json, resource, sys, time
import numpy as np
from simcapture.render.params import resolve_params
from simcapture.render.scene import plan_scene, RenderScene
res, spp = sys.argv[1], int(sys.argv[2])
plan = plan_scene(resolve_params("scenes/lcd.xml", {"resolution": res}))
rs = RenderScene(plan)
tex_w, tex_h = plan.display["texture_px"]
rs.set_display(np.full((tex_h, tex_w), 1e-3, np.float32))
rs.set_eta(1.49)
t = time.perf_counter()
img = rs.render_pixels("camera", None, spp, 1)
dt = time.perf_counter() - t
print(json.dumps({"resolution": res, "spp": spp, "time_s": dt, "samples": int(img.size * spp),
                  "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))
"""


_THROUGHPUT_CHILD = r"""
import json, os, resource, sys, time
import drjit as dr
from simcapture.render.session import CaptureSession
t = time.perf_counter()
sess = CaptureSession("scenes/lcd.xml", {"bands": sys.argv[1]})
load = time.perf_counter() - t
ru = resource.getrusage(resource.RUSAGE_SELF)
rec = sess.capture(None, sys.argv[2], seed=0)
ru2 = resource.getrusage(resource.RUSAGE_SELF)
cpu_s = (ru2.ru_utime + ru2.ru_stime) - (ru.ru_utime + ru.ru_stime)
pb = rec["bands"]["per_band"]
p = sess.params
n_cam = p.resolution[0] * p.resolution[1] * p.spp
print(json.dumps({"resolution": list(p.resolution), "spp": p.spp, "gt_spp": p.gt_spp, "batches": p.batches,
                  "threads": dr.thread_count(), "session_load_s": load, "times_s": rec["times_s"],
                  "per_band": [{k: b[k] for k in ("center_nm", "time_s", "camera_samples_per_s", "jit")} for b in pb],
                  "samples_per_s_incl_gt": n_cam * len(pb) / (rec["times_s"]["render"]),
                  "capture_cpu_s": cpu_s, "cpu_samples_per_s_incl_gt": n_cam * len(pb) / cpu_s * os.cpu_count(),
                  "mc_rel_error": rec["mc_rel_error"], "triangles": rec["lens_mesh"].get("triangles")}))
"""


def throughput(bands="400:490:3", baseline_src=None, rounds=1):
    """Camera samples/s per band at the default scene (see the module docstring, part 6)."""
    import os
    import tempfile

    srcs = {"current": ROOT} | ({"baseline": Path(baseline_src).resolve()} if baseline_src else {})
    runs = {k: [] for k in srcs}
    for r in range(rounds):
        for name, src in srcs.items():
            env = dict(os.environ, PYTHONPATH=str(src))
            with tempfile.TemporaryDirectory() as tmp:
                proc = subprocess.run([sys.executable, "-c", _THROUGHPUT_CHILD, bands, tmp], cwd=src, env=env,
                                      capture_output=True, text=True)
            lines = [l for l in proc.stdout.splitlines() if l.startswith("{")]
            if proc.returncode != 0 or not lines:
                raise RuntimeError(f"throughput child ({name}, {src}) failed: {proc.stderr.strip()[-2000:]}")
            runs[name].append(json.loads(lines[-1]))
            print(f"throughput {name} round {r}: per band "
                  f"{[round(b['camera_samples_per_s'] / 1e6, 2) for b in runs[name][-1]['per_band']]} M/s", flush=True)

    def summary(rs):
        per = np.array([[b["camera_samples_per_s"] for b in x["per_band"]] for x in rs])
        return {"per_band_median_samples_per_s": np.median(per, axis=0).tolist(),
                "median_samples_per_s": float(np.median(per)),
                "samples_per_s_incl_gt": float(np.median([x["samples_per_s_incl_gt"] for x in rs])),
                # the capture's process CPU time x cores (whole capture incl. GT and the sensor/ISP stages): the
                # steadier figure when other jobs share the machine
                "cpu_samples_per_s_incl_gt": float(np.median([x["cpu_samples_per_s_incl_gt"] for x in rs]))}

    out = {"bands": bands, "rounds": rounds, "runs": runs, **{f"{k}_summary": summary(v) for k, v in runs.items()}}
    if baseline_src:
        c, b = out["current_summary"], out["baseline_summary"]
        out["baseline_src"] = str(srcs["baseline"])
        out["ratio_current_over_baseline"] = c["median_samples_per_s"] / b["median_samples_per_s"]
        out["ratio_incl_gt"] = c["samples_per_s_incl_gt"] / b["samples_per_s_incl_gt"]
        out["ratio_cpu_incl_gt"] = c["cpu_samples_per_s_incl_gt"] / b["cpu_samples_per_s_incl_gt"]
    return out


def _default_scene(res, display=None):
    """The default scene's RenderScene at ``res`` with a display (uniform 1e-3, or ``display``) and eta 1.49."""
    from simcapture.render.params import resolve_params
    from simcapture.render.scene import RenderScene, plan_scene

    plan = plan_scene(resolve_params("scenes/lcd.xml", {"resolution": res}))
    rs = RenderScene(plan)
    tex_w, tex_h = plan.display["texture_px"]
    rs.set_display(np.full((tex_h, tex_w), 1e-3, np.float32) if display is None else display(tex_h, tex_w))
    rs.set_eta(1.49)
    return rs


def _alternate(rs, setups, pairs, spp):
    """Renders of ``rs``'s camera under each of ``setups`` (name -> function that configures ``rs``; ``"baseline"``
    first, then ``"current"``) in alternation with the same seeds, ``pairs`` rounds: camera samples/s of each (wall
    and process CPU time), the pairwise current/baseline ratios and the images' relative change of the mean."""
    runs = {k: [] for k in setups}
    imgs = {k: [] for k in setups}
    for r in range(pairs):
        for name, setup in setups.items():
            setup()
            rs.render_pixels("camera", None, 1, 0)      # BVH rebuild / kernel compile outside the timing
            c, t = time.process_time(), time.perf_counter()
            img = rs.render_pixels("camera", None, spp, 1 + r)
            dt, dc = time.perf_counter() - t, time.process_time() - c
            n = img.size * spp
            runs[name].append({"wall_samples_per_s": n / dt, "cpu_samples_per_s": n / dc * os.cpu_count()})
            imgs[name].append(img)
    ratio = {k: [c[k] / b[k] for b, c in zip(runs["baseline"], runs["current"])]
             for k in ("wall_samples_per_s", "cpu_samples_per_s")}
    means = {k: float(np.mean([i.mean() for i in v])) for k, v in imgs.items()}
    return {"resolution": "x".join(str(v) for v in rs.film_shape("camera")[::-1]), "spp": spp, "pairs": pairs,
            "runs": runs, "ratio_wall_median": float(np.median(ratio["wall_samples_per_s"])),
            "ratio_cpu_median": float(np.median(ratio["cpu_samples_per_s"])), "ratios": ratio,
            "image_mean_rel_change": means["current"] / means["baseline"] - 1}, imgs


def mesh_ab(baseline_src, pairs=6, res="600x400", spp=16):
    """The lens mesh of ``baseline_src``'s ``simcapture/optics/mesh.py`` against this checkout's, in one process and
    one loaded scene (only the lens buffers change), renders in alternation with the same seeds (:func:`_alternate`);
    each mesh gets its own flat end face (``lensfollow``'s closed-form front, if the mesh has one)."""
    import importlib.util

    from simcapture.optics.mesh import flat_end_face, tessellate

    spec = importlib.util.spec_from_file_location("_baseline_mesh", Path(baseline_src) / "simcapture/optics/mesh.py")
    base = importlib.util.module_from_spec(spec)
    base.__package__ = "simcapture.optics"
    sys.modules["_baseline_mesh"] = base
    spec.loader.exec_module(base)
    rs = _default_scene(res)
    meshes = {"baseline": base.tessellate(rs.plan.lens, 1e-4), "current": tessellate(rs.plan.lens, 1e-4)}

    def setup(m):
        def f():
            rs._set_mesh("lens", m.vertices, m.faces, m.normals)
            rs.params.update()
            if hasattr(rs.integrator, "set_flat_face"):
                rs.integrator.set_flat_face(flat_end_face(m.vertices, m.faces, m.normals), "lens")
        return f

    out, _ = _alternate(rs, {k: setup(m) for k, m in meshes.items()}, pairs, spp)
    return {**out, "triangles": {k: m.n_triangles for k, m in meshes.items()},
            "max_sag_error_mm": {k: m.max_sag_error_mm for k, m in meshes.items()}}


def flat_ab(pairs=6, res="600x400", spp=16):
    """``lensfollow`` with the lens' flat end face in closed form (current) against the mesh alone (baseline), in one
    process and one loaded scene, renders in alternation with the same seeds (:func:`_alternate`), a random display
    texture (so that a sample's texel shows in the image): samples/s ratios and the images' agreement (relative
    change of the mean; the largest per-pixel difference and the fraction of pixels that differ by more than 1e-6 of
    the image maximum: samples moved across a texel edge by a float rounding of the plane hit)."""
    rs = _default_scene(res, lambda h, w: np.random.default_rng(0).random((h, w)).astype(np.float32))
    face = rs.integrator.flat_face()
    if face is None:
        raise SystemExit("flat: the default scene's lens has no flat end face")

    def setup(v):
        def f():
            rs.integrator.set_flat_face(*v)
        return f

    out, imgs = _alternate(rs, {"baseline": setup((None,)), "current": setup(face)}, pairs, spp)
    a, b = imgs["baseline"][-1], imgs["current"][-1]
    out.update(flat_face=rs.mesh_info["flat_face"], max_pixel_diff_rel_to_max=float(np.abs(a - b).max() / a.max()),
               pixels_differing_frac=float(np.mean(np.abs(a - b) > 1e-6 * a.max())))
    return out


def sensor_ratio(res="256x171", spp=16, scene="scenes/lcd.xml", lensfollow=True, repeats=5):
    """Rays/s of filmplane vs perspective in ``scene`` (lcd.xml: through the lens mesh; lcd_pinhole.xml: no
    mesh, every ray of both sensors hits the display directly, so only the sensors' own cost differs)."""
    import mitsuba as mi

    from simcapture.render.params import resolve_params
    from simcapture.render.scene import RenderScene, plan_scene

    plan = plan_scene(resolve_params(scene, {"resolution": res, "integrator": "path", "max_depth": "5"}))
    rs = RenderScene(plan)
    tex_w, tex_h = plan.display["texture_px"]
    rs.set_display(np.full((tex_h, tex_w), 1e-3, np.float32))
    cam = rs.sensors["camera"]
    W, H = (int(v) for v in cam.film().size())
    fw, fh = plan.params.film_size_mm
    fov = float(np.degrees(2 * np.arctan(0.5 * fw / (plan.sensor_z_mm - plan.aperture_z_mm))))
    persp = mi.load_dict({"type": "perspective", "fov": fov, "fov_axis": "x",
                          "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, plan.sensor_z_mm], target=[0, 0, 0],
                                                                     up=[0, 1, 0]),
                          "film": {"type": "hdrfilm", "width": W, "height": H, "pixel_format": "luminance",
                                   "rfilter": {"type": "box"}},
                          "sampler": {"type": "independent", "sample_count": spp}})
    out = {}
    sensors = (("filmplane", cam), ("perspective", persp))
    for name, sensor in sensors:
        mi.render(rs.scene, sensor=sensor, spp=spp, seed=0)  # compile
    times = {name: [] for name, _ in sensors}
    for r in range(repeats):        # in alternation: both see the same machine load; the median of each
        for name, sensor in sensors:
            t = time.perf_counter()
            np.array(mi.render(rs.scene, sensor=sensor, spp=spp, seed=1 + r))
            times[name].append(time.perf_counter() - t)
    for name, _ in sensors:
        dt = float(np.median(times[name]))
        out[name] = {"time_s": dt, "rays_per_s": W * H * spp / dt, "times_s": times[name]}
    out["ratio_filmplane_over_perspective"] = out["filmplane"]["rays_per_s"] / out["perspective"]["rays_per_s"]
    out.update(scene=scene, resolution=res, spp=spp, integrator="path max_depth=5 (C++ render loop)")
    if not lensfollow:
        return out
    # the capture's own path: lensfollow through render_pixels
    plan2 = plan_scene(resolve_params(scene, {"resolution": res}))
    rs2 = RenderScene(plan2)
    rs2.set_display(np.full((tex_h, tex_w), 1e-3, np.float32))
    rs2.render_pixels("camera", None, spp, 0)
    t = time.perf_counter()
    rs2.render_pixels("camera", None, spp, 1)
    dt = time.perf_counter() - t
    out["filmplane_lensfollow"] = {"time_s": dt, "rays_per_s": W * H * spp / dt}
    out["ratio_lensfollow_over_path"] = out["filmplane_lensfollow"]["rays_per_s"] / out["filmplane"]["rays_per_s"]
    return out


def spp_sweep(res="256x171", spps=(4, 16, 64, 256)):
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd.xml", {"resolution": res, "bands": "rgb_3", "gt_spp": "4"})
    rows = []
    for spp in spps:
        t = time.perf_counter()
        rec = sess.capture(None, Path("/tmp/simcapture-bench") / f"spp{spp}", seed=1,
                           overrides={"spp": spp, "batches": 4, "gt_spp": 4})
        render_t = sum(b["time_s"] for b in rec["bands"]["per_band"])
        rows.append({"spp": spp, "render_time_s": render_t, "capture_time_s": time.perf_counter() - t,
                     "mc_rel_error": rec["mc_rel_error"]})
    s = np.log([r["spp"] for r in rows])
    err_slope = float(np.polyfit(s, np.log([r["mc_rel_error"] for r in rows]), 1)[0])
    time_slope = float(np.polyfit(s, np.log([r["render_time_s"] for r in rows]), 1)[0])
    return {"resolution": res, "bands": "rgb_3", "rows": rows, "error_vs_spp_loglog_slope": err_slope,
            "time_vs_spp_loglog_slope": time_slope}


def band_times(res="600x400", spp=16):
    from simcapture.render.session import CaptureSession

    t0 = time.perf_counter()
    sess = CaptureSession("scenes/lcd.xml", {"resolution": res, "spp": str(spp), "gt_spp": "16"})
    load = time.perf_counter() - t0
    rec = sess.capture(None, Path("/tmp/simcapture-bench") / "bands", seed=0)
    return {"resolution": res, "spp": spp, "session_load_s": load, "total_rel_error": rec["total_rel_error"],
            "per_band": [{k: b[k] for k in ("center_nm", "eta", "time_s", "mc_rel_error", "jit")}
                         for b in rec["bands"]["per_band"]], "times_s": rec["times_s"],
            "mc_rel_error": rec["mc_rel_error"]}


def dispersion_cost(res="256x171", spp=32, repeats=3):
    """Time per sample of ``dispersion=continuous`` (per-sample wavelengths) against ``band`` (one IOR per band):
    the two sessions render the same band in alternation (compile excluded), ``repeats`` rounds; the ratio of
    the medians, and each mode's MC error at the same spp."""
    from simcapture.render.session import CaptureSession

    sess = {m: CaptureSession("scenes/lcd.xml", {"resolution": res, "bands": "430:460:1", "gt_spp": "1",
                                                 "dispersion": m}) for m in ("continuous", "band")}
    times = {m: [] for m in sess}
    for m, s in sess.items():  # compile
        tex_w, tex_h = s.plan.display["texture_px"]
        s.scene.set_display(np.full((tex_h, tex_w), 1e-3, np.float32))
        s.set_band_ior(0, batch=0, batches=1, seed=0)
        s.scene.render_pixels("camera", None, 2, 0)
    for r in range(repeats):
        for m, s in sess.items():
            s.set_band_ior(0, batch=0, batches=1, seed=0)
            t = time.perf_counter()
            s.scene.render_pixels("camera", None, spp, 1 + r)
            times[m].append(time.perf_counter() - t)
    n = int(np.prod(sess["band"].params.resolution)) * spp
    med = {m: float(np.median(v)) for m, v in times.items()}
    return {"resolution": res, "spp": spp, "repeats": repeats, "samples": n,
            "ns_per_sample": {m: 1e9 * v / n for m, v in med.items()},
            "continuous_over_band": med["continuous"] / med["band"], "times_s": times}


def memory(res, spp):
    proc = subprocess.run([sys.executable, "-c", _MEM_CHILD, res, str(spp)], cwd=ROOT, capture_output=True, text=True)
    lines = [l for l in proc.stdout.splitlines() if l.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"resolution": res, "spp": spp, "error": proc.stderr.strip().splitlines()[-1:]}
    return json.loads(lines[-1])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--baseline-src", default=None, help="throughput: a checkout of the code to compare against")
    ap.add_argument("--throughput-bands", default="400:490:3", help="throughput: the capture's bands")
    ap.add_argument("--throughput-rounds", type=int, default=2, help="throughput: alternating rounds")
    ap.add_argument("--parts", default="sensor,bands,spp,memory,dispersion",
                    help="comma-separated parts to run; results merge into an existing render.json")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    from simcapture import io
    from simcapture.render import register_plugins
    from simcapture.render.session import _versions

    variant = register_plugins()
    t0 = time.perf_counter()
    out = ROOT / "benchmarks" / "results" / "render.json"
    res = io.read_json(out) if out.is_file() and parts != {"sensor", "bands", "spp", "memory", "dispersion"} else {}
    res.update({"variant": variant, "versions": _versions(), "machine": {"cpus": __import__("os").cpu_count(),
                                                                          "load_avg_at_start": __import__("os").getloadavg()}})
    if "sensor" in parts:
        res["sensor"] = sensor_ratio("128x86" if args.quick else "256x171", 8 if args.quick else 16, repeats=3)
        res["sensor_no_lens"] = sensor_ratio("128x86" if args.quick else "256x171", 8 if args.quick else 16,
                                             scene="scenes/lcd_pinhole.xml", lensfollow=False)
        print("sensor", json.dumps([res["sensor"], res["sensor_no_lens"]], indent=1), flush=True)
    if "bands" in parts:
        res["bands"] = band_times("150x100" if args.quick else "600x400", 8 if args.quick else 16)
        print("bands", [round(b["time_s"], 2) for b in res["bands"]["per_band"]], flush=True)
    if "spp" in parts:
        res["spp"] = spp_sweep("96x64" if args.quick else "256x171", (4, 16, 64) if args.quick else (4, 16, 64, 256))
        print("spp", json.dumps(res["spp"], indent=1), flush=True)
    if "dispersion" in parts:
        res["dispersion"] = dispersion_cost("96x64" if args.quick else "256x171", 8 if args.quick else 32)
        print("dispersion", json.dumps({k: res["dispersion"][k] for k in ("ns_per_sample", "continuous_over_band")}),
              flush=True)
    if "throughput" in parts:
        res["throughput"] = throughput(args.throughput_bands, args.baseline_src, args.throughput_rounds)
        t = res["throughput"]
        print("throughput", json.dumps({k: t[k] for k in t if k.endswith("_summary") or k.startswith("ratio")}),
              flush=True)
    if "mesh" in parts:
        if not args.baseline_src:
            raise SystemExit("--parts mesh needs --baseline-src (the checkout whose lens mesh to compare)")
        res["mesh_ab"] = mesh_ab(args.baseline_src)
        m = res["mesh_ab"]
        print("mesh", json.dumps({k: m[k] for k in ("triangles", "max_sag_error_mm", "ratio_wall_median",
                                                     "ratio_cpu_median", "image_mean_rel_change")}), flush=True)
    if "flat" in parts:
        res["flat_ab"] = flat_ab()
        m = res["flat_ab"]
        print("flat", json.dumps({k: m[k] for k in ("ratio_wall_median", "ratio_cpu_median", "image_mean_rel_change",
                                                     "max_pixel_diff_rel_to_max", "pixels_differing_frac")}), flush=True)
    if "memory" in parts:
        res["memory"] = [memory("1024x683", 4), memory("600x400" if args.quick else "6000x4000", 1)]
        print("memory", res["memory"], flush=True)
    res["last_run_time_s"] = time.perf_counter() - t0
    io.write_json(out, res)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
