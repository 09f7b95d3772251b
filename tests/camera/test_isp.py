"""Minimal ISP: flat fields, white balance on the display white, colour matrix on the display primaries."""

import numpy as np
import pytest

from simcapture.camera import expected_raw, get_sensor, mosaic
from simcapture.camera.isp import (XYZ_TO_SRGB, IspConfig, apply_white_balance, demosaic, display_colour_matrix,
                                   display_white_balance, fit_colour_matrix, gray_world_white_balance, normalise_raw,
                                   process_raw, run_isp, srgb_encode)
from simcapture.display import display_spectra, get_lcd, spectral_radiance
from simcapture.spectral import get_bands

ETENDUE = 0.1  # film irradiance / scene radiance (sr); ≈ π/(4N²) at f/2.8


def _capture_flat(code, bands, lcd, cfg, shape=(16, 16)):
    img = np.broadcast_to(np.asarray(code, float), shape + (3,)).copy()
    return expected_raw(spectral_radiance(img, bands, lcd) * ETENDUE, bands, cfg)


@pytest.mark.parametrize("method", ["malvar2004", "menon2007", "bilinear"])
def test_flat_grey_raw_demosaics_to_flat_grey(method):
    raw = np.full((32, 48), 0.37)
    rgb = demosaic(raw, "RGGB", method)
    assert rgb.shape == (32, 48, 3)
    np.testing.assert_allclose(rgb, 0.37, atol=1e-12)


def test_flat_coloured_mosaic_is_recovered():
    rgb = np.zeros((32, 32, 3))
    rgb[...] = [0.2, 0.5, 0.8]
    out = demosaic(mosaic(rgb, "RGGB"), "RGGB", "malvar2004")
    np.testing.assert_allclose(out[4:-4, 4:-4], rgb[4:-4, 4:-4], atol=1e-12)


def test_normalise_raw():
    np.testing.assert_allclose(normalise_raw([512, 16383, 500], 512, 16383), [0, 1, -12 / 15871])
    assert normalise_raw([500], 512, 16383, clip=True)[0] == 0


@pytest.mark.parametrize("bands_name", ["visible_30nm", "rgb_3"])
def test_display_white_balance_makes_white_neutral(bands_name):
    b, lcd, cfg = get_bands(bands_name), get_lcd(), get_sensor()
    raw = _capture_flat((1, 1, 1), b, lcd, cfg)
    g = display_white_balance(b, lcd, cfg)
    assert g[1] == 1.0 and g[0] > 1 and g[2] > 1  # R and B respond less than G to the D65 white
    rgb = run_isp(raw, cfg, wb_gains=g)
    c = rgb[4:-4, 4:-4].reshape(-1, 3)
    np.testing.assert_allclose(c / c[:, 1:2], 1.0, atol=1e-5)
    # unbalanced it is not neutral (the test can fail)
    raw_rgb = run_isp(raw, cfg, wb_gains=np.ones(3))[8, 8]
    assert abs(raw_rgb[0] / raw_rgb[1] - 1) > 0.1


def test_gray_world():
    raw = mosaic(np.broadcast_to([0.2, 0.4, 0.1], (8, 8, 3)), "RGGB")
    np.testing.assert_allclose(gray_world_white_balance(raw, "RGGB"), [2.0, 1.0, 4.0])
    np.testing.assert_allclose(apply_white_balance(raw, [2.0, 1.0, 4.0], "RGGB"), 0.4)


def test_colour_matrix_maps_primaries_to_their_srgb():
    """Tolerance 5e-4 (float32 raw, IEC matrix rounding): over the display the 3x3 map is exact."""
    from simcapture.display.lcd import integrate_against_cmfs

    b, lcd, cfg = get_bands("visible_30nm"), get_lcd(), get_sensor()
    s = display_spectra(lcd)
    X = integrate_against_cmfs((s.wavelength_nm, s.primaries), (0, 1, 2))
    x0 = integrate_against_cmfs((s.wavelength_nm, s.black), (0, 1, 2))[0]
    Y_white = (X.sum(0) + x0)[1]
    for c, code in enumerate([(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)]):
        rgb, info = process_raw(_capture_flat(code, b, lcd, cfg), cfg, IspConfig(), bands=b, lcd=lcd)
        v = rgb[8, 8].astype(np.float64)
        if c == 3:
            # white stays neutral; the IEC matrix's 4-decimal coefficients map D65 to 1 only within 3e-4
            np.testing.assert_allclose(v / v[1], 1.0, atol=5e-4)
        else:
            expected = (X[c] + x0) @ XYZ_TO_SRGB.T / Y_white  # linear sRGB relative to the display white
            got = v / _white_level(b, lcd, cfg)
            np.testing.assert_allclose(got, expected, atol=5e-4)
    M = np.asarray(info["colour_matrix"])
    np.testing.assert_allclose(M.sum(axis=1), 1.0, atol=2e-3)  # D65 white -> equal sRGB


def _white_level(b, lcd, cfg):
    rgb, _ = process_raw(_capture_flat((1, 1, 1), b, lcd, cfg), cfg, IspConfig(), bands=b, lcd=lcd)
    return float(rgb[8, 8, 1])


def test_fit_colour_matrix_recovers_known_matrix():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    cam = rng.random((20, 3))
    np.testing.assert_allclose(fit_colour_matrix(cam, cam @ M.T), M, atol=1e-12)
    with pytest.raises(ValueError, match="rank"):
        fit_colour_matrix(np.ones((5, 3)), np.ones((5, 3)))


def test_srgb_encode_and_config_errors():
    np.testing.assert_allclose(srgb_encode([0.0, 0.214041140, 1.0, 2.0, -1.0, np.nan]), [0, 0.5, 1, 1, 0, 0], atol=1e-7)
    with pytest.raises(ValueError, match="malvar2004"):
        IspConfig(demosaic="ahd")
    with pytest.raises(ValueError, match="lcd="):
        process_raw(np.zeros((4, 4)), get_sensor())
