import pytest

from simcapture.optics import build_lens, get_lens, get_material
from simcapture.optics.paraxial import paraxial, paraxial_image
from simcapture.optics.trace import trace_rays

LAM = 587.56


@pytest.mark.parametrize("R1, R2, d", [(50.0, -50.0, 5.0), (30.0, 200.0, 8.0), (-40.0, -15.0, 6.0), (25.0, "inf", 4.0)])
def test_thick_lens_lensmaker(R1, R2, d):
    lens = build_lens("sp", [
        {"radius_mm": R1, "thickness_mm": d, "material": "N-BK7", "semi_aperture_mm": 6},
        {"radius_mm": R2, "material": "air", "semi_aperture_mm": 6}], stop={"diameter_mm": 12})
    n = get_material("N-BK7").n(LAM)
    c1 = 1 / R1
    c2 = 0.0 if R2 == "inf" else 1 / R2
    phi = (n - 1) * (c1 - c2 + (n - 1) * d * c1 * c2 / n)
    p = paraxial(lens, LAM)
    assert p.efl_mm == pytest.approx(1 / phi, rel=1e-12)
    assert p.bfl_mm == pytest.approx((1 - (n - 1) * d * c1 / n) / phi, rel=1e-12)
    assert p.ffl_mm == pytest.approx(-(1 + (n - 1) * d * c2 / n) / phi, rel=1e-12)
    assert p.rear_focal_z_mm - p.rear_principal_z_mm == pytest.approx(p.efl_mm, rel=1e-12)


@pytest.mark.parametrize("name", ["peng2019_3mm", "peng2019_10mm", "asphere_singlet"])
def test_paraxial_matches_exact_trace_near_axis(name):
    lens = get_lens(name)
    p = paraxial(lens, LAM)
    h = 1e-3
    tr = trace_rays(lens, [[0, h, -5.0]], [[0, 0, 1.0]], LAM)
    pos, d = tr.positions[0], tr.directions[0]
    z_cross = pos[2] - pos[1] * d[2] / d[1]
    assert z_cross == pytest.approx(p.rear_focal_z_mm, abs=2e-5)
    efl = -h / (d[1] / d[2])
    assert efl == pytest.approx(p.efl_mm, rel=1e-6)


def test_finite_object_gaussian():
    lens = get_lens("peng2019_10mm")
    p = paraxial(lens, LAM)
    zi, m = paraxial_image(lens, 1200.0)
    s = 1200.0 + p.front_principal_z_mm
    v = zi - p.rear_principal_z_mm
    assert 1 / s + 1 / v == pytest.approx(1 / p.efl_mm, rel=1e-12)
    assert m == pytest.approx(-v / s, rel=1e-10)


def test_efl_invariant_under_turning_the_lens():
    for key in ("peng2019_3mm", "peng2019_10mm"):
        a = paraxial(get_lens(key), LAM).efl_mm
        b = paraxial(get_lens(key, orientation="literal"), LAM).efl_mm
        assert a == pytest.approx(b, rel=1e-12)
        assert 43.0 < a < 44.2  # Table-1 lenses: ~43-44 mm
