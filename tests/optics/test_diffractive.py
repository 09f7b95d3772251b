import numpy as np
import pytest

from simcapture.optics import LensDataError, get_lens, get_material, lens_from_dict
from simcapture.optics.mesh import tessellate
from simcapture.optics.paraxial import paraxial
from simcapture.optics.trace import trace_rays


@pytest.mark.parametrize("lam", [450.0, 550.0, 650.0])
def test_focal_length_scales_as_one_over_lambda(lam):
    lens = get_lens("fresnel_100mm")
    assert paraxial(lens, lam).efl_mm == pytest.approx(100.0 * 550.0 / lam, rel=1e-12)


def test_grating_equation_and_focus_at_design_wavelength():
    lens = get_lens("fresnel_100mm")
    y = np.linspace(0.2, 4.0, 12)
    o = np.column_stack([np.zeros_like(y), y, np.full_like(y, -1.0)])
    tr = trace_rays(lens, o, np.tile([0, 0, 1.0], (len(y), 1)), 550.0)
    assert tr.alive.all()
    # after the flat back face the exit angle is the grating's: sin = -y / sqrt(y^2 + f^2)
    np.testing.assert_allclose(tr.directions[:, 1], -tr.positions[:, 1] * 0 - y / np.hypot(y, 100.0), rtol=1e-12)
    # the hyperbolic phase focuses collimated light on axis (the 1 mm plate adds < 0.1 um)
    pts = tr.at_z(paraxial(lens, 550.0).rear_focal_z_mm)
    assert np.max(np.abs(pts[:, 1])) < 2e-4
    np.testing.assert_allclose(tr.weight, tr.weight[0], rtol=1e-3)  # efficiency 1, Fresnel losses only


def test_efficiency():
    g = get_lens("fresnel_100mm").surfaces[0].geometry
    assert g.efficiency(550.0) == pytest.approx(1.0)
    n = get_material("fused_silica")
    alpha = (550.0 / 450.0) * (n.n(450.0) - 1) / (n.n(550.0) - 1)
    assert g.efficiency(450.0) == pytest.approx(np.sinc(1 - alpha) ** 2)
    assert 0.7 < g.efficiency(450.0) < 0.95 and 0.85 < g.efficiency(650.0) < 0.99


def test_two_stack():
    lens = get_lens("fresnel_2stack_50mm")
    n = get_material("fused_silica").n(550.0)
    phi = 0.01
    d_red = 1.0 / n + 0.5  # relief 1 -> relief 2: 1 mm of glass and 0.5 mm of air
    assert paraxial(lens, 550.0).efl_mm == pytest.approx(1 / (2 * phi - d_red * phi * phi), rel=1e-12)
    assert 50.0 < lens.focal_length_mm < 55.0


def test_no_mesh_and_bad_input():
    with pytest.raises(ValueError, match="diffractive"):
        tessellate(get_lens("fresnel_100mm"))
    d = {"name": "x", "surfaces": [
        {"radius_mm": 50.0, "thickness_mm": 1, "material": "PMMA", "semi_aperture_mm": 4, "diffractive": {"focal_length_mm": 100}},
        {"radius_mm": "inf", "material": "air", "semi_aperture_mm": 4}]}
    with pytest.raises(LensDataError, match=r"surfaces\[0\]\.diffractive: .*flat"):
        lens_from_dict(d)
    d["surfaces"][0]["radius_mm"] = "inf"
    d["surfaces"][0]["diffractive"] = {"f": 100}
    with pytest.raises(LensDataError, match="focal_length_mm"):
        lens_from_dict(d)
