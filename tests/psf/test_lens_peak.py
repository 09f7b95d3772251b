"""Paper claim (supplement sec. 1): the dual-surface 10 mm lens "A" has a higher PSF peak intensity
than the single-surface 3 mm lens "B".

What our numbers say (folded presets, asphere toward the scene, stop 23.5 mm at the first vertex,
1.2 m object, 5.97 um pixels, numpy exact tracer, geometric PSF, energy within 1 and 3 pixels of the
on-axis PSF's centroid -- the axis, by symmetry; each lens at its own peak-energy focus):

======================  ==================  ==================
                         A (10 mm) 1 / 3 px  B (3 mm)  1 / 3 px
======================  ==================  ==================
F, d, C (polychromatic)  0.076 / 0.168       0.063 / 0.179
d line 587.56 nm         0.128 / 0.241       0.133 / 0.253
======================  ==================  ==================

(seeds 0, 3, 5 agree to +-0.001.) So the paper's statement holds for the polychromatic **peak** (1 px:
A is 21 % higher, the second asphere reduces the focal shift across the band); within 3 px, and for a
single line, B is equal or up to 7 % higher. The pinned second test records that disagreement.
Likely reasons: the paper's Zemax "peak intensity" is a diffraction (Huygens) PSF at its design
wavelengths and stop (not published), ours is geometric with our chosen, unpublished fold
parameters (zone depth 0.2 mm, 2 deg draft, 16 um fillets) and stop.
"""

import numpy as np

from simcapture.optics import get_lens
from simcapture.optics.focus import best_focus
from simcapture.psf.maps import compute_psf_map

D = 1200.0
PITCH_UM = 5.97
FDC_NM = (486.13, 587.56, 656.27)


def peak_energy(name, wavelengths):
    lens = get_lens(name)
    z = best_focus(lens, D, criterion="peak", wavelengths_nm=wavelengths).sensor_z_mm
    m = compute_psf_map(lens, sensor_z_mm=z, object_distance_mm=D, field_heights_mm=[1.0],
                        wavelengths_nm=list(wavelengths), rays_per_psf=32768, seed=3)
    return np.mean([m.encircled_energy(b, 0, [1.0, 3.0], pixel_pitch_um=PITCH_UM) for b in range(len(wavelengths))],
                   axis=0)


def test_dual_surface_lens_has_the_higher_polychromatic_peak():
    a = peak_energy("peng2019_10mm_folded", FDC_NM)
    b = peak_energy("peng2019_3mm_folded", FDC_NM)
    assert a[0] > 1.1 * b[0], (a, b)               # the paper's claim, for the 1-px peak
    assert 0.06 < a[0] < 0.09 and 0.05 < b[0] < 0.075
    # pinned disagreement: within 3 px the single-surface lens holds slightly more
    assert 1.0 < b[1] / a[1] < 1.15, (a, b)


def test_monochromatic_d_line_peaks_pinned():
    a = peak_energy("peng2019_10mm_folded", (587.56,))
    b = peak_energy("peng2019_3mm_folded", (587.56,))
    # one line: B is as high as A or slightly higher, at 1 and at 3 px (not what the paper reports)
    assert 1.0 < b[0] / a[0] < 1.1 and 1.0 < b[1] / a[1] < 1.1, (a, b)
    assert 0.11 < a[0] < 0.15 and 0.11 < b[0] < 0.15
