import numpy as np
import pytest

from simcapture.optics import LensDataError, get_lens
from simcapture.optics.presets import CALIBRATED
from simcapture.optics.fresnel import fold_surface
from simcapture.optics.surfaces import EvenAsphere
from simcapture.optics.trace import trace_rays

LAM = 587.56
# the 3 mm design's asphere turned toward the scene (sag grows toward +z, into the plate)
BASE = EvenAsphere(21.399, 0.0, (-1.080e-5, 1.828e-8, -2.981e-10, 7.834e-13), "asph")


@pytest.fixture(scope="module")
def folded():
    return fold_surface(BASE, 11.75, +1, zone_depth_mm=0.2, draft_deg=2.0, fillet_radius_mm=0.016)


def test_zone_boundaries_at_constant_depth(folded):
    rk = np.array(folded.boundaries_mm)
    np.testing.assert_allclose(BASE.sag(rk), 0.2 * np.arange(1, len(rk) + 1), atol=1e-12)
    assert len(folded.zones()) == len(rk) + 1 == 17  # total sag 3.29 mm / 0.2 mm
    rep = folded.report()
    assert rep["max_depth_mm"] <= 0.2 and rep["max_depth_mm"] > 0.19


def test_profile_is_shifted_asphere_on_optical_zones(folded):
    for z in folded.zones():
        r = np.linspace(z.r_start_mm, z.fillet_start_mm, 50)[1:-1]
        np.testing.assert_allclose(folded.eval(r)[0], BASE.sag(r) - BASE.sag(z.r_start_mm), atol=1e-14)
        np.testing.assert_allclose(folded.eval(r)[1], BASE.slope(r), atol=1e-14)  # same slopes: same refraction


def test_continuity_tangency_and_crests(folded):
    eps = 1e-10
    for z in folded.zones()[:-1]:
        for rj in (z.fillet_start_mm, z.riser_start_mm):  # C1 junctions (tool tip tangent to both)
            (h0, s0, _), (h1, s1, _) = folded.eval(np.array([rj - eps])), folded.eval(np.array([rj + eps]))
            assert abs(h1[0] - h0[0]) < 1e-8
            assert abs(np.arctan(s1[0]) - np.arctan(s0[0])) < 1e-3
        # the crest: continuous height, a corner (riser slope -1/tan(2 deg) vs the zone's slope)
        (h0, s0, _), (h1, s1, _) = folded.eval(np.array([z.r_end_mm - eps])), folded.eval(np.array([z.r_end_mm + eps]))
        assert abs(h1[0] - h0[0]) < 1e-8 and abs(h1[0]) < 1e-8
        assert s0[0] == pytest.approx(-1 / np.tan(np.deg2rad(2.0)), rel=1e-9) and s1[0] > 0


def test_fillet_is_a_16um_circle(folded):
    for pc in folded.pieces():
        if pc.kind != "arc":
            continue
        r = np.linspace(pc.r_a, pc.r_b, 20)
        h = folded.piece_eval(pc, r)[0]
        np.testing.assert_allclose(np.hypot(r - pc.center[0], h - pc.center[1]), 0.016, rtol=1e-9)


def test_slopes_vs_finite_differences(folded):
    for pc in folded.pieces():
        if pc.r_b - pc.r_a < 1e-5:
            continue
        r = np.linspace(pc.r_a, pc.r_b, 7)[1:-1]
        d = 1e-3 * (pc.r_b - pc.r_a) / 7
        fd = (folded.piece_eval(pc, r + d)[0] - folded.piece_eval(pc, r - d)[0]) / (2 * d)
        np.testing.assert_allclose(folded.piece_eval(pc, r)[1], fd, rtol=1e-5, atol=1e-8)


def test_lost_area_matches_axial_rays(folded):
    # rays parallel to the axis land at their own radius: the stray share equals the lost area
    # (folded asphere first: the turned-around reading)
    lens = get_lens("peng2019_3mm_folded_turned")
    rng = np.random.default_rng(5)
    n = 200_000
    r = 11.75 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    o = np.column_stack([r * np.cos(a), r * np.sin(a), np.full(n, -1.0)])
    from simcapture.optics.trace import intersect_surface

    d = np.tile([0, 0, 1.0], (n, 1))
    t, hit, _ = intersect_surface(lens.surfaces[0], o, d)
    q = o + d * t[:, None]
    first_on_riser_or_fillet = ~lens.surfaces[0].geometry.is_optical(np.hypot(q[:, 0], q[:, 1]))
    lost = lens.surfaces[0].geometry.lost_area_fraction()
    assert hit.all() and 0.03 < lost["total"] < 0.08  # 17 zones: 5.3 %
    sigma = np.sqrt(lost["total"] * (1 - lost["total"]) / n)
    assert abs(first_on_riser_or_fillet.mean() - lost["total"]) < 4 * sigma
    # stray also counts rays that meet a riser from inside the plate after refracting near a crest
    tr = trace_rays(lens, o, d, LAM)
    assert tr.stray.mean() > first_on_riser_or_fillet.mean()
    assert np.all(tr.stray[first_on_riser_or_fillet & tr.alive])


