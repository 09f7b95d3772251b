r"""``lensfollow``: a small integrator that follows the refracted ray through the lens.

A camera looking at a self-luminous display through a dielectric lens needs one path per sample:
film → (refract, refract, …) → emitter. Mitsuba's ``path`` integrator does that with max_depth ≥ 3
(≥ 5 for internal-reflection ghosts), but it samples the dielectric's reflection/refraction choice,
and its IOR is a Python float baked into the kernel, so every band's new IOR recompiles (~0.16 s,
measured). This integrator

- follows, at every dielectric interface, the **refracted** ray deterministically and multiplies the
  path weight by the unpolarised Fresnel transmittance ``1 - F`` (ghosts from internal reflections
  are dropped: a stated approximation; total internal reflection ends the path with weight 0);
- reads the IOR from an opaque array (:meth:`LensFollowIntegrator.set_eta`,
  :meth:`LensFollowIntegrator.set_eta_table`): a new band reuses the compiled kernel;
- **continuous dispersion** (:meth:`~LensFollowIntegrator.set_eta_table`): each sample carries its own
  wavelength inside the band and refracts with the lens IOR of that wavelength. The table holds
  ``eta(λ(u))`` at ``N + 1`` equally spaced ``u`` in [0, 1], where ``λ(u)`` is the band's inverse CDF of the
  sampling density (the display white's spectral radiance in the band,
  :func:`simcapture.spectral.band_inverse_cdf`); a sample's ``u`` is stratified over the samples of
  its pixel (``wavelength_u``, set by :meth:`simcapture.render.scene.RenderScene.render_pixels`), else
  drawn from the sampler. The estimator is in :mod:`simcapture.render.session`;
- adds the emission of the first emitter hit (front side), ends the path on any other surface
  (the aperture stop, lens barrel: absorbing).

- **flat end face in closed form** (:meth:`~LensFollowIntegrator.set_flat_face`, set by
  :class:`simcapture.render.scene.RenderScene` from :func:`simcapture.optics.mesh.flat_end_face`): the folded plate's
  plane front. A ray inside the glass (or beyond the plane) heading to the plane within the face's disc asks
  ``ray_test`` whether anything lies on its segment to the plane; if not, its hit is the plane point with the face's
  normal (what the mesh returns there, to float rounding), else (a riser, the rim, a re-hit of the folded surface:
  ~9 % of the plate's inner rays) it is traced through the mesh. A ray out through the face heading away cannot meet
  the lens again (the face is the mesh's extreme z): its last segment is traced after the loop in a scene of the
  other shapes (display, stop). Nothing is culled. Measured on the default scene: 1.28x camera samples/s
  (``benchmarks/render.py --parts flat``), the closest-hit search through the 290,400-triangle mesh being most of a
  sample's cost.

It refracts about the interpolated **shading** normal (analytic normals of the lens mesh), as
Mitsuba's ``dielectric`` does. Measured on this scene: ~1.7x faster per sample than ``path``
(DESIGN.md). Use ``path`` (``integrator=path`` in the scenes) for ghosts.

.. pluginparameters::

 * - max_interfaces
   - |int|
   - Most dielectric interfaces a path may cross before it is dropped (Default: ``max_depth - 1``)
 * - max_depth
   - |int|
   - Path segments, as ``path`` counts them (Default: 7)
 * - eta
   - |float|
   - Relative IOR of the lens shapes (inside/outside); set per band (Default: 1.4906, PMMA at 587.6 nm).
     A multi-glass lens meshed per interface (one shape, :meth:`~LensFollowIntegrator.set_interfaces`:
     each face's interface index) has one eta per interface, ``n_after / n_before``, and an eta table
     of one row per interface; the hit face picks its interface's value (``si.prim_index``)
   - |exposed|
 * - lens_ids
   - |string|
   - Comma-separated shape ids that are the lens (Default: every shape whose BSDF is ``dielectric``)
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

__all__ = ["PLUGIN_NAME", "register", "integrator_class"]

PLUGIN_NAME = "lensfollow"


def _make_class():
    class LensFollowIntegrator(mi.SamplingIntegrator):
        """Film → lens (refracted, Fresnel-weighted) → emitter; see the module docstring."""

        def __init__(self, props: mi.Properties):
            mi.SamplingIntegrator.__init__(self, props)
            # ``max_depth`` (path segments, as Mitsuba's path integrator counts them) is accepted so a
            # scene can switch integrators with one parameter: interfaces = max_depth - 1
            depth = int(props.get("max_depth", 7))
            self.max_interfaces = int(props.get("max_interfaces", max(1, depth - 1)))
            if self.max_interfaces < 1:
                raise ValueError(f"lensfollow: max_interfaces = {self.max_interfaces} must be >= 1")
            ids = str(props.get("lens_ids", ""))
            self.lens_ids = tuple(s.strip() for s in ids.split(",") if s.strip())
            self._eta_value = float(props.get("eta", 1.4906))
            self._check_eta(self._eta_value)
            self.eta = self._opaque(self._eta_value)
            #: per-face interface index of the lens shape (a multi-glass lens meshed per interface,
            #: simcapture.optics.mesh.tessellate_interfaces); None: one eta for every lens face
            self._face_iface = None
            self.n_interfaces = 1
            self._eta_table = None       # opaque (N+1,) eta(lambda(u)); None: the constant eta
            self._eta_table_host = None
            #: per-lane wavelength coordinate u in [0, 1) for the next ``sample`` call (None: sampler)
            self.wavelength_u = None
            self._lens_cache: tuple | None = None
            #: (z_mm, outward_z, radius_mm, shape_id) of a flat end face traced analytically (set_flat_face)
            self._flat = self._flat_face = None

        @staticmethod
        def _check_eta(value: float) -> None:
            if not (value > 0.0 and value == value):
                raise ValueError(f"lensfollow: eta = {value} must be a positive relative index of refraction")

        @staticmethod
        def _opaque(value: float):
            if dr.is_jit_v(mi.Float):
                return dr.opaque(mi.Float, float(value), 1)
            return dr.scalar.ArrayXf([float(value)])

        def set_interfaces(self, face_interface) -> None:
            """Per-interface etas: ``face_interface[f]`` is the interface index of face ``f`` of the (single)
            lens shape; :meth:`set_eta` / :meth:`set_eta_table` then take one value / row per interface
            (``n_after / n_before`` of that surface, its mesh normals toward the medium before it)."""
            ids = np.asarray(face_interface, dtype=np.int64).ravel()
            if ids.size == 0 or ids.min() < 0:
                raise ValueError("lensfollow: face_interface needs >= 1 non-negative interface index per face")
            if len(self.lens_ids) > 1:
                raise ValueError(f"lensfollow: per-face interfaces need one lens shape, got lens_ids {self.lens_ids}")
            self.n_interfaces = int(ids.max()) + 1
            self._face_iface = mi.UInt32(ids.astype(np.uint32)) if dr.is_jit_v(mi.Float) else ids
            self.set_eta(np.full(self.n_interfaces, self._eta_value))

        def _etas(self, value) -> np.ndarray:
            v = np.asarray(value, dtype=np.float64).ravel()
            if v.size != self.n_interfaces:
                raise ValueError(f"lensfollow: eta has {v.size} value(s), the lens has {self.n_interfaces} interface(s)")
            for x in v:
                self._check_eta(float(x))
            return v

        def set_eta(self, value) -> None:
            """Set the lens IOR for the next render (no recompile under JIT); clears the eta table. One value
            per interface after :meth:`set_interfaces` (a float otherwise)."""
            if self._face_iface is None:
                value = float(np.asarray(value, dtype=np.float64).ravel()[0]) if np.ndim(value) else float(value)
                self._check_eta(value)
                self._eta_value = value
                self.eta = self._opaque(value)
            else:
                v = self._etas(value)
                self._eta_value = float(v[0])
                self.eta = mi.Float(v.astype(np.float32)) if dr.is_jit_v(mi.Float) else v
                if dr.is_jit_v(mi.Float):
                    dr.make_opaque(self.eta)
            self._eta_table = self._eta_table_host = None

        def set_eta_table(self, table) -> None:
            """Per-sample IOR: ``table[k] = eta(lambda(k / N))`` for ``k = 0..N`` (N >= 1, fixed per session).

            A sample with wavelength coordinate ``u`` refracts with the linear interpolation of the table
            at ``u N``. The table's size is part of the compiled kernel; its values are opaque.
            """
            t = np.asarray(table, dtype=np.float64)
            if self._face_iface is not None:
                # (S, N+1): one row per interface, stored row after row
                if t.ndim != 2 or t.shape[0] != self.n_interfaces:
                    raise ValueError(f"lensfollow: eta table must be ({self.n_interfaces}, N+1) for the "
                                     f"{self.n_interfaces} interfaces, got shape {t.shape}")
                self._table_row = t.shape[1]
            t = t.ravel()
            if t.size < 2 or not np.all(np.isfinite(t)) or t.min() <= 0:
                raise ValueError(f"lensfollow: eta table needs >= 2 positive finite values, got {t[:4]}...")
            self._eta_value = float(t[t.size // 2])
            self.eta = self._opaque(self._eta_value)
            self._eta_table_host = t
            if dr.is_jit_v(mi.Float):
                self._eta_table = mi.Float(t.astype(np.float32))
                dr.make_opaque(self._eta_table)
            else:
                self._eta_table = t

        def _eta_for(self, sampler, active):
            """The IOR of each lane: the constant, or the table at the lane's wavelength coordinate."""
            jit = dr.is_jit_v(mi.Float)
            if self._eta_table is None:
                return self.eta if jit else self.eta[0]
            u = self.wavelength_u if self.wavelength_u is not None else sampler.next_1d(active)
            n = len(self._eta_table_host) - 1
            x = dr.clip(u, 0.0, 1.0) * n
            if jit:
                i = mi.UInt32(dr.clip(mi.Int32(dr.floor(x)), 0, n - 1))
                f = x - mi.Float(i)
                a = dr.gather(mi.Float, self._eta_table, i, active)
                b = dr.gather(mi.Float, self._eta_table, i + 1, active)
                return dr.fma(f, b - a, a)
            return float(np.interp(float(x), np.arange(n + 1), self._eta_table_host))

        def set_flat_face(self, face, shape_id: str = "lens") -> None:
            """Trace a flat end face of the lens shape ``shape_id`` analytically (``None``: the mesh alone).

            ``face``: a :class:`simcapture.optics.mesh.FlatFace` of that shape's mesh (the plane ``z = z_mm``, its
            outward normal ``(0, 0, outward_z)``, covered within ``radius_mm`` of the axis). A ray inside the
            glass whose segment to the plane ends within the radius first asks the scene whether anything lies on
            the segment (``ray_test`` up to just before the plane: occlusion, no closest-hit search). If nothing
            does, its next hit is the face itself at the plane point, with the face's normal: what the mesh
            intersection returns there, up to float rounding. Otherwise (a riser, the rim, a re-hit of the
            folded surface) it is traced through the mesh as before. Nothing is culled; only the search for a
            hit that is known in closed form is skipped. Under JIT only (the scalar fallback traces the mesh).
            """
            if face is None:
                self._flat = self._flat_face = None
                return
            r, s = float(face.radius_mm), float(face.outward_z)
            if not (r > 0 and s in (-1.0, 1.0) and math.isfinite(float(face.z_mm))):
                raise ValueError(f"lensfollow: flat face needs radius_mm > 0 and outward_z = +-1, got {face}")
            if self._face_iface is not None:
                raise ValueError("lensfollow: a flat face needs a solid lens (one eta), not per-face interfaces")
            self._flat = (float(face.z_mm), s, r, str(shape_id))
            self._flat_face = (face, str(shape_id))

        def flat_face(self):
            """``(face, shape_id)`` set by :meth:`set_flat_face`, or None."""
            return self._flat_face

        def eta_value(self) -> float:
            return self._eta_value

        def traverse(self, cb) -> None:
            cb.put("eta", self.eta, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys=None) -> None:
            if self._face_iface is None:
                self.set_eta(float(self.eta[0]))
            else:
                self.set_eta(np.asarray(self.eta, dtype=np.float64))

        def _lens_shapes(self, scene):
            key = id(scene)
            if self._lens_cache is None or self._lens_cache[0] != key:
                shapes = []
                for sh in scene.shapes():
                    if self.lens_ids:
                        if sh.id() in self.lens_ids:
                            shapes.append(sh)
                    elif sh.bsdf() is not None and "Dielectric" in sh.bsdf().class_name():
                        shapes.append(sh)
                if self.lens_ids and len(shapes) != len(self.lens_ids):
                    found = {s.id() for s in shapes}
                    raise ValueError(f"lensfollow: lens_ids {sorted(set(self.lens_ids) - found)} not in the scene")
                self._lens_cache = (key, shapes)
            return self._lens_cache[1]

        def _iface_eta(self, u, iface, active):
            """Per-interface eta of each lane: the interface's constant, or its table row at ``u``."""
            jit = dr.is_jit_v(mi.Float)
            if self._eta_table is None:
                return dr.gather(mi.Float, self.eta, iface, active) if jit else float(self.eta[iface])
            row = self._table_row
            x = dr.clip(u, 0.0, 1.0) * (row - 1)
            if jit:
                i = mi.UInt32(dr.clip(mi.Int32(dr.floor(x)), 0, row - 2))
                f = x - mi.Float(i)
                base = iface * row + i
                a = dr.gather(mi.Float, self._eta_table, base, active)
                b = dr.gather(mi.Float, self._eta_table, base + 1, active)
                return dr.fma(f, b - a, a)
            t = self._eta_table_host[iface * row:(iface + 1) * row]
            return float(np.interp(float(x), np.arange(row), t))

        def sample(self, scene, sampler, ray, medium=None, active=True):
            per_face = self._face_iface is not None
            if per_face:
                u = None
                if self._eta_table is not None:
                    u = self.wavelength_u if self.wavelength_u is not None else sampler.next_1d(active)
            else:
                eta = self._eta_for(sampler, active)
            lens_shapes = self._lens_shapes(scene)
            if not dr.is_jit_v(mi.Float):
                return self._sample_scalar(scene, None if per_face else eta, u if per_face else None, lens_shapes,
                                           mi.Ray3f(ray), bool(active))
            lens_ptrs = [mi.ShapePtr(sh) for sh in lens_shapes]
            n_max = self.max_interfaces + 1
            # only what the step reads: position, geometric normal (spawn), uv (the display texture), shading
            # frame (refraction); no uv derivatives
            flags = mi.RayFlags.Minimal | mi.RayFlags.UV | mi.RayFlags.ShadingFrame

            flat = self._flat_setup(scene, lens_shapes)
            rest = flat[-1] if flat is not None else None

            def body(ray, throughput, result, alive, depth, inside, exited):
                if flat is None:
                    si, hit_flat = scene.ray_intersect(ray, flags, False, alive), mi.Bool(False)
                else:
                    si, hit_flat = self._intersect_flat(scene, ray, flags, alive & inside, alive, flat)
                hit = alive & si.is_valid()
                # emission of the first emitter reached (front side only, as the area emitter defines)
                emitter = si.emitter(scene, hit)
                hit_em = hit & (emitter != None)  # noqa: E711 (drjit pointer comparison)
                result += dr.select(hit_em, throughput * emitter.eval(si, hit_em), 0.0)
                on_lens = mi.Bool(False)
                for ptr in lens_ptrs:
                    on_lens |= si.shape == ptr
                on_lens &= hit & ~hit_em
                if per_face:
                    iface = dr.gather(mi.UInt32, self._face_iface, si.prim_index, on_lens)
                    eta_k = self._iface_eta(u, iface, on_lens)
                else:
                    eta_k = eta
                # refraction about the shading normal, unpolarised Fresnel transmittance
                wi = si.to_local(-ray.d)
                F, cos_t, eta_it, eta_ti = mi.fresnel(mi.Frame3f.cos_theta(wi), eta_k)
                wo = si.to_world(mi.refract(wi, cos_t, eta_ti))
                throughput *= dr.select(on_lens, 1.0 - F, 1.0)
                alive = on_lens & (F < 1.0)       # total internal reflection ends the path
                # a closed shell: each refraction crosses it (inside the glass after an odd count)
                inside = inside ^ on_lens
                if rest is not None:
                    # out through the flat face, heading away from it: the lens cannot be met again, so the
                    # path's last segment is traced after the loop in the scene without the lens
                    out = alive & hit_flat & (wo.z * flat[1] > 0)
                    exited |= out
                    alive &= ~out
                return si.spawn_ray(wo), throughput, result, alive, depth + 1, inside, exited

            # a symbolic loop: a SIMD packet stops as soon as all its paths have ended (most end after 3 of the
            # max_interfaces + 1 intersections an unrolled loop would trace for every lane; 2 with the flat face).
            # An evaluated loop (mode="evaluated", compress=True) measured 0.78x of this one
            state = (mi.Ray3f(ray), mi.Spectrum(1.0), mi.Spectrum(0.0), mi.Bool(active), mi.UInt32(0), mi.Bool(False),
                     mi.Bool(False))
            ray, throughput, result, _, depth, _, exited = dr.while_loop(
                state, lambda ray, tp, res, alive, depth, inside, exited: alive & (depth < n_max), body,
                labels=("ray", "throughput", "result", "alive", "depth", "inside", "exited"), label="lensfollow")
            if rest is not None:
                # the segment after the flat face (the loop would have traced it next, within max_interfaces)
                last = exited & (depth < n_max)
                si = rest.ray_intersect(ray, flags, False, last)
                emitter = si.emitter(rest, last & si.is_valid())
                hit_em = last & si.is_valid() & (emitter != None)  # noqa: E711
                result += dr.select(hit_em, throughput * emitter.eval(si, hit_em), 0.0)
            return result, mi.Bool(True), []

        def _flat_setup(self, scene, lens_shapes):
            """The flat face's constants for :meth:`_intersect_flat`, or None (no face set, or per-face etas)."""
            if self._flat is None or self._face_iface is not None:
                return None
            z, s, r, sid = self._flat
            shape = [sh for sh in lens_shapes if sh.id() == sid]
            if not shape:
                raise ValueError(f"lensfollow: the flat face's shape {sid!r} is not a lens shape of the scene")
            # the last segment in a scene without the lens: only when no other lens shape could be met there
            rest = self._rest_scene(scene, shape[0]) if len(lens_shapes) == 1 else None
            return z, s, r, mi.ShapePtr(shape[0]), rest

        def _rest_scene(self, scene, lens_shape):
            """A scene of the same shape objects as ``scene`` without ``lens_shape`` (built once per scene)."""
            key = (id(scene), id(lens_shape))
            if getattr(self, "_rest_cache", None) is None or self._rest_cache[0] != key:
                rest = {f"s{i}": sh for i, sh in enumerate(scene.shapes()) if sh != lens_shape}
                self._rest_cache = (key, mi.load_dict({"type": "scene", **rest}) if rest else None)
            return self._rest_cache[1]

        @staticmethod
        def _intersect_flat(scene, ray, flags, inside, active, flat):
            """``scene.ray_intersect`` for lanes ``active``, with the lanes ``inside`` the glass that reach the flat
            face unobstructed given its hit in closed form (see :meth:`set_flat_face`)."""
            z, s, r, shape, rest = flat
            t_pl = (z - ray.o.z) / ray.d.z
            p = ray(t_pl)
            # strictly inside the covered disc, ahead of the ray (a ray parallel to the plane gets t = +-inf), from
            # inside the glass or from the plane's outer side (where no part of the lens lies); a ray in the air on
            # the inner side would only find the lens' other faces in the way
            cand = (inside | (active & ((ray.o.z - z) * s > 0))) & (t_pl > 0) & (t_pl < dr.largest(mi.Float)) \
                & (dr.fma(p.x, p.x, p.y * p.y) < r * r * (1 - 1e-5))
            # the segment up to just before the plane (1e-5 (1 + |o|) mm: 1/100 of Mitsuba's own spawn offset, 100x
            # a float32 rounding of the plane hit) must be free; the face's own triangles lie beyond its end
            t_end = t_pl - 1e-5 * (1.0 + dr.max(dr.abs(ray.o)))
            # (one bounded closest-hit call instead of the test and the masked intersection measured the same)
            hit_flat = cand & ~scene.ray_test(mi.Ray3f(ray.o, ray.d, t_end, ray.time, ray.wavelengths), cand)
            si = scene.ray_intersect(ray, flags, False, active & ~hit_flat)
            n = mi.Normal3f(0.0, 0.0, s)
            si.t = dr.select(hit_flat, t_pl, si.t)
            si.p = dr.select(hit_flat, mi.Point3f(p.x, p.y, z), si.p)
            si.n = dr.select(hit_flat, n, si.n)
            si.sh_frame = dr.select(hit_flat, mi.Frame3f(n), si.sh_frame)
            si.shape = dr.select(hit_flat, shape, si.shape)
            si.wi = dr.select(hit_flat, si.sh_frame.to_local(-ray.d), si.wi)
            return si, hit_flat

        def _sample_scalar(self, scene, eta, u, lens_shapes, ray, alive):
            """The scalar fallback of :meth:`sample`: one ray, Python objects and bools (``eta``: the one index, or
            None with per-interface indices, ``u`` the wavelength coordinate of their tables)."""
            throughput = mi.Spectrum(1.0)
            result = mi.Spectrum(0.0)
            lens_ids = {sh.id() for sh in lens_shapes}
            for _ in range(self.max_interfaces + 1):
                if not alive:
                    break
                si = scene.ray_intersect(ray, alive)
                hit = bool(alive and si.is_valid())
                emitter = si.emitter(scene, hit)
                hit_em = hit and emitter is not None
                if hit_em:
                    result += throughput * emitter.eval(si, True)
                on_lens = hit and not hit_em and si.shape is not None and si.shape.id() in lens_ids
                eta_k = eta
                if eta is None:
                    eta_k = self._iface_eta(u, int(self._face_iface[int(si.prim_index)]), True) if on_lens else 1.0
                wi = si.to_local(-ray.d)
                F, cos_t, eta_it, eta_ti = mi.fresnel(mi.Frame3f.cos_theta(wi), eta_k)
                wo_local = mi.refract(wi, cos_t, eta_ti)
                if on_lens:
                    throughput *= 1.0 - F
                alive = on_lens and not bool(F >= 1.0)
                ray = si.spawn_ray(si.to_world(wo_local))
            return result, mi.Bool(True), []

        def aov_names(self):
            return []

        def to_string(self) -> str:
            return (f"LensFollowIntegrator[max_interfaces={self.max_interfaces}, eta={self._eta_value}, "
                    f"lens_ids={list(self.lens_ids) or 'all dielectric shapes'}]")

    return LensFollowIntegrator


_CLASSES: dict[str, type] = {}


def integrator_class(variant: str | None = None) -> type:
    variant = variant or mi.variant()
    if variant is None:
        raise RuntimeError("lensfollow: no Mitsuba variant is set; call simcapture.variants.set_variant() first")
    if variant not in _CLASSES:
        _CLASSES[variant] = _make_class()
    return _CLASSES[variant]


def register(variant: str | None = None) -> type:
    """Register ``lensfollow`` for the current variant (selecting the mono variant if none is set)."""
    if variant is None and mi.variant() is None:
        from simcapture.variants import set_variant

        set_variant("mono")
    if variant is not None and variant != mi.variant():
        mi.set_variant(variant)
    cls = integrator_class()
    mi.register_integrator(PLUGIN_NAME, lambda props: cls(props))
    return cls
