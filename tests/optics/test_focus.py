import numpy as np
import pytest

from simcapture.optics import get_lens
from simcapture.optics.focus import best_focus, pupil_disk
from simcapture.optics.paraxial import paraxial, paraxial_image

D_LINE = (587.56,)


@pytest.mark.parametrize("name", ["peng2019_3mm", "peng2019_3mm_folded", "peng2019_10mm", "peng2019_10mm_folded"])
def test_table1_best_focus_near_44mm(name):
    # object at infinity, d line, on-axis peak criterion: the film sits about one focal length behind
    # the rear principal plane (the paper's calibration: 7294 px x 5.97 um = 43.5 mm), and inside the
    # paraxial focus: the literal reading's spherical aberration is under-corrected (marginal rays
    # focus short), which pulls the peak forward. Measured f_eff 42.86-43.6 mm.
    lens = get_lens(name)
    r = best_focus(lens, np.inf, wavelengths_nm=D_LINE, n_pupil=2000)
    f_eff = r.sensor_z_mm - paraxial(lens).rear_principal_z_mm
    assert 42.6 < f_eff < 44.0, f_eff
    assert r.sensor_z_mm < paraxial(lens).rear_focal_z_mm
    assert r.criterion == "peak" and r.radius_um == pytest.approx(2 * 5.97)


def test_rms_focus_dragged_inside_by_the_tail():
    # DESIGN.md: an RMS focus over the field is pulled millimetres inside the peak focus
    lens = get_lens("peng2019_10mm")
    peak = best_focus(lens, 1200.0, n_pupil=1500)
    rms = best_focus(lens, 1200.0, criterion="rms", fields_deg=(0, 10, 20, 26.5), n_pupil=1500)
    assert rms.criterion == "rms" and rms.fields_deg == (0.0, 10.0, 20.0, 26.5)
    assert rms.sensor_z_mm < peak.sensor_z_mm - 3.0


def test_scene_asphere_orientation_is_sharp_in_the_central_zone():
    # central f/5.4 zone (8 mm), on axis: turned around the lens is sharp, literally it is not
    for key in ("peng2019_3mm", "peng2019_10mm"):
        a = best_focus(get_lens(key, stop_diameter_mm=8.0, orientation="scene_asphere"), np.inf, criterion="rms",
                       wavelengths_nm=D_LINE)
        b = best_focus(get_lens(key, stop_diameter_mm=8.0, orientation="literal"), np.inf, criterion="rms",
                       wavelengths_nm=D_LINE)
        assert a.rms_spot_um[0.0] < 3.0 and b.rms_spot_um[0.0] > 10.0


def test_ideal_lens_focus_is_gaussian():
    lens = get_lens("ideal", focal_length_mm=50.0)
    r = best_focus(lens, 1200.0, criterion="rms", fields_deg=(0.0, 20.0))
    assert r.sensor_z_mm == pytest.approx(1 / (1 / 50 - 1 / 1200), rel=1e-12)
    assert max(r.rms_spot_um.values()) < 1e-6
    # at infinity the search must land on f as well
    r = best_focus(lens, np.inf, criterion="rms")
    assert r.sensor_z_mm == pytest.approx(50.0, abs=2e-4)


def test_asphere_singlet_is_corrected_on_axis():
    lens = get_lens("asphere_singlet")
    r = best_focus(lens, np.inf, criterion="rms", wavelengths_nm=D_LINE)
    assert r.rms_spot_um[0.0] < 0.1
    assert r.sensor_z_mm == pytest.approx(paraxial(lens).rear_focal_z_mm, abs=0.01)
    assert lens.focal_length_mm == pytest.approx(44.0, abs=0.01)


def test_pinhole_has_no_focus():
    r = best_focus(get_lens("pinhole", focal_length_mm=40.0), 1200.0)
    assert r.sensor_z_mm == 40.0 and r.criterion == "none"


def test_bad_arguments():
    lens = get_lens("peng2019_10mm")
    with pytest.raises(ValueError, match="criterion"):
        best_focus(lens, criterion="strehl")
    with pytest.raises(ValueError, match="field_weights"):
        best_focus(lens, fields_deg=(0, 10), field_weights=(1,))


def test_pupil_disk_is_area_uniform():
    p = pupil_disk(20000)
    r = np.hypot(*p.T)
    assert r.max() <= 1.0
    # fraction inside radius 0.5 is the area fraction 0.25
    assert np.mean(r < 0.5) == pytest.approx(0.25, abs=1e-3)


def test_paraxial_image_of_ideal():
    z, m = paraxial_image(get_lens("ideal", focal_length_mm=44.0), 1200.0)
    assert m == pytest.approx(-z / 1200.0)
