"""Camera spectral sensitivities: absolute QE, band QE, display-weighted band QE exactness."""

import numpy as np
import pytest

from simcapture.camera import band_qe, get_camera_sensitivity
from simcapture.spectral import PLANCK_H_J_S, SPEED_OF_LIGHT_M_S, Bands, get_bands


def test_peak_qe_and_shape():
    s = get_camera_sensitivity("nikon_d5100", peak_qe=0.5)
    assert s.qe.shape == (s.wavelength_nm.size, 3)
    assert s.qe.max() == pytest.approx(0.5)
    assert np.all(s.qe >= 0)
    peaks = s.wavelength_nm[s.qe.argmax(axis=0)]
    assert 560 < peaks[0] < 640 and 500 < peaks[1] < 560 and 430 < peaks[2] < 490  # R, G, B order
    with pytest.raises(ValueError, match="peak_qe"):
        get_camera_sensitivity(peak_qe=1.5)
    with pytest.raises(ValueError, match="nikon_d5100"):
        get_camera_sensitivity("sony_ilce7m2")


def test_band_qe_is_band_average():
    s = get_camera_sensitivity()
    b = Bands.from_range(400, 700, count=300)  # 1-nm bands: the average is the curve at the centre
    q = band_qe(b)
    ref = np.stack([np.interp(b.center_nm, s.wavelength_nm, s.qe[:, k]) for k in range(3)], axis=1)
    np.testing.assert_allclose(q, ref, atol=2e-3)


def test_weighted_band_qe_exact_for_that_spectrum():
    """photons(band-averaged E) x QE_eff == ∫ E S λ/(hc) dλ for E with the weighting's shape."""
    from simcapture.display import display_spectra, get_lcd

    sp = display_spectra(get_lcd())
    wl, white = sp.wavelength_nm, sp.white
    s = get_camera_sensitivity()
    b = get_bands("visible_30nm")
    fine = np.arange(400.0, 700.0001, 0.05)
    E = np.interp(fine, wl, white)
    S = np.stack([np.interp(fine, s.wavelength_nm, s.qe[:, k]) for k in range(3)], axis=1)
    exact = np.trapezoid(E[:, None] * S * (fine[:, None] * 1e-9) / (PLANCK_H_J_S * SPEED_OF_LIGHT_M_S), fine, axis=0)
    from simcapture.spectral import band_average

    Ebar = band_average((wl, white), b)[:, 0]
    photons = Ebar * b.width_nm * b.center_nm * 1e-9 / (PLANCK_H_J_S * SPEED_OF_LIGHT_M_S)
    q_w = band_qe(b, weighting=(wl, white))
    np.testing.assert_allclose((photons[:, None] * q_w).sum(0), exact, rtol=2e-4)
    # the plain average is off by more for the spiky LCD spectrum (why the weighting exists)
    q_plain = band_qe(b)
    err_plain = np.abs((photons[:, None] * q_plain).sum(0) / exact - 1).max()
    assert err_plain > 5e-3


def test_user_csv(tmp_path):
    p = tmp_path / "cam.csv"
    p.write_text("wavelength_nm,r,g,b\n400,0,0,2\n550,0,4,0\n650,2,0,0\n")
    s = get_camera_sensitivity(str(p), peak_qe=0.4)
    assert s.qe.max() == pytest.approx(0.4)
    np.testing.assert_allclose(s.qe[:, 2], [0.2, 0, 0])  # relative channel heights of the file kept


@pytest.mark.parametrize("bands_name, max_weighted, min_plain", [("visible_30nm", 0.012, 0.03),
                                                                 ("visible_10nm", 0.002, 0.003)])
def test_band_model_error_per_primary(bands_name, max_weighted, min_plain):
    """Camera signal of each LCD primary in the band model vs the continuous integral.

    Display-white-weighted band QE: exact for the white, within ~1 % (30 nm) / 0.1 % (10 nm) of the white's
    channel signal for pure primaries. The plain band average errs several times more.
    """
    from simcapture.camera import display_band_qe, get_sensor, sensor_band_qe
    from simcapture.display import display_spectra, get_lcd
    from simcapture.spectral import band_model_error

    lcd, cfg, b = get_lcd(), get_sensor(), get_bands(bands_name)
    s = display_spectra(lcd)
    cam = get_camera_sensitivity()
    err_w = band_model_error((s.wavelength_nm, s.primaries), cam.table, b, display_band_qe(b, lcd, cfg))
    err_p = band_model_error((s.wavelength_nm, s.primaries), cam.table, b, sensor_band_qe(b, cfg))
    assert np.abs(err_w).max() < max_weighted
    np.testing.assert_allclose(err_w.sum(axis=0), 0.0, atol=1e-9)  # the white itself is exact
    assert np.abs(err_p).max() > min_plain
