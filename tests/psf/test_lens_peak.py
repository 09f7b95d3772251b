"""Paper claim (supplement sec. 1): the dual-surface 10 mm lens "A" has a higher PSF peak intensity
than the single-surface 3 mm lens "B".

Configuration (the default, ``benchmarks/lens_calibration.py``): Table 1 read literally, both
folded (zone depth 0.2 mm, 2 deg draft, 16 um fillets), 23.5 mm stop at the first vertex, each lens'
film at the prototype's scale (PSF-peak focal length 7294 px at 5.97 um), object at 1.2 m. Peak:
:func:`simcapture.optics.peak.psf_peak`, energy in 5x5 native pixels around it; geometric PSFs.

Measured (60k random pupil rays per wavelength, seed 3), energy in 5x5 px, %:

==================  ======  ======  ======  ======
field (deg)          0       10      20      25
==================  ======  ======  ======  ======
A, 550 nm            3.68    2.73    1.83    1.14
B, 550 nm            3.13    1.38    1.35    0.56
A, F+d+C             3.03    2.19    0.82    0.87
B, F+d+C             2.98    1.47    0.50    0.39
==================  ======  ======  ======  ======

So the paper's statement holds at every field at one wavelength, and off axis for the
polychromatic peak; on axis, polychromatic, the two are equal within 2 %. (In the turned-around
reading an earlier version found it only for the 1-px polychromatic energy on axis.) Wave-optics
PSFs are not used here (issue "Wave-optics PSFs").
"""

import numpy as np
import pytest

from simcapture.optics import get_lens
from simcapture.optics.calibration import PROTOTYPE
from simcapture.optics.peak import psf_peak, scale_focus

FIELDS = (0.0, 10.0, 20.0, 25.0)
FDC_NM = (486.13, 587.56, 656.27)


@pytest.fixture(scope="module")
def films():
    out = {}
    for key in ("A", "B"):
        lens = get_lens("peng2019_10mm_folded" if key == "A" else "peng2019_3mm_folded")
        out[key] = lens, scale_focus(lens, PROTOTYPE.mean_f_mm, wavelength_nm=550.0, n_pupil=100_000).sensor_z_mm
    return out


def energies(lens, z, lams):
    return np.array([psf_peak(lens, f, z, wavelengths_nm=lams, n_pupil=60_000, seed=3).energy for f in FIELDS])


def test_dual_surface_lens_has_the_higher_peak_at_every_field(films):
    a, b = energies(*films["A"], (550.0,)), energies(*films["B"], (550.0,))
    assert np.all(a > 1.1 * b), (a, b)
    assert 0.03 < a[0] < 0.045 and 0.025 < b[0] < 0.04


def test_polychromatic_peak_higher_off_axis_equal_on_axis(films):
    a, b = energies(*films["A"], FDC_NM), energies(*films["B"], FDC_NM)
    assert np.all(a[1:] > 1.3 * b[1:]), (a, b)
    assert a[0] / b[0] == pytest.approx(1.0, abs=0.1), (a, b)
    # A's film sits farther back (its principal planes lie behind the 10 mm plate's front)
    assert films["A"][1] - films["B"][1] == pytest.approx(6.5, abs=0.3)
