"""Row-strip streaming of the sensor, the ISP and the previews (issue 12): every strip size gives the frame of
one strip, bit for bit, so the full-resolution capture's bounded memory changes no number."""

import numpy as np
import pytest

from simcapture import io
from simcapture.camera import NoiseSwitches, compute_raw, compute_raw_from_electrons, expected_electrons, get_sensor
from simcapture.camera.isp import (ISP_HALO_ROWS, apply_colour_matrix, run_isp, srgb_encode, srgb_preview)
from simcapture.camera.sensor import NOISE_BLOCK_ROWS
from simcapture.spectral import get_bands


def _scene(h=150, w=38, seed=3):
    b = get_bands("visible_30nm")
    rng = np.random.default_rng(seed)
    # smooth level plus sharp detail, up to the ADC's clip (saturated pixels included)
    E = (rng.random((len(b), h, w)) * 4e-5 + np.linspace(0, 3e-4, h)[None, :, None]).astype(np.float32)
    return b, E


@pytest.mark.parametrize("origin", [(0, 0), (1, 3)])
def test_sensor_strips_equal_one_strip(origin):
    cfg = get_sensor()
    b, E = _scene()
    one = compute_raw(E, b, cfg, np.random.default_rng(5), origin_px=origin, strip_rows=None)
    assert one.saturated_fraction > 0.0 and one.saturated_fraction < 1.0     # the clip is exercised
    for strip in (1, NOISE_BLOCK_ROWS, 2 * NOISE_BLOCK_ROWS):
        s = compute_raw(E, b, cfg, np.random.default_rng(5), origin_px=origin, strip_rows=strip, keep_electrons=False)
        np.testing.assert_array_equal(s.raw_dn, one.raw_dn)
        assert s.saturated_fraction == one.saturated_fraction
        assert s.electrons is None and s.electrons_mean is None
    # the same as the electrons entry point on the whole frame (same noise blocks, same fixed pattern)
    mu = expected_electrons(E, b, cfg, origin_px=origin)
    ref = compute_raw_from_electrons(mu, cfg, np.random.default_rng(5))
    np.testing.assert_array_equal(ref.raw_dn, one.raw_dn)
    np.testing.assert_array_equal(ref.electrons, one.electrons)
    # and it is noise: another seed differs, the fixed pattern alone does not depend on the seed
    other = compute_raw(E, b, cfg, np.random.default_rng(6), origin_px=origin, strip_rows=64)
    assert np.mean(other.raw_dn != one.raw_dn) > 0.5
    sw = NoiseSwitches.only("prnu", "dsnu")
    p1 = compute_raw(E, b, cfg, None, sw, strip_rows=None).raw_dn
    np.testing.assert_array_equal(p1, compute_raw(E, b, cfg, None, sw, strip_rows=64).raw_dn)


def test_noise_blocks_are_independent():
    """Each block draws its own numbers: the read noise of two blocks is uncorrelated (a repeated stream would
    correlate them fully)."""
    cfg = get_sensor()
    mu = np.full((2 * NOISE_BLOCK_ROWS, 512), 1000.0)
    raw = compute_raw_from_electrons(mu, cfg, np.random.default_rng(1), NoiseSwitches.only("shot", "read"),
                                     ).raw_dn.astype(np.float64)
    a, c = raw[:NOISE_BLOCK_ROWS].ravel(), raw[NOISE_BLOCK_ROWS:].ravel()
    r = np.corrcoef(a - a.mean(), c - c.mean())[0, 1]
    assert abs(r) < 5 / np.sqrt(a.size)
    # variance of the photon transfer: K^2 (mu + sigma_read^2) + 1/12 DN^2
    K = cfg.conversion_gain_dn_per_e
    assert raw.var() == pytest.approx(K * K * (1000.0 + cfg.read_noise_e ** 2) + 1 / 12, rel=0.03)


@pytest.mark.parametrize("method", ["malvar2004", "menon2007", "bilinear"])
def test_isp_strips_equal_one_strip(method):
    cfg = get_sensor()
    b, E = _scene(h=2 * ISP_HALO_ROWS + 70, w=40)
    raw = compute_raw(E, b, cfg, np.random.default_rng(2)).raw_dn
    M = np.array([[1.6, -0.4, -0.2], [-0.2, 1.4, -0.2], [0.05, -0.45, 1.4]])
    g = np.array([2.0, 1.0, 1.5])
    for origin in ((0, 0), (1, 0)):
        one = run_isp(raw, cfg, wb_gains=g, colour_matrix=M, demosaic_method=method, origin_px=origin,
                      strip_rows=raw.shape[0])
        for strip in (1, 7, 30, ISP_HALO_ROWS):
            s = run_isp(raw, cfg, wb_gains=g, colour_matrix=M, demosaic_method=method, origin_px=origin,
                        strip_rows=strip)
            np.testing.assert_array_equal(s, one, err_msg=f"{method}, strip {strip}, origin {origin}")


