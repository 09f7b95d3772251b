"""Independent cross-check against optiland 0.6.3 (test-only oracle).

The two Table-1 lenses (unfolded; optiland has no deep-Fresnel surface) are rebuilt in optiland as
even aspheres with a constant index equal to our PMMA at the wavelength. Tolerances (stated):

* EFL, BFL, rear principal plane: 1e-9 mm (both are exact y-nu traces).
* Real rays: optiland's own launch rays (hexapolar, EPD 23.5 mm at the first surface) are traced by
  our tracer; image-plane positions agree to 1e-6 mm (optiland's Newton tolerance is 1e-10 on the
  sag step), RMS spot radii to 1e-6 relative, optiland's SpotDiagram RMS (about the centroid) to 1e-6.

(Fresnel transmittances are checked analytically in test_trace.py; optiland's unpolarised coating
path did not give a usable reference here.)
"""

import warnings

import numpy as np
import pytest

optiland = pytest.importorskip("optiland")

from simcapture.optics import get_lens  # noqa: E402
from simcapture.optics.oracle import to_optiland  # noqa: E402
from simcapture.optics.paraxial import paraxial  # noqa: E402
from simcapture.optics.trace import trace_rays  # noqa: E402

LAM = 587.56
# the 3 mm design at its largest unfolded aperture (semi 11.2 mm; the asphere meets the flat side at
# 11.23 mm) so that optiland's unclipped 20 deg rays stay inside our clear aperture; pupil 20 mm
_3MM = {"semi_aperture_mm": 11.2, "stop_diameter_mm": 20.0}
# the 10 mm design with 14 mm semi-apertures (23.5 mm pupil): its 20 deg beam is wider than 11.75 mm
_10MM = {"semi_aperture_mm": 14.0, "stop_diameter_mm": 23.5}
CASES = [("peng2019_3mm", _3MM), ("peng2019_10mm", _10MM), ("peng2019_10mm", {"orientation": "literal", **_10MM}),
         ("peng2019_3mm", {"orientation": "literal", **_3MM})]


def optiland_model(lens, lam_nm, image_gap_mm, fields_deg=(0.0, 20.0)):
    return to_optiland(lens, lam_nm, image_gap_mm, fields_deg=fields_deg)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@pytest.mark.parametrize("name, kw", CASES)
def test_efl_bfl_principal_plane(name, kw):
    lens = get_lens(name, **kw)
    p = paraxial(lens, LAM)
    gap = 40.0
    op = optiland_model(lens, LAM, gap)
    assert float(op.paraxial.f2()) == pytest.approx(p.efl_mm, abs=1e-9)
    assert float(op.paraxial.F2()) + gap == pytest.approx(p.bfl_mm, abs=1e-9)
    z_img = lens.last_vertex_z_mm + gap
    assert z_img + float(op.paraxial.P2()) == pytest.approx(p.rear_principal_z_mm, abs=1e-9)


@pytest.mark.parametrize("name, kw", CASES)
@pytest.mark.parametrize("field_norm", [0.0, 1.0])
def test_real_rays_and_rms_spot(name, kw, field_norm):
    lens = get_lens(name, **kw)
    p = paraxial(lens, LAM)
    gap = p.bfl_mm
    op = optiland_model(lens, LAM, gap)
    op.trace(Hx=0.0, Hy=field_norm, wavelength=LAM / 1000, num_rays=8, distribution="hexapolar")
    sg = op.surfaces
    o = np.column_stack([np.ravel(sg.x[0]), np.ravel(sg.y[0]), np.ravel(sg.z[0])])
    d = np.column_stack([np.ravel(sg.L[0]), np.ravel(sg.M[0]), np.ravel(sg.N[0])])
    ref = np.column_stack([np.ravel(sg.x[-1]), np.ravel(sg.y[-1])])
    tr = trace_rays(lens.with_stop(diameter_mm=1e3), o, d, LAM)  # optiland aims inside the EPD itself
    assert tr.alive.all()
    ours = tr.at_z(lens.last_vertex_z_mm + gap)
    np.testing.assert_allclose(ours, ref, atol=1e-6)

    def rms(pt):
        return np.sqrt(np.mean(np.sum((pt - pt.mean(axis=0)) ** 2, axis=1)))

    assert rms(ours) == pytest.approx(rms(ref), rel=1e-6, abs=1e-12)
    from optiland.analysis import SpotDiagram

    sd = SpotDiagram(op, num_rings=8, reference="centroid")
    idx = 0 if field_norm == 0 else 1
    assert float(sd.rms_spot_radius()[idx][0]) == pytest.approx(rms(ours), rel=1e-6, abs=1e-12)
