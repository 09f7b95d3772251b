"""Numerical stability of the optics the PSF maps rest on: grazing and beyond-TIR rays at both
surfaces, the steepest Fresnel riser and the rounded valley, float32 vs float64 sag and normals at
the rim (r = 11.75-12 mm), a conic whose domain ends just inside the aperture, the ends of PMMA's
wavelength range, and the trace with 1 sample per pixel.

Tolerances: Fresnel transmittances lie in [0, 1] exactly; float32 sag within 2e-6 mm of float64
(float32's spacing at 12 mm is 9.5e-7 mm); normals within 1e-6 of unit length and of float64.
"""

import math

import numpy as np
import pytest

from simcapture.optics import SurfaceDomainError, WavelengthRangeError, get_lens
from simcapture.optics.lens import LensDataError, build_lens
from simcapture.optics.trace import trace_rays


def _finite(res):
    for a in (res.positions, res.directions, res.weight):
        assert np.all(np.isfinite(a))
    assert np.all((res.weight >= 0) & (res.weight <= 1))
    assert np.all(res.weight[~res.alive] == 0)
    assert np.all(res.weight[res.tir] == 0)


def _parallel_rays(x, angle_deg=0.0, z0=-5.0):
    x = np.asarray(x, float)
    a = math.radians(angle_deg)
    o = np.stack([x - math.tan(a) * (0 - z0), np.zeros_like(x), np.full_like(x, z0)], axis=1)
    d = np.tile([math.sin(a), 0.0, math.cos(a)], (len(x), 1))
    return o, d


@pytest.mark.parametrize("orientation", ["scene_asphere", "literal"])
def test_grazing_incidence_is_finite_and_transmits_less(orientation):
    lens = get_lens("peng2019_3mm_folded", orientation=orientation)
    angles = [0.0, 60.0, 80.0, 89.0, 89.99, 90.0]
    T = []
    for ang in angles:
        d = np.tile([math.sin(math.radians(ang)), 0.0, math.cos(math.radians(ang))], (200, 1))
        y = np.linspace(-5, 5, 200)
        o = np.stack([np.full(200, -1.0), y, np.full(200, -1e-3)], axis=1)   # just in front of the vertex
        res = trace_rays(lens, o, d, 550.0)
        _finite(res)
        T.append(res.weight.max())
    assert T[0] > 0.9 and T[-1] == 0.0                     # 90 deg: parallel to the plate, never enters
    assert T[3] < T[2] < T[1] < T[0] + 1e-12               # Fresnel: less light toward grazing


@pytest.mark.parametrize("orientation, field_deg", [("literal", 40.0), ("scene_asphere", 65.0)])
def test_beyond_critical_angle_rays_are_flagged_with_zero_weight(orientation, field_deg):
    lens = get_lens("peng2019_3mm", orientation=orientation)
    o, d = _parallel_rays(np.linspace(-9.5, 9.5, 4001), field_deg)
    res = trace_rays(lens, o, d, 450.0)
    _finite(res)
    assert res.tir.sum() > 20                              # the critical angle is crossed inside the plate
    assert np.allclose(np.linalg.norm(res.directions, axis=1), 1.0)


def test_steepest_riser_and_rounded_valley():
    """Rays into the outermost zone's riser and 16-um fillet: finite, and the valley does not refract
    as the design does (the contrast-loss source of the supplement), while the profile does."""
    folded = get_lens("peng2019_3mm_folded_turned")  # rays meet the folded asphere first
    g = folded.surfaces[0].geometry
    zones = [z for z in g.zones() if z.fillet_start_mm < z.r_end_mm]
    steep = max(zones, key=lambda z: abs(float(g.base.slope(z.fillet_start_mm))))
    r_valley = np.linspace(steep.fillet_start_mm, steep.riser_start_mm, 41)[1:-1]
    r_riser = np.linspace(steep.riser_start_mm, steep.r_end_mm, 41)[1:-1]
    r_profile = np.linspace(steep.r_start_mm + 0.01, steep.fillet_start_mm - 0.005, 20)
    for r in (r_valley, r_riser, r_profile):
        for ang in (0.0, 20.0):
            res = trace_rays(folded, *_parallel_rays(r, ang, z0=-2.0), 550.0)
            _finite(res)
    unfolded = get_lens("peng2019_3mm_turned")             # the same asphere, unfolded (r <= 10 mm)
    # design direction: the unfolded asphere's refraction at the same radius (folding keeps slopes);
    # compared on the steepest zone inside the unfolded lens' 10 mm aperture
    base = g.base
    inner = max((z for z in zones if z.r_end_mm < 10.0), key=lambda z: abs(float(base.slope(z.fillet_start_mm))))
    rv = np.linspace(inner.fillet_start_mm, inner.riser_start_mm, 21)[1:-1]
    rp = np.linspace(inner.r_start_mm + 0.1, inner.fillet_start_mm - 0.01, 20)   # clear of the crest shadow
    for r, expect_design in ((rp, True), (rv, False)):
        a = trace_rays(folded, *_parallel_rays(r, 0.0, z0=-2.0), 550.0)
        b = trace_rays(unfolded, *_parallel_rays(r, 0.0, z0=-2.0), 550.0)
        ok = a.alive & b.alive
        dev = np.abs(np.arctan2(a.directions[ok, 0], a.directions[ok, 2]) - np.arctan2(b.directions[ok, 0], b.directions[ok, 2]))
        if expect_design:
            assert ok.sum() > 5 and dev.max() < 1e-9
        else:
            assert (~a.alive).any() or dev.max() > 1e-3
    assert abs(float(base.slope(steep.fillet_start_mm))) > 0.3  # it is a steep zone