def test_isp_halo_is_needed():
    """Without context rows the strips' edges would differ (the halo is what makes them equal)."""
    import simcapture.camera.isp as isp

    cfg = get_sensor()
    b, E = _scene(h=64, w=32)
    raw = compute_raw(E, b, cfg, np.random.default_rng(2)).raw_dn
    one = run_isp(raw, cfg, wb_gains=np.ones(3), strip_rows=64)
    old = isp.ISP_HALO_ROWS
    try:
        isp.ISP_HALO_ROWS = 0
        cut = run_isp(raw, cfg, wb_gains=np.ones(3), strip_rows=16)
    finally:
        isp.ISP_HALO_ROWS = old
    assert not np.array_equal(cut, one)


def test_colour_matrix_in_place_and_preview_by_strips(tmp_path):
    rng = np.random.default_rng(4)
    rgb = (rng.random((53, 17, 3)) * 1.3 - 0.1).astype(np.float32)
    M = np.array([[1.6, -0.4, -0.2], [-0.2, 1.4, -0.2], [0.05, -0.45, 1.4]])
    ref = apply_colour_matrix(rgb, M).astype(np.float32)
    work = rgb.copy()
    apply_colour_matrix(work, M, out=work, strip_rows=5)
    np.testing.assert_allclose(work, ref, rtol=2e-7, atol=1e-7)       # float32 rounding of the same product
    u8 = srgb_preview(rgb, 0.8, strip_rows=6)
    np.testing.assert_array_equal(u8, io.to_uint8(srgb_encode(rgb * 0.8)))
    io.write_png(tmp_path / "a.png", srgb_encode(rgb * 0.8))
    io.write_png(tmp_path / "b.png", u8)
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    # an interleaved RGB EXR (no per-channel copies) reads back as its channels
    io.write_exr(tmp_path / "c.exr", rgb)
    back = io.read_exr(tmp_path / "c.exr")
    np.testing.assert_array_equal(back["RGB"], rgb)


def test_float32_preview_table_is_the_srgb_encoding_bit_for_bit():
    """The float32 preview's decision table gives the bytes of ``to_uint8(srgb_encode(v))``: at every one of the
    255 byte thresholds and the float32 just below it, on 2 M random float32 bit patterns in [0, 1], and for
    NaN, ±inf, -0, negatives and values > 1 (an exhaustive run over all 1.07e9 float32 in [0, 1] also matched)."""
    from simcapture.camera.isp import _srgb_u8_float32, _srgb_u8_table

    base, thr = _srgb_u8_table()
    t = np.unique(thr[np.isfinite(thr)])
    assert len(t) == 255 and base[0] == 0 and base[-1] == 255      # one threshold per byte step 1..255
    below = np.nextafter(t, np.float32(0))
    one = int(np.float32(1.0).view(np.uint32))
    rnd = np.random.default_rng(5).integers(0, one + 1, 2_000_000).astype(np.uint32).view(np.float32)
    special = np.array([np.nan, np.inf, -np.inf, -0.0, -1e-30, -3.0, 1.0, 1.0000001, 7.0, 1e-45], np.float32)
    v = np.concatenate([t, below, rnd, special]).astype(np.float32)
    want = io.to_uint8(srgb_encode(v))
    assert np.array_equal(_srgb_u8_float32(v), want)
    assert np.array_equal(want[:255], np.arange(1, 256)) and np.array_equal(want[255:510], np.arange(0, 255))
    # srgb_preview takes the table for a float32 image (Python float scale) and the float64 path otherwise
    img = v[:600].reshape(20, 10, 3)
    assert np.array_equal(srgb_preview(img, 0.7), io.to_uint8(srgb_encode(img * 0.7)))
    assert np.array_equal(srgb_preview(img.astype(np.float64), 0.7), io.to_uint8(srgb_encode(img.astype(np.float64) * 0.7)))
