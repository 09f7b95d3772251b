import json

import numpy as np
import pytest

from simcapture.optics import LensDataError, get_lens, lens_from_dict
from simcapture.optics.lens import flip_prescription
from simcapture.optics.paraxial import paraxial
from closed_form import SULTANOVA_PMMA_N, thick_lens_efl, ynu_efl


def good():
    return {"name": "t", "surfaces": [
        {"name": "front", "radius_mm": 21.399, "aspheric": [-1.08e-5], "thickness_mm": 3.0, "material": "PMMA",
         "semi_aperture_mm": 8.0},
        {"name": "back", "radius_mm": "inf", "material": "air", "semi_aperture_mm": 8.0}]}


def test_good_dict_and_json_roundtrip():
    lens = lens_from_dict(good())
    again = lens_from_dict(json.loads(json.dumps(lens.to_dict())))
    assert again.focal_length_mm == pytest.approx(lens.focal_length_mm, rel=0)
    assert again.surfaces[1].z_vertex_mm == 3.0


@pytest.mark.parametrize("path, value, match", [
    ((), "surfaces", r"missing field 'surfaces'"),
    ((0,), "radius_mm", r"surfaces\[0\]: missing field 'radius_mm'"),
    ((0,), "material", r"surfaces\[0\]: missing field 'material'"),
    ((1,), "semi_aperture_mm", r"surfaces\[1\]: missing field 'semi_aperture_mm'"),
    ((0,), "thickness_mm", r"surfaces\[0\]: missing field 'thickness_mm'"),
])
def test_missing_fields_named(path, value, match):
    d = good()
    if path:
        del d["surfaces"][path[0]][value]
    else:
        del d[value]
    with pytest.raises(LensDataError, match=match):
        lens_from_dict(d)


def test_negative_thickness():
    d = good()
    d["surfaces"][0]["thickness_mm"] = -1.0
    with pytest.raises(LensDataError, match=r"surfaces\[0\]\.thickness_mm: must be >= 0"):
        lens_from_dict(d)


def test_overlapping_surfaces():
    # DESIGN.md: unfolded, the 3 mm design's asphere reaches the flat side at r = 11.23 mm
    with pytest.raises(LensDataError, match=r"overlap: at r = 11\.2"):
        get_lens("peng2019_3mm", semi_aperture_mm=11.75)
    with pytest.raises(LensDataError, match="overlap"):
        get_lens("peng2019_3mm", orientation="literal", semi_aperture_mm=11.5)


def test_aperture_beyond_conic_domain():
    d = good()
    d["surfaces"][0]["semi_aperture_mm"] = 22.0
    d["surfaces"][0]["aspheric"] = []
    d["surfaces"][0]["thickness_mm"] = 30.0
    with pytest.raises(LensDataError, match=r"surfaces\[0\].*'front'.*r = 22.*domain r < 21\.399"):
        lens_from_dict(d)


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d["surfaces"][0].__setitem__("material", "glassy"), r"surfaces\[0\]\.material: unknown material"),
    (lambda d: d["surfaces"][0].__setitem__("semi_aperture_mm", -2), r"semi_aperture_mm: must be > 0"),
    (lambda d: d["surfaces"][0].__setitem__("colour", 1), r"unknown field"),
    (lambda d: d.__setitem__("kind", "mirror"), r"'kind'"),
    (lambda d: d.__setitem__("stop", {"diameter_mm": 0}), r"diameter_mm: must be > 0"),
    (lambda d: d["surfaces"][0].__setitem__("radius_mm", "big"), r"radius_mm"),
    (lambda d: d.__setitem__("surfaces", []), r"non-empty list"),
])
def test_other_bad_fields(mutate, match):
    d = good()
    mutate(d)
    with pytest.raises(ValueError, match=match):
        lens_from_dict(d)


def test_ideal_and_pinhole_need_focal_length():
    with pytest.raises(LensDataError, match="focal_length_mm"):
        lens_from_dict({"kind": "ideal"})
    with pytest.raises(ValueError, match="focal_length_mm"):
        get_lens("pinhole", focal_length_mm=-3)