def test_float32_sag_and_normals_at_the_rim_do_not_crack_or_flip():
    lens = get_lens("peng2019_3mm_folded", semi_aperture_mm=12.0)
    from simcapture.optics.mesh import tessellate
    mesh = tessellate(lens, sag_tolerance_mm=1e-3)
    r = np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1])
    rim = r >= 11.75
    assert rim.sum() > 100
    v32 = mesh.vertices.astype(np.float32)
    assert np.max(np.abs(v32[rim].astype(np.float64) - mesh.vertices[rim])) < 2e-6
    n32 = mesh.normals.astype(np.float32).astype(np.float64)
    assert np.all(np.abs(np.linalg.norm(n32, axis=1) - 1.0) < 1e-6)
    assert np.max(np.abs(n32 - mesh.normals)) < 1e-6
    # no flips: every face's float32 geometric normal agrees with its vertices' analytic normals
    f = mesh.faces
    p = v32.astype(np.float64)[f]
    gn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area = np.linalg.norm(gn, axis=1)
    big = area > 1e-10
    vn = n32[f].sum(axis=1)
    assert np.all(np.einsum("ij,ij->i", gn[big], vn[big]) > 0)
    # no cracks: after welding vertices that coincide in float32 (the crests carry duplicated
    # vertices with their own normals), a closed 2-manifold: every edge shared by exactly two faces
    _, weld = np.unique(v32, axis=0, return_inverse=True)
    f = weld.ravel()[f]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)
    # the analytic sag in float32 at r = 11.75 .. 12 mm
    rr = np.linspace(11.75, 12.0, 101)
    g = next(s for s in lens.surfaces if s.is_folded).geometry.base
    s64 = g.sag(rr)
    s32 = g.sag(rr.astype(np.float32).astype(np.float64))
    assert np.max(np.abs(s64 - s32)) < 2e-6


def test_conic_domain_limit_just_inside_the_aperture_is_a_clear_error():
    r_domain = 11.9
    R = 12.0
    K = R**2 / r_domain**2 - 1.0                         # 1 - (1+K) c^2 r^2 = 0 at r = 11.9 mm
    def surfaces(semi):
        return [{"name": "front", "radius_mm": R, "conic": K, "aspheric": [], "thickness_mm": 12.0,
                 "material": "PMMA", "semi_aperture_mm": semi},
                {"name": "back", "radius_mm": "inf", "conic": 0.0, "aspheric": [], "material": "air",
                 "semi_aperture_mm": semi}]
    with pytest.raises((SurfaceDomainError, LensDataError), match=r"outside the conic's domain r < 11\.9"):
        build_lens("conic_edge", surfaces(12.0), stop={"z_mm": 0.0, "diameter_mm": 24.0})
    lens = build_lens("conic_edge", surfaces(11.85), stop={"z_mm": 0.0, "diameter_mm": 23.7})
    res = trace_rays(lens, *_parallel_rays(np.linspace(-11.84, 11.84, 501), 0.0, z0=-10.0), 550.0)
    _finite(res)                                         # slopes grow steep near the limit, no NaN


def test_ends_of_the_pmma_range():
    from simcapture.optics.materials import get_material
    pmma = get_material("PMMA")
    lo, hi = pmma.range_nm
    n = pmma.n(np.array([lo, 0.5 * (lo + hi), hi]))
    assert np.all(np.isfinite(n)) and n[0] > n[1] > n[2] > 1.4   # normal dispersion over the range
    lens = get_lens("peng2019_3mm_folded")
    for lam in (lo, hi):
        _finite(trace_rays(lens, *_parallel_rays(np.linspace(-11, 11, 301)), lam))
    for bad in (lo - 1.0, hi + 1.0, float("nan")):
        with pytest.raises((WavelengthRangeError, ValueError), match="nm|wavelength"):
            trace_rays(lens, *_parallel_rays([0.0]), bad)


def test_trace_with_one_sample_per_pixel_is_finite_and_unbiased():
    from simcapture.render import CaptureSession
    sess = CaptureSession("scenes/lcd.xml", defines={"resolution": "48x32", "bands": "540:560:1", "lens": "ideal"})
    from simcapture import report
    L = report.display_radiance(sess, "skimage:camera")
    one = report.trace_bands(sess, L, 1, 1, seed=3)
    many = report.trace_bands(sess, L, 64, 8, seed=4)
    assert np.all(np.isfinite(one.mean)) and one.mean.min() >= 0.0
    # unbiased: the image means agree within 5 standard errors of the 1-spp mean
    per_pixel_sd = np.sqrt(many.batches.var(axis=0, ddof=1) * 8)   # spread of an 8-spp batch ~ per pixel
    se = np.sqrt(np.sum(per_pixel_sd**2 * 8)) / per_pixel_sd.size   # 1-spp variance = 8 x 8-spp variance
    assert abs(one.mean.mean() - many.mean.mean()) < 5 * se + 1e-12
