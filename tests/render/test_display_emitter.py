"""The display as the renderer emits it (issue 17): angular emission per texel, RGB stripes at native pitch,
the colour space of capture and GT."""

import numpy as np
import pytest

from simcapture.render import CaptureSession

#: a coarse 32" panel (384x216 pixels, pitch 1.84 mm): the native grid and its stripes stay small in tests
SMALL_PANEL = dict(name="test_small_panel", panel_resolution_px=(384, 216), shown_resolution_px=(324, 216))
WHITE = np.full((40, 60, 3), 255, np.uint8)


@pytest.fixture
def small_panel(monkeypatch):
    from simcapture.display import lcd as lcd_mod

    monkeypatch.setitem(lcd_mod.LCD_PRESETS, "test_small_panel",
                        lambda **ov: lcd_mod.LCDConfig(**{**SMALL_PANEL, **ov}))
    return "test_small_panel"


def test_angular_falloff_against_lambertian_is_the_profile():
    """Uniform white through the ideal lens: capture(ips) / capture(lambertian), same random numbers, equals
    cos² θ of the display point each film pixel sees (θ to the stop centre)."""
    s = CaptureSession("scenes/lcd.xml", {"lens": "ideal", "resolution": "24x16", "film_width": "20", "spp": "8",
                                          "batches": "2", "bands": "450:660:3", "noise": "none"})
    p = s.params
    disp = s._display_stage(WHITE, p)
    assert disp.angular is not None and disp.angular.shape[:2] == disp.lin.shape[:2]
    E_ips, *_ = s._bands_trace(disp, p, None, 2)
    E_lam, *_ = s._bands_trace(disp._replace(angular=None), p, None, 2)
    ratio = E_ips / E_lam
    # the display point of each film pixel centre: the ideal lens' magnification, upright read-out
    m = float(s.plan.display["magnification"])
    W, H = p.resolution
    pitch = p.pixel_pitch_um * 1e-3
    x = (np.arange(W) - (W - 1) / 2) * pitch / m
    y = ((H - 1) / 2 - np.arange(H)) * pitch / m
    X, Y = np.meshgrid(x, y)
    z = p.display_distance_mm + s.plan.lens.stop.z_mm
    expected = z ** 2 / (X ** 2 + Y ** 2 + z ** 2)  # cos² θ
    assert expected.min() < 0.95  # the field edge is ~5 % dimmer: the test can see the model
    np.testing.assert_allclose(ratio, np.broadcast_to(expected, ratio.shape), atol=3e-3)
    rec = s.display_model_info()
    assert rec["angular"] == "ips" and rec["angular_in_gt"] is False
    s.lcd = s.lcd.replace(angular="lambertian")  # the "lambertian" presets' model: no factors at all
    assert s._display_stage(WHITE, p).angular is None


