"""EMVA-1288 sensor model: photon count, photon transfer, black level, clipping, fixed pattern, determinism."""

import numpy as np
import pytest

from simcapture.camera import (NoiseSwitches, SensorConfig, band_electrons, compute_raw, compute_raw_from_electrons,
                               expected_electrons, expected_raw, get_sensor, photons_per_pixel, sensor_band_qe)
from simcapture.spectral import Bands, get_bands

H_PLANCK = 6.62607015e-34
C_LIGHT = 299792458.0


def test_photons_by_hand():
    # 1e-3 W/m²/nm over 545-565 nm on a 5.97-µm pixel for 1/30 s:
    # energy = 1e-3 * 20 nm * (5.97e-6 m)² / 30 = 2.376e-14 J; photon at 555 nm = hc/555e-9 = 3.579e-19 J.
    b = Bands.from_range(545, 565, count=1)
    n = photons_per_pixel(np.full((1, 2, 3), 1e-3), b, 5.97, 1 / 30)
    energy_J = 1e-3 * 20 * (5.97e-6) ** 2 / 30
    assert n.shape == (1, 2, 3)
    np.testing.assert_allclose(n, energy_J / (H_PLANCK * C_LIGHT / 555e-9), rtol=1e-12)
    assert n[0, 0, 0] == pytest.approx(66_386, rel=1e-4)  # the number itself, worked out on paper


def test_electrons_use_cfa_qe_and_band_accumulation():
    cfg = get_sensor()
    b = get_bands("visible_30nm")
    rng = np.random.default_rng(0)
    E = rng.random((len(b), 4, 6)) * 1e-3
    e = expected_electrons(E, b, cfg)
    q = sensor_band_qe(b, cfg)
    n = photons_per_pixel(E, b, cfg.pixel_pitch_um, cfg.exposure_s)
    # RGGB: [0,0] red, [0,1] and [1,0] green, [1,1] blue
    assert e[0, 0] == pytest.approx((n[:, 0, 0] * q[:, 0]).sum(), rel=1e-12)
    assert e[0, 1] == pytest.approx((n[:, 0, 1] * q[:, 1]).sum(), rel=1e-12)
    assert e[1, 0] == pytest.approx((n[:, 1, 0] * q[:, 1]).sum(), rel=1e-12)
    assert e[1, 1] == pytest.approx((n[:, 1, 1] * q[:, 2]).sum(), rel=1e-12)
    acc = sum(band_electrons(E[i], b.center_nm[i], b.width_nm[i], q[i], cfg) for i in range(len(b)))
    np.testing.assert_allclose(acc, e, rtol=1e-12)
    # a crop starting at an odd column sees GRBG
    e_odd = expected_electrons(E, b, cfg, origin_px=(0, 1))
    assert e_odd[0, 0] == pytest.approx((n[:, 0, 0] * q[:, 1]).sum(), rel=1e-12)


def test_iso_gain_and_read_noise_model():
    cfg = get_sensor()
    assert cfg.iso == 50 and cfg.exposure_s == pytest.approx(1 / 30)
    assert cfg.conversion_gain_dn_per_e == cfg.replace(iso=100).conversion_gain_dn_per_e  # extended ISO 50
    assert cfg.replace(extended_iso_uses_base_gain=False).conversion_gain_dn_per_e == pytest.approx(0.155)
    assert cfg.replace(iso=400).conversion_gain_dn_per_e == pytest.approx(4 * 0.31)
    assert 3 < cfg.read_noise_e < 8  # "a few e-" at base ISO
    assert cfg.replace(iso=3200).read_noise_e < cfg.read_noise_e


def test_saturation_exposure_matches_iso_12232():
    """At ISO 100, H = 78/100 lux·s of D65 light should just fill the green channel (±1/3 EV)."""
    import colour

    from simcapture.display import luminance_cd_m2
    from simcapture.spectral import band_average

    cfg = get_sensor(iso=100)
    d65 = colour.SDS_ILLUMINANTS["D65"]
    wl, s = np.asarray(d65.wavelengths), np.asarray(d65.values)
    lux_per_unit = luminance_cd_m2((wl, s))  # 683 ∫ S V dλ: illuminance of irradiance S(λ) W/m²/nm
    Ev_lux = 0.78 / cfg.exposure_s
    b = get_bands("380:780:80")
    E = band_average((wl, s * Ev_lux / lux_per_unit), b)[:, 0]
    e = expected_electrons(np.broadcast_to(E[:, None, None], (len(b), 2, 2)), b, cfg)
    assert abs(np.log2(e[0, 1] / cfg.adc_saturation_e)) < 1 / 3


def _flat(level_e, shape=(64, 64)):
    return np.full(shape, float(level_e))


