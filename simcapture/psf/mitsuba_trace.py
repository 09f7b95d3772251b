r"""Forward ray tracing through the renderer's lens mesh with Mitsuba ``scene.ray_intersect``.

The traced path (``simcapture.render``) transports light through the *tessellated* lens (analytic
vertex normals, ``simcapture.optics.mesh.tessellate``) with the ``lensfollow`` integrator: at every
lens interface it refracts about the interpolated shading normal, multiplies by the unpolarised
Fresnel transmittance ``1 - F`` (Mitsuba's ``mi.fresnel``), ends a path on TIR, on any other surface
(the aperture-stop annulus) or after ``max_interfaces`` lens crossings, and it only starts paths
inside the exit-aperture disc that its film-plane camera samples. A forward trace of exactly that
model gives PSF maps that agree with the traced images by construction -- non-sequential paths
through the Fresnel risers and rounded valleys included, which a sequential tracer cannot follow.

Refraction and Fresnel factors are reciprocal, so tracing display -> film visits the same paths as
the integrator's film -> display, with the same weights.

:class:`MitsubaMeshTracer` has the ``tracer(lens, origins_mm, directions, wavelength_nm)`` signature of
:func:`simcapture.psf.maps.compute_psf_map`; it returns the rays after their last lens interface.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["MitsubaMeshTracer", "MeshTraceResult"]


@dataclass
class MeshTraceResult:
    """Rays after their last lens interface (dead rays: weight 0, finite values)."""

    positions: np.ndarray
    directions: np.ndarray
    weight: np.ndarray
    alive: np.ndarray
    tir: np.ndarray
    clipped: np.ndarray


class MitsubaMeshTracer:
    """Forward tracer on the lens mesh, the stop annulus and the exit-aperture disc of the trace.

    Parameters
    ----------
    lens
        A refractive :mod:`simcapture.optics` lens.
    sag_tolerance_mm
        Tessellation tolerance (the renderer's default is 1e-4 mm).
    max_interfaces
        Lens crossings a path may make (``lensfollow``: ``max_depth - 1``; the scene default 5 -> 4).
    exit_aperture_z_mm, exit_aperture_diameter_mm
        The disc the film-plane camera samples (rays leaving the lens outside it are never traced by
        the renderer, so they are dropped here too). ``None``: no such limit.
    chunk
        Rays per Mitsuba launch.
    """

    def __init__(self, lens, *, sag_tolerance_mm: float = 1e-4, max_interfaces: int = 4,
                 exit_aperture_z_mm: float | None = None, exit_aperture_diameter_mm: float | None = None,
                 chunk: int = 1 << 20):
        import mitsuba as mi

        from simcapture.optics.mesh import tessellate

        if mi.variant() is None:
            from simcapture.variants import set_variant
            set_variant("mono")
        if getattr(lens, "kind", None) != "refractive":
            raise ValueError(f"MitsubaMeshTracer: lens {getattr(lens, 'name', lens)!r} has no mesh "
                             f"(kind {getattr(lens, 'kind', None)!r}); use the numpy tracer")
        if not (isinstance(max_interfaces, int) and max_interfaces >= 1):
            raise ValueError(f"max_interfaces must be an integer >= 1, got {max_interfaces!r}")
        t0 = time.perf_counter()
        self.lens = lens
        self.max_interfaces = max_interfaces
        self.exit_z = exit_aperture_z_mm
        self.exit_r = None if exit_aperture_diameter_mm is None else 0.5 * float(exit_aperture_diameter_mm)
        self.chunk = int(chunk)
        mesh = tessellate(lens, sag_tolerance_mm=sag_tolerance_mm)
        self.mesh_info = {"triangles": mesh.n_triangles, "max_sag_error_mm": float(mesh.max_sag_error_mm)}
        shapes = {"type": "scene", "lens": mesh.to_mitsuba("lens")}
        if lens.stop is not None:
            from simcapture.optics.mesh import stop_annulus

            V, F, N = stop_annulus(lens.stop.z_mm, 0.5 * lens.stop.diameter_mm)
            stop = mi.Mesh("stop", len(V), len(F), has_vertex_normals=True)
            p = mi.traverse(stop)
            p["vertex_positions"] = mi.Float(np.ascontiguousarray(V, np.float32).ravel())
            p["vertex_normals"] = mi.Float(np.ascontiguousarray(N, np.float32).ravel())
            p["faces"] = mi.UInt32(np.ascontiguousarray(F, np.uint32).ravel())
            p.update()
            shapes["stop"] = stop
        self.scene = mi.load_dict(shapes)
        self._lens_shape = [s for s in self.scene.shapes() if s.id() == "lens"][0]
        self.build_time_s = time.perf_counter() - t0

    def __call__(self, lens, origins_mm, directions, wavelength_nm: float) -> MeshTraceResult:
        if lens is not self.lens:
            raise ValueError("MitsubaMeshTracer: called with a different lens than it was built for")
        o = np.asarray(origins_mm, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        eta = self.lens.relative_index(float(wavelength_nm))    # raises WavelengthRangeError outside the material range
        n = len(o)
        pos = np.zeros((n, 3))
        dirs = np.zeros((n, 3))
        dirs[:, 2] = 1.0
        weight = np.zeros(n)
        alive = np.zeros(n, bool)
        tir = np.zeros(n, bool)
        clipped = np.zeros(n, bool)
        for s in range(0, n, self.chunk):
            sl = slice(s, min(n, s + self.chunk))
            r = self._trace_chunk(o[sl], d[sl], eta)
            pos[sl], dirs[sl], weight[sl], alive[sl], tir[sl], clipped[sl] = r
        return MeshTraceResult(pos, dirs, weight, alive, tir, clipped)

    def _trace_chunk(self, o, d, eta):
        import drjit as dr
        import mitsuba as mi

        ray = mi.Ray3f(mi.Point3f(*(o[:, i].astype(np.float32) for i in range(3))),
                       mi.Vector3f(*(d[:, i].astype(np.float32) for i in range(3))))
        m = len(o)
        throughput = dr.full(mi.Float, 1.0, m)
        alive = dr.full(mi.Bool, True, m)
        done = dr.full(mi.Bool, False, m)          # left the lens toward the film
        tir_any = dr.full(mi.Bool, False, m)
        crossed = dr.zeros(mi.UInt32, m)
        eta_f = mi.Float(eta)
        lens_ptr = mi.ShapePtr(self._lens_shape)
        last_o, last_d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
        for _ in range(self.max_interfaces + 1):
            si = self.scene.ray_intersect(ray, alive)
            hit = alive & si.is_valid()
            escaped = alive & ~hit
            done |= escaped & (crossed > 0) & ((crossed & 1) == 0)   # left the glass, not stuck in it
            on_lens = hit & (si.shape == lens_ptr)
            wi = si.to_local(-ray.d)
            cos_i = mi.Frame3f.cos_theta(wi)
            F, cos_t, eta_it, eta_ti = mi.fresnel(cos_i, eta_f)
            wo = si.to_world(mi.refract(wi, cos_t, eta_ti))
            is_tir = on_lens & (F >= 1.0)
            tir_any |= is_tir
            throughput = dr.select(on_lens, throughput * (1.0 - F), throughput)
            crossed = dr.select(on_lens, crossed + 1, crossed)
            alive = on_lens & ~is_tir
            new_ray = si.spawn_ray(wo)
            last_o = dr.select(alive, si.p, last_o)
            last_d = dr.select(alive, wo, last_d)
            ray = mi.Ray3f(dr.select(alive, new_ray.o, ray.o), dr.select(alive, new_ray.d, ray.d))
            dr.eval(ray, throughput, alive, done, tir_any, crossed, last_o, last_d)
        P = np.stack([np.asarray(c, dtype=np.float64) for c in (last_o.x, last_o.y, last_o.z)], axis=1)
        D = np.stack([np.asarray(c, dtype=np.float64) for c in (last_d.x, last_d.y, last_d.z)], axis=1)
        ok = np.asarray(done, bool) & (D[:, 2] > 0)
        if self.exit_z is not None and self.exit_r is not None:
            t = (self.exit_z - P[:, 2]) / np.where(ok, D[:, 2], 1.0)
            x = P[:, 0] + t * D[:, 0]
            y = P[:, 1] + t * D[:, 1]
            ok &= np.hypot(x, y) <= self.exit_r
        w = np.where(ok, np.asarray(throughput, dtype=np.float64), 0.0)
        tir = np.asarray(tir_any, bool)
        return P, D / np.linalg.norm(D, axis=1)[:, None], w, ok, tir & ~ok, ~ok & ~tir
