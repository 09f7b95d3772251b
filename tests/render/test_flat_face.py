"""The flat end face traced in closed form (``lensfollow`` + :func:`simcapture.optics.mesh.flat_end_face`).

The folded 3 mm plate's plane front (and the turned plate's plane back) is found in the float32 mesh, its covered
disc is the inscribed circle of the rim polygon, and the integrator's shortcut (``ray_test`` of the segment to the
plane, the mesh where it is blocked, the last segment in the scene without the lens) returns per sample what the
mesh intersection returns: the same rays give the same radiance per lane, to float rounding, including the ~9 %
of the plate's inner rays that meet a riser or the rim before the plane (had those been taken as plane hits, their
lanes would differ by the whole Fresnel transmittance and direction).
"""

import numpy as np
import pytest

from simcapture.optics import get_lens
from simcapture.optics.mesh import flat_end_face, tessellate


def _outer_ring_count(mesh, z, r_rim):
    v = mesh.vertices.astype(np.float32).astype(np.float64)
    on = (v[:, 2] == np.float32(z)) & np.isclose(np.hypot(v[:, 0], v[:, 1]), r_rim, rtol=1e-6)
    on &= mesh.normals[:, 2] != 0  # the face's own ring, not the rim's duplicate
    return int(on.sum())


@pytest.mark.parametrize("name, z, s", [("peng2019_3mm_folded", 0.0, -1.0), ("peng2019_3mm_folded_turned", 3.0, 1.0)])
def test_flat_face_is_the_inscribed_disc(name, z, s):
    lens = get_lens(name)
    m = tessellate(lens, 1e-3)
    f = flat_end_face(m.vertices, m.faces, m.normals)
    r_rim = lens.surfaces[0].semi_aperture_mm
    M = _outer_ring_count(m, z, r_rim)
    assert M >= 32
    assert f is not None and f.z_mm == z and f.outward_z == s
    # the polygon of M rim vertices covers the disc of radius r cos(pi / M), no more (float32 vertices)
    assert f.radius_mm == pytest.approx(r_rim * np.cos(np.pi / M), rel=1e-6)
    assert 0 < f.triangles < m.n_triangles


def test_no_flat_face_on_curved_lenses():
    m = tessellate(get_lens("peng2019_10mm"), 1e-3)
    assert flat_end_face(m.vertices, m.faces, m.normals) is None
    # an annulus at the extreme z (the axis not covered) is no flat face either
    from simcapture.optics.mesh import stop_annulus

    V, F, N = stop_annulus(-5.0, 4.0, 10.0)
    assert flat_end_face(V, F, N) is None


@pytest.fixture(scope="module")
def scenes(jit_variant):
    from simcapture.render.params import resolve_params
    from simcapture.render.scene import RenderScene, plan_scene

    out = {}
    for lens in ("peng2019_3mm_folded", "peng2019_3mm_folded_turned"):
        plan = plan_scene(resolve_params("scenes/lcd.xml", {"lens": lens, "resolution": "96x64"}))
        rs = RenderScene(plan)
        tex_w, tex_h = plan.display["texture_px"]
        rs.set_display(np.ones((tex_h, tex_w), np.float32))
        rs.set_eta(float(plan.lens.relative_index(550.0)))
        out[lens] = rs
    return out


def _lanes(rs, spp, seed):
    """Radiance per lane of the capture camera (the lanes of RenderScene.pixel_values), and the lanes' count."""
    import mitsuba as mi

    from simcapture.render.scene import sample_lanes

    sensor = rs.sensors["camera"]
    H, W = rs.film_shape("camera")
    px = np.arange(H * W, dtype=np.uint32)
    sampler = sensor.sampler().clone()
    sampler.seed(seed, len(px) * spp)
    pos, ap, _ = sample_lanes(sampler, px, spp, W, H, seed, False)
    ray, weight = sensor.sample_ray(0.0, sampler.next_1d(), pos, ap)
    L, _, _ = rs.integrator.sample(rs.scene, sampler, mi.RayDifferential3f(ray), None, mi.Bool(True))
    return np.asarray((weight * L)[0], dtype=np.float64)


@pytest.mark.parametrize("lens", ["peng2019_3mm_folded", "peng2019_3mm_folded_turned"])
def test_closed_form_face_matches_the_mesh_per_lane(scenes, lens):
    rs = scenes[lens]
    integ = rs.integrator
    face = integ.flat_face()
    assert face is not None and rs.mesh_info["flat_face"]["radius_mm"] == face[0].radius_mm
    try:
        a = _lanes(rs, 16, 3)
        integ.set_flat_face(None)
        b = _lanes(rs, 16, 3)
    finally:
        integ.set_flat_face(*face)
    lit = b > 0
    assert lit.mean() > 0.3           # a uniform display: most lanes reach it
    # the same lanes reach the display (a flip only where rounding moves a ray across the display's or stop's edge)
    assert np.mean((a > 0) != lit) < 1e-4
    both = lit & (a > 0)
    rel = np.abs(a[both] / b[both] - 1)
    # the transmittance (1 - F) of every interface agrees to float rounding, lane by lane
    assert np.quantile(rel, 0.9999) < 1e-4 and np.median(rel) < 1e-6
    assert a.sum() / b.sum() == pytest.approx(1.0, abs=1e-5)


def test_last_segment_sees_a_new_display_texture(scenes):
    """The scene without the lens (the last segment after the flat face) shares the display's texture object: a
    texture uploaded after its first use is what it shows (radiance x 2.5 -> every lit lane x 2.5)."""
    rs = scenes["peng2019_3mm_folded"]
    tex_w, tex_h = rs.plan.display["texture_px"]
    a = _lanes(rs, 4, 5)
    try:
        rs.set_display(np.full((tex_h, tex_w), 2.5, np.float32))
        b = _lanes(rs, 4, 5)
    finally:
        rs.set_display(np.ones((tex_h, tex_w), np.float32))
    assert (a > 0).mean() > 0.3
    np.testing.assert_allclose(b, 2.5 * a, rtol=1e-6)