def test_photon_transfer_curve():
    """Temporal variance vs mean (EMVA 1288 two-frame method): slope 1 in log-log, var/mean = K in DN."""
    cfg = get_sensor()
    K = cfg.conversion_gain_dn_per_e
    rng = np.random.default_rng(42)
    levels = np.geomspace(200, 30_000, 8)
    means, variances = [], []
    for mu in levels:
        a = compute_raw_from_electrons(_flat(mu, (256, 256)), cfg, rng).raw_dn.astype(np.float64)
        b = compute_raw_from_electrons(_flat(mu, (256, 256)), cfg, rng).raw_dn.astype(np.float64)
        means.append(0.5 * (a.mean() + b.mean()) - cfg.black_level_dn)
        variances.append(np.var(a - b) / 2)  # the difference cancels PRNU/DSNU
    means, variances = np.array(means), np.array(variances)
    dark_var = (K * cfg.read_noise_e) ** 2 + 1 / 12
    shot_var = variances - dark_var
    slope = np.polyfit(np.log(means), np.log(shot_var), 1)[0]
    assert slope == pytest.approx(1.0, abs=0.02)
    K_fit = np.polyfit(means, variances, 1)[0]
    assert K_fit == pytest.approx(K, rel=0.02)


def test_zero_light_black_level_and_read_noise():
    cfg = get_sensor()
    K = cfg.conversion_gain_dn_per_e
    rng = np.random.default_rng(5)
    dark = np.zeros((len(get_bands()), 256, 256))
    a = compute_raw(dark, get_bands(), cfg, rng).raw_dn.astype(np.float64)
    b = compute_raw(dark, get_bands(), cfg, rng).raw_dn.astype(np.float64)
    mean_dark_e = cfg.dark_current_e_per_s * cfg.exposure_s
    assert a.mean() == pytest.approx(cfg.black_level_dn + K * mean_dark_e, abs=0.05)
    temporal_std = np.std(a - b) / np.sqrt(2)
    expected = np.sqrt(K**2 * (cfg.read_noise_e**2 + mean_dark_e) + 1 / 12)
    assert temporal_std == pytest.approx(expected, rel=0.03)
    # noise-free: exactly the black level
    z = expected_raw(dark, get_bands(), cfg.replace(dark_current_e_per_s=0.0))
    assert np.all(z == cfg.black_level_dn)


def test_saturation_clips_at_white_and_full_well():
    cfg = get_sensor()
    out = compute_raw_from_electrons(_flat(1e6), cfg, np.random.default_rng(0))
    assert np.all(out.raw_dn == 16383) and out.saturated_fraction == 1.0
    assert np.all(out.electrons == cfg.full_well_e)
    # a high ISO makes the well the limit only if the well is smaller than the ADC range: use a small well
    small = cfg.replace(full_well_e=20_000.0)
    raw = compute_raw_from_electrons(_flat(50_000), small, None, NoiseSwitches.none()).raw_dn
    np.testing.assert_allclose(raw, 512 + 0.31 * 20_000, rtol=1e-6)
    # the ADC never exceeds its white level, never goes below 0
    hi = compute_raw_from_electrons(_flat(1e5), cfg.replace(iso=800), np.random.default_rng(1)).raw_dn
    assert hi.max() == 16383


def test_noise_free_expected_path_is_linear():
    cfg = get_sensor()
    e = np.linspace(0, 40_000, 100).reshape(10, 10)
    raw = compute_raw_from_electrons(e, cfg, None, NoiseSwitches.none()).raw_dn
    mean_dark = cfg.dark_current_e_per_s * cfg.exposure_s
    np.testing.assert_allclose(raw, 512 + 0.31 * (e + mean_dark), rtol=1e-6)


def test_mean_of_noisy_raw_equals_expected():
    cfg = get_sensor()
    e = _flat(5_000, (256, 256))
    noisy = compute_raw_from_electrons(e, cfg, np.random.default_rng(9)).raw_dn
    ideal = compute_raw_from_electrons(e, cfg, None, NoiseSwitches.none()).raw_dn
    stderr = noisy.std() / np.sqrt(noisy.size)  # ~0.09 DN
    assert noisy.mean() == pytest.approx(ideal.mean(), abs=4 * stderr)


def test_determinism_and_fixed_pattern():
    cfg = get_sensor()
    e = _flat(2_000, (32, 48))
    a = compute_raw_from_electrons(e, cfg, np.random.default_rng(123)).raw_dn
    b = compute_raw_from_electrons(e, cfg, np.random.default_rng(123)).raw_dn
    c = compute_raw_from_electrons(e, cfg, np.random.default_rng(124)).raw_dn
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # PRNU only (no temporal noise): the same pattern for every capture seed, another for another sensor
    sw = NoiseSwitches.only("prnu")
    p1 = compute_raw_from_electrons(e, cfg, None, sw).raw_dn
    p2 = compute_raw_from_electrons(e, cfg, None, sw).raw_dn
    p3 = compute_raw_from_electrons(e, cfg.replace(fixed_pattern_seed=1), None, sw).raw_dn
    np.testing.assert_array_equal(p1, p2)
    assert not np.array_equal(p1, p3)