def test_flip_twice_is_identity():
    s = good()["surfaces"]
    twice = flip_prescription(flip_prescription(s))
    for a, b in zip(s, twice):
        assert float(a["radius_mm"]) == float(b["radius_mm"]) if a["radius_mm"] != "inf" else b["radius_mm"] == "inf"
        np.testing.assert_array_equal(a.get("aspheric", []), b.get("aspheric", []))
        assert a["material"] == b["material"]


def test_unknown_preset_lists_names():
    with pytest.raises(ValueError, match="peng2019_3mm_folded"):
        get_lens("peng2020")
    with pytest.raises(ValueError, match="unexpected keyword"):
        get_lens("ideal", colour="red")


def test_presets_have_real_geometry():
    from simcapture.optics import LENSES

    for name in LENSES:
        lens = get_lens(name)
        assert lens.focal_length_mm > 0 and np.isfinite(lens.focal_length_mm)
        if lens.kind == "refractive":
            diffractive = [s for s in lens.surfaces if hasattr(s.geometry, "kick")]
            assert diffractive or any(s.geometry.eval(np.zeros(1))[2][0] != 0 for s in lens.surfaces)
            assert lens.surfaces[0].z_vertex_mm == 0.0
            lam = diffractive[0].geometry.design_wavelength_nm if diffractive else 587.56
            # an independent closed form (the y-nu trace of the vertex powers), not paraxial() itself
            assert paraxial(lens, lam).efl_mm == pytest.approx(ynu_efl(lens, lam), rel=1e-9)


def test_table1_efl_from_the_lensmaker_equation_and_published_pmma():
    """The Table-1 designs' EFL at 587.6 nm from the thick-lens equation with Sultanova's n = 1.4906.

    Tolerance: the published index has 4 decimals (±5e-5), i.e. ±f·5e-5/(n-1) ≈ ±0.005 mm.
    """
    n = SULTANOVA_PMMA_N[587.6]
    f_b = thick_lens_efl(0.0, -1 / 21.399, 3.0, n)          # 3 mm design: flat front, R2 = -21.399
    f_a = thick_lens_efl(1 / 226.656, -1 / 23.164, 10.0, n)  # 10 mm design
    for name, f in (("peng2019_3mm", f_b), ("peng2019_3mm_folded", f_b), ("peng2019_10mm", f_a),
                    ("peng2019_10mm_folded", f_a)):
        assert paraxial(get_lens(name), 587.6).efl_mm == pytest.approx(f, abs=0.006), name


def test_every_preset_roundtrips_through_json():
    from simcapture.optics import LENSES

    for name in LENSES:
        lens = get_lens(name)
        again = lens_from_dict(json.loads(json.dumps(lens.to_dict())))
        assert again.kind == lens.kind and len(again.surfaces) == len(lens.surfaces)
        assert again.focal_length_mm == pytest.approx(lens.focal_length_mm, rel=1e-12)
        assert again.stop == lens.stop
        for a, b in zip(lens.surfaces, again.surfaces):
            r = np.linspace(0, a.semi_aperture_mm, 101)
            np.testing.assert_array_equal(a.geometry.eval(r)[0], b.geometry.eval(r)[0])


def test_relative_index_is_the_mesh_eta():
    """PMMA against the model's air (n = 1) at Sultanova's published lines: scalar in, float out; array in,
    array out; 1 for an ideal lens (no material)."""
    lens = get_lens("peng2019_3mm_folded")
    for lam, n in SULTANOVA_PMMA_N.items():
        eta = lens.relative_index(lam)
        assert isinstance(eta, float) and eta == pytest.approx(n, abs=1e-4)
    arr = lens.relative_index(np.array([450.0, 650.0]))
    assert arr.shape == (2,) and arr[0] > arr[1]  # normal dispersion
    assert get_lens("ideal").relative_index(550.0) == 1.0