def test_subpixel_stripes_resolved_at_native_pitch(small_panel):
    """Native texture, film pixel 4 µm << the 71 µm image of a panel pixel: the red, green and blue bands are
    stripes of period one pixel, green 1/3 period right of red, blue 2/3 (R, G, B left to right)."""
    common = {"lens": "ideal", "display": small_panel, "texture": "native", "resolution": "68x4",
              "film_width": "0.272", "spp": "8", "batches": "2", "bands": "450:660:3", "noise": "none"}
    out = {}
    for mode in ("auto", "off"):
        s = CaptureSession("scenes/lcd.xml", dict(common, subpixels=mode))
        disp = s._display_stage(WHITE, s.params)
        E, *_ = s._bands_trace(disp._replace(angular=None), s.params, None, 2)
        out[mode] = (s, E.mean(axis=1))  # (band, column) profiles
    s, prof = out["auto"]
    d = s.subpixel_decision()
    assert d["resolved"] and d["panel_pixel_image_um"] == pytest.approx(71, rel=0.05)
    period_px = d["panel_pixel_image_um"] / s.params.pixel_pitch_um
    n = prof.shape[1]
    k = int(round(n / period_px))  # the stripes' fundamental bin
    F = np.fft.rfft(prof - prof.mean(axis=1, keepdims=True), axis=1)
    for b in range(3):
        assert np.argmax(np.abs(F[b, 1:])) + 1 == k  # period = 3 sub-pixels = 1 panel pixel
        assert (prof[b].max() - prof[b].min()) / prof[b].mean() > 1.5  # deep modulation: stripes, not blur
    # phase of the fundamental at the exact period (least-squares fit of 1, cos, sin): a shift right by 1/3
    # period delays it by 2π/3 (bands 485 B, 555 G, 625 R)
    i = np.arange(n)
    A = np.column_stack([np.ones(n), np.cos(2 * np.pi * i / period_px), np.sin(2 * np.pi * i / period_px)])
    coef = np.linalg.lstsq(A, prof.T, rcond=None)[0]  # (3, band)
    phase = np.arctan2(-coef[2], coef[1])  # x = a cos(2π i/P + φ)
    dphi = lambda a, b: (phase[b] - phase[a] + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    assert dphi(2, 1) == pytest.approx(-2 * np.pi / 3, abs=0.15)  # green 1/3 period right of red
    # blue 2/3 right (= 1/3 left, wrapped to +2π/3); the 450-520 nm band also holds the green QD's short tail and
    # the filters' crosstalk, which pull its phase toward green's (measured 2.43 rad): between blue's and green's
    assert 2 * np.pi / 3 - 0.15 < dphi(2, 0) < np.pi
    # the pixel-averaged light is the same with and without stripes (energy conserved), over whole stripe periods:
    # the film holds 3.8 periods, and the partial one alone shifts green by +2.4 % and blue by -1.2 % (8 seeds)
    m = int(round(int(n / period_px) * period_px))
    np.testing.assert_allclose(prof[:, :m].mean(axis=1), out["off"][1][:, :m].mean(axis=1), rtol=0.03)
    assert np.all(np.ptp(out["off"][1], axis=1) / out["off"][1].mean(axis=1) < 1e-3)  # off: uniform


def test_subpixels_auto_stays_off_for_coarse_film(small_panel):
    s = CaptureSession("scenes/lcd.xml", {"lens": "ideal", "display": small_panel, "texture": "native",
                                          "resolution": "12x8", "spp": "2", "bands": "450:660:3"})
    d = s.subpixel_decision()
    assert not d["resolved"] and d["film_pixel_um"] > 2 * d["panel_pixel_image_um"]


def test_band_textures_are_the_band_radiance_made_on_demand():
    """The fast path's lazy band textures (one band in memory at a time) are the same float32 numbers as the
    display stage's radiance ``black_b a_k + Σ_c lin_c a_c P_b,c`` written out, for the angular (ips) and the
    Lambertian emitter."""
    s = CaptureSession("scenes/lcd.xml", {"lens": "ideal", "resolution": "24x16", "film_width": "20",
                                          "bands": "450:660:3"})
    rng = np.random.default_rng(3)
    disp = s._display_stage(rng.integers(0, 256, (40, 60, 3), dtype=np.uint8), s.params)
    assert disp.angular is not None
    for d in (disp, disp._replace(angular=None)):
        a = d.angular if d.angular is not None else np.ones(d.lin.shape[:2] + (4,), np.float32)
        lazy = d.band_textures()
        assert len(lazy) == len(s.bands) == len(d.P)
        for b, t in enumerate(lazy):
            assert t.ndim == 2 and t.shape == d.lin.shape[:2]
            want = (d.black[b] * a[..., 3] + (d.lin * a[..., :3]) @ d.P[b]).astype(np.float32)
            got = np.asarray(t)
            assert got.dtype == np.float32 and np.array_equal(got, want)
            assert np.array_equal(np.asarray(t, dtype=np.float64), want.astype(np.float64))
        assert not np.array_equal(np.asarray(lazy[0]), np.asarray(lazy[-1]))   # the bands differ: P_b is used
