"""Benchmark: numpy tracer vs optiland on the same rays; mesh build time and size vs tolerance.

Run: ``.venv/bin/python benchmarks/optics_trace.py [--rays 200000] [--repeats 3]``.
Writes ``benchmarks/results/optics_trace.json``.

Tracer: the Peng 2019 10 mm design (two even aspheres, Table 1 read literally), PMMA index at
587.56 nm as a constant in both, rays from an object point at 1200 mm and 10 deg field to an
area-uniform pattern on the 23.5 mm stop. Both trace the same origins/directions to the same image
plane; optiland's ``SurfaceGroup.trace`` (numpy backend) also passes its object and image surfaces,
ours intersects the two lens surfaces and then the plane (``TraceResult.at_z``). "Intersections"
counts the two lens surfaces per ray. The best of ``--repeats`` runs is reported, and the
largest difference between the two results on the image plane as a check that they did the same work.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simcapture.io import write_json  # noqa: E402
from simcapture.optics import get_lens  # noqa: E402
from simcapture.optics.focus import field_rays  # noqa: E402
from simcapture.optics.oracle import to_optiland  # noqa: E402
from simcapture.optics.mesh import tessellate  # noqa: E402
from simcapture.optics.trace import trace_rays  # noqa: E402

LAM = 587.56


def best_of(fn, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def bench_trace(n_rays, repeats):
    from optiland.rays import RealRays

    lens = get_lens("peng2019_10mm")
    o, d, _ = field_rays(lens, 10.0, 1200.0, n_rays)
    gap = 38.0
    z_img = lens.last_vertex_z_mm + gap
    t_ours, (res, alive) = best_of(lambda: (lambda r: (r.at_z(z_img), r.alive))(trace_rays(lens, o, d, LAM)), repeats)
    op = to_optiland(lens, LAM, gap, object_distance_mm=1200.0)

    def run_optiland():
        rays = RealRays(o[:, 0].copy(), o[:, 1].copy(), o[:, 2].copy(), d[:, 0].copy(), d[:, 1].copy(),
                        d[:, 2].copy(), np.ones(len(o)), np.full(len(o), LAM / 1000))
        op.surfaces.trace(rays, record=False)
        return np.column_stack([np.asarray(rays.x), np.asarray(rays.y)])

    t_opt, ref = best_of(run_optiland, repeats)
    diff = float(np.max(np.abs(res - ref)[alive]))  # optiland does not clip at the clear apertures
    folded = get_lens("peng2019_10mm_folded")
    t_fold, tf = best_of(lambda: trace_rays(folded, o, d, LAM), repeats)
    n_int = 2 * n_rays
    return {
        "rays": n_rays, "surfaces": 2, "lens": "peng2019_10mm", "wavelength_nm": LAM,
        "simcapture_s": t_ours, "optiland_s": t_opt,
        "simcapture_intersections_per_s": n_int / t_ours, "optiland_intersections_per_s": n_int / t_opt,
        "speed_ratio_simcapture_over_optiland": t_opt / t_ours,
        "max_image_plane_difference_mm": diff, "alive_fraction": float(alive.mean()),
        "folded_lens": "peng2019_10mm_folded", "folded_s": t_fold,
        "folded_intersections_per_s": n_int / t_fold, "folded_alive_fraction": float(tf.alive.mean()),
    }


def bench_mesh():
    rows = []
    for name, tols in (("peng2019_10mm", (1e-2, 1e-3, 1e-4, 1e-5)), ("peng2019_3mm_folded", (1e-2, 1e-3, 1e-4)),
                       ("peng2019_10mm_folded", (1e-3, 1e-4))):
        lens = get_lens(name)
        for tol in tols:
            t = time.perf_counter()
            m = tessellate(lens, tol)
            dt = time.perf_counter() - t
            rows.append({"lens": name, "sag_tolerance_mm": tol, "triangles": m.n_triangles, "vertices": m.n_vertices,
                         "max_sag_error_mm": m.max_sag_error_mm, "build_time_s": dt,
                         "float32_buffer_MB": (m.n_vertices * 24 + m.n_triangles * 12) / 2 ** 20})
            del m
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rays", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "optics_trace.json"))
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    tr = bench_trace(args.rays, args.repeats)
    print(f"trace {tr['rays']} rays x {tr['surfaces']} aspheric surfaces ({tr['lens']}):")
    print(f"  simcapture  {tr['simcapture_s']:.3f} s  {tr['simcapture_intersections_per_s'] / 1e6:.2f} M intersections/s")
    print(f"  optiland    {tr['optiland_s']:.3f} s  {tr['optiland_intersections_per_s'] / 1e6:.2f} M intersections/s")
    print(f"  ratio simcapture/optiland speed: {tr['speed_ratio_simcapture_over_optiland']:.2f}x "
          f"(max image-plane difference {tr['max_image_plane_difference_mm']:.2e} mm)")
    print(f"  folded ({tr['folded_lens']}): {tr['folded_s']:.3f} s, {tr['folded_intersections_per_s'] / 1e6:.2f} M intersections/s")
    mesh = bench_mesh()
    print("mesh size vs sag tolerance:")
    for r in mesh:
        print(f"  {r['lens']:22s} tol {r['sag_tolerance_mm'] * 1e3:7.3f} um: {r['triangles']:9d} triangles, "
              f"max error {r['max_sag_error_mm'] * 1e3:.4f} um, {r['build_time_s']:.3f} s, {r['float32_buffer_MB']:.1f} MB")
    out = {"trace": tr, "mesh": mesh, "cpu_count": os.cpu_count(), "numpy": np.__version__}
    write_json(args.out, out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