def test_prnu_and_dsnu_statistics():
    cfg = get_sensor()
    e = _flat(10_000, (256, 256))
    charge = compute_raw_from_electrons(e, cfg, None, NoiseSwitches.only("prnu")).electrons
    assert np.std(charge) / np.mean(charge) == pytest.approx(cfg.prnu_fraction, rel=0.05)
    assert np.mean(charge) == pytest.approx(10_000, rel=1e-3)
    raw = compute_raw_from_electrons(np.zeros((256, 256)), cfg.replace(dark_current_e_per_s=0.0), None,
                                     NoiseSwitches.only("dsnu")).raw_dn
    dsnu_e = np.std(raw.astype(np.float64)) / cfg.conversion_gain_dn_per_e
    assert dsnu_e == pytest.approx(cfg.dsnu_e, rel=0.05)


def test_switches_are_booleans_and_skip_work():
    with pytest.raises(ValueError, match="True or False"):
        NoiseSwitches(shot=1)
    with pytest.raises(ValueError, match="unknown source"):
        NoiseSwitches.only("thermal")
    # without temporal noise no generator is needed; with it, a Generator is required
    compute_raw_from_electrons(_flat(10), get_sensor(), None, NoiseSwitches.only("prnu", "dsnu", "quantisation"))
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        compute_raw_from_electrons(_flat(10), get_sensor(), 42)
    # quantisation off leaves fractional DN
    raw = compute_raw_from_electrons(_flat(1000.5), get_sensor(), None, NoiseSwitches.none()).raw_dn
    assert not np.allclose(raw, np.round(raw))


def test_bad_inputs():
    b = get_bands()
    cfg = get_sensor()
    with pytest.raises(ValueError, match=r"\(B, H, W\) with B = 10"):
        compute_raw(np.zeros((3, 4, 4)), b, cfg, np.random.default_rng(0))
    with pytest.raises(ValueError, match=">= 0"):
        compute_raw(-np.ones((10, 4, 4)), b, cfg, np.random.default_rng(0))
    with pytest.raises(ValueError, match="NaN"):
        compute_raw(np.full((10, 4, 4), np.nan), b, cfg, np.random.default_rng(0))
    with pytest.raises(ValueError, match="exposure_s"):
        SensorConfig(exposure_s=0)
    with pytest.raises(ValueError, match="black_level_dn"):
        SensorConfig(black_level_dn=20000)
    with pytest.raises(ValueError, match="Bayer"):
        SensorConfig(cfa_pattern="RGBW")
    with pytest.raises(ValueError, match="valid fields"):
        get_sensor(isso=100)


def test_mean_and_variance_follow_photon_count():
    """From irradiance: mean DN − black = K·η·N_p and temporal variance = K²·η·N_p + dark variance."""
    cfg = get_sensor()
    K = cfg.conversion_gain_dn_per_e
    b = Bands.from_range(540, 560, count=1)
    eta_g = sensor_band_qe(b, cfg)[0, 1]
    rng = np.random.default_rng(11)
    for E in (2e-5, 2e-4, 1.5e-3):
        Np = photons_per_pixel(np.full((1, 1, 1), E), b, cfg.pixel_pitch_um, cfg.exposure_s)[0, 0, 0]
        cube = np.full((1, 256, 256), E)
        a = compute_raw(cube, b, cfg, rng).raw_dn.astype(np.float64)[0::2, 1::2]  # green pixels of RGGB
        c = compute_raw(cube, b, cfg, rng).raw_dn.astype(np.float64)[0::2, 1::2]
        mean = 0.5 * (a.mean() + c.mean()) - cfg.black_level_dn
        var = np.var(a - c) / 2
        mu_e = eta_g * Np + cfg.dark_current_e_per_s * cfg.exposure_s
        assert mean == pytest.approx(K * mu_e, rel=5e-3)
        assert var == pytest.approx(K**2 * (mu_e + cfg.read_noise_e**2) + 1 / 12, rel=0.04)


def test_camera_package_imports_no_mitsuba():
    """The numpy stages must stay importable without Mitsuba (the filmplane plugin is imported explicitly)."""
    import subprocess
    import sys

    code = ("import sys, simcapture.camera, simcapture.camera.isp, simcapture.display, simcapture.spectral; "
            "bad = [m for m in ('mitsuba', 'drjit') if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_sensor_config_dict_roundtrip():
    import json

    cfg = get_sensor(iso=800, exposure_s=0.01)
    assert SensorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="unknown field"):
        SensorConfig.from_dict({"gain": 1})
