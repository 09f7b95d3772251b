"""Wavelength bands, exact band averages and band skipping (simcapture.spectral)."""

import numpy as np
import pytest

from simcapture.spectral import (DEFAULT_BANDS, PLANCK_H_J_S, SPEED_OF_LIGHT_M_S, Bands, band_average, band_weights,
                                 get_bands, load_spectra_csv, select_bands)


class TestBands:
    def test_from_count(self):
        b = Bands.from_range(400, 700, count=10)
        assert len(b) == 10
        np.testing.assert_allclose(b.center_nm, np.arange(415, 700, 30))
        np.testing.assert_allclose(b.width_nm, 30.0)
        assert b.edges_nm.shape == (10, 2)

    def test_from_step_equals_count(self):
        assert Bands.from_range(400, 700, step_nm=10) == Bands.from_range(400, 700, count=30)

    def test_default_is_visible_400_700(self):
        assert DEFAULT_BANDS.edges_nm[0, 0] == 400 and DEFAULT_BANDS.edges_nm[-1, 1] == 700

    @pytest.mark.parametrize("kwargs, match", [
        (dict(start_nm=700, stop_nm=400, count=3), "stop_nm"),
        (dict(start_nm=400, stop_nm=700), "exactly one"),
        (dict(start_nm=400, stop_nm=700, count=3, step_nm=100), "exactly one"),
        (dict(start_nm=400, stop_nm=700, step_nm=70), "whole number"),
        (dict(start_nm=400, stop_nm=700, count=0), "positive integer"),
        (dict(start_nm=400, stop_nm=700, step_nm=-5), "> 0"),
        (dict(start_nm=100, stop_nm=700, count=3), r"\[200.0, 2000.0\]"),
    ])
    def test_bad_ranges(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            Bands.from_range(**kwargs)

    def test_overlap_and_nan_rejected(self):
        with pytest.raises(ValueError, match="overlaps"):
            Bands(np.array([[400, 500], [450, 550]]))
        with pytest.raises(ValueError, match="finite"):
            Bands(np.array([[400, np.nan]]))
        with pytest.raises(ValueError, match="upper edge"):
            Bands(np.array([[500, 400]]))

    def test_arrays_are_read_only(self):
        b = Bands.from_range(400, 700, count=10)
        with pytest.raises(ValueError):
            b.center_nm[0] = 1.0
        with pytest.raises(ValueError):
            b.edges_nm[0, 0] = 1.0

    def test_subset_and_roundtrip(self):
        b = Bands.from_range(400, 700, count=10).subset([0, 5, 9])
        np.testing.assert_allclose(b.center_nm, [415, 565, 685])
        assert Bands.from_dict(b.to_dict()) == b
        with pytest.raises(ValueError, match=r"\[0, 9\]"):
            Bands.from_range(400, 700, count=10).subset([10])

    def test_get_bands(self):
        assert len(get_bands("visible_10nm")) == 30
        assert get_bands("450:650:4") == Bands.from_range(450, 650, count=4)
        with pytest.raises(ValueError, match="visible_30nm"):
            get_bands("nope")


class TestBandAverage:
    def test_linear_spectrum_exact(self):
        # f(λ) = 2 + 0.01 λ is piecewise linear everywhere: its band average is f(centre), exactly.
        wl = np.arange(380.0, 781.0, 5.0)
        b = Bands.from_range(401.3, 698.7, count=7)
        avg = band_average((wl, 2 + 0.01 * wl), b)[:, 0]
        np.testing.assert_allclose(avg, 2 + 0.01 * b.center_nm, rtol=1e-13)

    def test_triangle_known_integral_and_zero_outside(self):
        # Triangle of height 1 on [500, 600], peak at 550: integral 50 nm.
        wl = np.array([500.0, 550.0, 600.0])
        tri = np.array([0.0, 1.0, 0.0])
        b = Bands.from_range(400, 700, count=3)  # 400-500 (zero), 500-600 (all), 600-700 (zero)
        avg = band_average((wl, tri), b)[:, 0]
        np.testing.assert_allclose(avg, [0.0, 50.0 / 100.0, 0.0], atol=1e-15)
        # half of the triangle in a band that cuts at its peak: 25 nm
        np.testing.assert_allclose(band_average((wl, tri), Bands.from_range(450, 550, count=1))[0, 0] * 100, 25.0)

    def test_energy_preserved(self):
        import colour

        m = colour.MSDS_DISPLAY_PRIMARIES["Apple Studio Display"]
        wl, val = np.asarray(m.wavelengths), np.asarray(m.values)
        b = Bands.from_range(380, 780, count=13)
        total = (band_average((wl, val), b) * b.width_nm[:, None]).sum(axis=0)
        np.testing.assert_allclose(total, np.trapezoid(val, wl, axis=0), rtol=1e-12)

    def test_bad_spectrum(self):
        with pytest.raises(ValueError, match="increasing"):
            band_average((np.array([500.0, 400.0]), np.array([1.0, 1.0])), DEFAULT_BANDS)
        with pytest.raises(ValueError, match="NaN"):
            band_average((np.array([400.0, 500.0]), np.array([1.0, np.nan])), DEFAULT_BANDS)


class TestBandWeightsAndSelection:
    def test_photon_weight_by_hand(self):
        # Flat emission 1 W/sr/m²/nm and flat QE 0.5 over 500-520 nm:
        # W = 0.5 ∫ λ/(hc) dλ = 0.5 (520² − 500²)/2 · 1e-9 / (hc).
        wl = np.array([300.0, 900.0])
        b = Bands.from_range(500, 520, count=1)
        W = band_weights((wl, np.ones(2)), (wl, np.full(2, 0.5)), b)
        expected = 0.5 * (520**2 - 500**2) / 2 * 1e-9 / (PLANCK_H_J_S * SPEED_OF_LIGHT_M_S)
        np.testing.assert_allclose(W[0, 0, 0], expected, rtol=1e-12)

    def test_reasons_and_threshold(self):
        b = Bands.from_range(400, 700, count=6)  # 400-450-500-550-600-650-700
        wl = np.array([400.0, 474.999, 475.0, 625.0, 625.001, 700.0])
        emission = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])  # emits 475-625 only
        wl_s = np.array([400.0, 449.999, 450.0, 700.0])
        qe = np.array([0.0, 0.0, 1.0, 1.0])  # blind below 450 nm
        sel = select_bands((wl, emission), (wl_s, qe), b, threshold=1e-3)
        skipped = {s.index: s.reason for s in sel.skipped}
        assert set(skipped) == {0, 5}
        assert "emits nothing" in skipped[5]
        assert "emits nothing" in skipped[0] or "zero sensitivity" in skipped[0]
        np.testing.assert_array_equal(sel.kept_indices, [1, 2, 3, 4])
        # the partly lit edge bands carry half the weight of a full band: kept at 1e-3, dropped at 0.6
        sel2 = select_bands((wl, emission), (wl_s, qe), b, threshold=0.6)
        assert {s.index for s in sel2.skipped} == {0, 1, 4, 5}
        assert all("below threshold 0.6" in s.reason for s in sel2.skipped if s.index in (1, 4))

    def test_real_display_and_camera(self):
        from simcapture.camera.sensitivities import get_camera_sensitivity
        from simcapture.display import display_spectra, get_lcd

        s = display_spectra(get_lcd())
        cam = get_camera_sensitivity()
        b = Bands.from_range(380, 780, count=20)
        sel = select_bands((s.wavelength_nm, s.primaries), cam.table, b)
        # every skipped band really is below 1e-3 of the strongest band in every channel, and vice versa
        rel = sel.relative_weight
        for s_ in sel.skipped:
            assert rel[s_.index].max() < 1e-3
        assert np.all(rel[sel.kept_indices].max(axis=1) >= 1e-3)
        assert 0 < len(sel.skipped) < len(b)  # the far-red bands carry nothing, the visible core does
        assert sel.bands.center_nm.min() < 450 and sel.bands.center_nm.max() > 620

    def test_no_weight_anywhere(self):
        wl = np.array([400.0, 700.0])
        with pytest.raises(ValueError, match="zero in every band"):
            select_bands((wl, np.zeros(2)), (wl, np.ones(2)), DEFAULT_BANDS)
        with pytest.raises(ValueError, match="threshold"):
            select_bands((wl, np.ones(2)), (wl, np.ones(2)), DEFAULT_BANDS, threshold=1.5)


