"""``lensfollow`` + the film-plane sensor in mesh mode, against closed forms.

A parallel glass plate between the exit-aperture disc and a uniform Lambertian emitter changes
nothing but the Fresnel losses (radiance is invariant through two parallel refractions): the
irradiance is the bare-disc value times the two-interface transmittance (1 - R)², R = ((n-1)/(n+1))²
at normal incidence (the f/10 cone changes R by < 1e-4). Total internal reflection never happens in a
plate, and the kernel is not recompiled for a new IOR.
"""

import numpy as np
import pytest

L = 2.0


@pytest.fixture
def mi(mono_variant):
    import mitsuba as mi

    from simcapture.render import register_plugins

    register_plugins()
    return mi


def _scene(mi, with_plate: bool, eta: float = 1.5):
    d = {"type": "scene",
         "integrator": {"type": "lensfollow", "eta": eta},
         "sensor": {"type": "filmplane", "lens_mode": "mesh", "sensor_z": 60.0, "aperture_z": 10.0,
                    "aperture_diameter": 5.0, "pixel_pitch_um": 1000.0,
                    "film": {"type": "hdrfilm", "width": 9, "height": 3, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 256}},
         "e": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, -300]).scale(5000),
               "emitter": {"type": "area", "radiance": {"type": "uniform", "value": L}}}}
    if with_plate:
        # a 4 mm plate from z = 2 to 6, 60 mm wide: every sampled ray crosses both faces
        d["plate"] = {"type": "cube", "to_world": mi.ScalarTransform4f().translate([0, 0, 4]).scale([30, 30, 2]),
                      "bsdf": {"type": "dielectric", "int_ior": eta, "ext_ior": 1.0}}
    return mi.load_dict(d)


def _render(mi, scene, seed=0):
    return np.array(mi.render(scene, seed=seed)).squeeze()


def test_plate_transmits_fresnel_squared(mi):
    bare = _render(mi, _scene(mi, False))
    for eta in (1.5, 1.7):
        plate = _render(mi, _scene(mi, True, eta))
        R = ((eta - 1) / (eta + 1)) ** 2
        np.testing.assert_allclose(plate / bare, (1 - R) ** 2, rtol=0.004)


def test_new_ior_reuses_the_kernel(mi, jit_variant):
    import drjit as dr

    scene = _scene(mi, True, 1.5)
    integ = scene.integrator()
    a = _render(mi, scene)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    integ.set_eta(1.7)
    b = _render(mi, scene)
    hist = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert hist and all(k["cache_hit"] for k in hist)
    assert b.mean() < a.mean()  # more reflection loss at the higher index
    with pytest.raises(ValueError, match="eta"):
        integ.set_eta(-1.0)