def test_deep_zone_focus_offset():
    # literal orientation (flat side first): inside the plate an axial ray stays axial; zone k's
    # surface sits |h(r_k)| closer to the sensor than the unfolded asphere, with the same slope,
    # so its ray crosses the axis exactly |h(r_k)| later.
    fl = get_lens("peng2019_3mm_folded", orientation="literal", zone_depth_mm=0.2)
    un = get_lens("peng2019_3mm", orientation="literal", semi_aperture_mm=11.2)
    g = fl.surfaces[1].geometry
    for z in g.zones()[1:10]:
        r = 0.5 * (z.r_start_mm + z.fillet_start_mm)
        o = np.array([[0.0, r, -1.0]])
        a = trace_rays(fl, o, [[0, 0, 1.0]], LAM)
        b = trace_rays(un, o, [[0, 0, 1.0]], LAM)
        za = a.positions[0, 2] - a.positions[0, 1] * a.directions[0, 2] / a.directions[0, 1]
        zb = b.positions[0, 2] - b.positions[0, 1] * b.directions[0, 2] / b.directions[0, 1]
        assert za - zb == pytest.approx(abs(g.base.sag(z.r_start_mm)), abs=1e-9)
        np.testing.assert_allclose(a.directions, b.directions, atol=1e-12)


def test_fold_modes():
    f = fold_surface(BASE, 11.75, +1, n_zones=5)
    np.testing.assert_allclose(np.diff([0, *BASE.sag(np.array(f.boundaries_mm))]), BASE.sag(11.75) / 5, rtol=1e-10)
    w = fold_surface(BASE, 11.75, +1, zone_width_mm=1.0)
    np.testing.assert_allclose(w.boundaries_mm, np.arange(1.0, 11.5, 1.0))
    assert len(w.zones()) == 12


@pytest.mark.parametrize("kw, match", [
    (dict(zone_depth_mm=0.2, n_zones=3), "exactly one"),
    (dict(), "exactly one"),
    (dict(zone_depth_mm=0.2, draft_deg=0.0), "draft_deg"),
    (dict(zone_depth_mm=-0.1), "zone_depth_mm must be > 0"),
    (dict(zone_width_mm=0.02), "too narrow"),
    (dict(n_zones=2.5), "n_zones"),
])
def test_bad_fold_parameters(kw, match):
    with pytest.raises(ValueError, match=match):
        fold_surface(BASE, 11.75, +1, **kw)


def test_fold_leaving_material_and_lens_field_name():
    with pytest.raises(ValueError, match="leaves the material"):
        fold_surface(BASE, 11.75, -1, zone_depth_mm=0.2)
    with pytest.raises(LensDataError, match=r"surfaces\[1\]\.fresnel: .*draft_deg"):
        get_lens("peng2019_3mm_folded", draft_deg=-1.0)  # literal: the folded asphere is the second surface


def test_folded_presets_are_thin_plates():
    for name in ("peng2019_3mm_folded", "peng2019_10mm_folded"):
        for o in ("scene_asphere", "literal"):
            lens = get_lens(name, orientation=o)
            assert lens.stop.diameter_mm == 23.5
            # zone depth: the calibration study's 0.4 mm in the literal reading, 0.2 mm turned around
            depth = CALIBRATED[name.removesuffix("_folded")]["zone_depth_mm"] if o == "literal" else 0.2
            folded = [s for s in lens.surfaces if s.is_folded]
            assert folded and all(s.geometry.report()["max_depth_mm"] <= depth + 1e-12 for s in folded)
            assert any(s.geometry.report()["max_depth_mm"] > 0.9 * depth for s in folded)


def test_ray_near_a_crest_is_reflected_by_the_riser_inside_the_plate():
    # asphere toward the scene: an axial ray refracted 5 um outside a crest runs inward inside the
    # plate and meets the riser of that boundary from the glass side at grazing incidence: TIR sends
    # it outward. 100 um further out the zone refracts it normally (inward, toward the focus).
    lens = get_lens("peng2019_3mm_folded_turned")
    rk = lens.surfaces[0].geometry.boundaries_mm[8]
    o = np.array([[0.0, rk + 0.005, -1.0], [0.0, rk + 0.1, -1.0]])
    tr = trace_rays(lens, o, np.tile([0, 0, 1.0], (2, 1)), LAM)
    assert tr.alive.all()
    assert tr.stray[0] and not tr.stray[1]
    assert tr.directions[0, 1] > 0 > tr.directions[1, 1]
    assert 0 < tr.weight[0] <= 1 and np.all(np.isfinite(tr.positions))