def test_load_spectra_csv(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("wavelength_nm,r,g,b\n# comment\n400,0,0.1,1\n500,0.2,1,0.3\n600,1,0.2,0\n")
    wl, v = load_spectra_csv(p)
    np.testing.assert_allclose(wl, [400, 500, 600])
    assert v.shape == (3, 3)
    p.write_text("400,0,0.1\n500,0.2,1\n")
    with pytest.raises(ValueError, match="expected 4 columns"):
        load_spectra_csv(p)
    p.write_text("500,0,0,1\n400,1,1,1\n")
    with pytest.raises(ValueError, match="increasing"):
        load_spectra_csv(p)
    p.write_text("400,0,0,1\n500,x,1,1\n")
    with pytest.raises(ValueError, match="line 2"):
        load_spectra_csv(p)
    with pytest.raises(FileNotFoundError, match="missing.csv"):
        load_spectra_csv(tmp_path / "missing.csv")


def test_band_inverse_cdf_samples_the_density():
    """A linear density p(λ) ∝ λ - 400 on [400, 430] nm: CDF (λ-400)²/900, inverse λ = 400 + 30 √u (closed form)."""
    from simcapture.spectral import band_inverse_cdf

    wl = np.linspace(380.0, 450.0, 281)
    lam = band_inverse_cdf((wl, np.clip(wl - 400.0, 0.0, None)), 400.0, 430.0, n=64)
    u = np.linspace(0.0, 1.0, 65)
    assert lam == pytest.approx(400.0 + 30.0 * np.sqrt(u), abs=0.02)
    # a density that vanishes on the band: uniform
    flat = band_inverse_cdf((wl, np.zeros_like(wl)), 400.0, 430.0, n=4)
    assert flat == pytest.approx([400.0, 407.5, 415.0, 422.5, 430.0])
    with pytest.raises(ValueError, match="upper edge"):
        band_inverse_cdf((wl, wl), 430.0, 400.0)
