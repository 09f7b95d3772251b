"""CaptureSession end to end at CI size: determinism, band skipping, orientation, ground-truth
agreement, kernel reuse across bands, MC error scaling, atomic output, scenes and bad inputs.

Sizes: 48x32 film, 4-16 spp; the ideal lens where the lens does not matter (fast), the folded thin
plate where it does.
"""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from simcapture import io
from simcapture.render.params import ParameterError, read_defaults, resolve_params

SMALL = {"resolution": "48x32", "spp": "8", "gt_spp": "8", "batches": "2", "bands": "rgb_3"}


@pytest.fixture(scope="module")
def ideal_session(mono_variant):
    from simcapture.render.session import CaptureSession

    return CaptureSession("scenes/lcd_ideal.xml", SMALL)


def _asym_image():
    """A grey image with a bright block in its top-left corner (tests orientation)."""
    img = np.full((90, 120, 3), 40, np.uint8)
    img[:30, :40] = 255
    return img


def test_orientation_upright_and_unmirrored(ideal_session, tmp_path):
    rec = ideal_session.capture(_asym_image(), tmp_path, seed=1)
    gt = io.read_exr(tmp_path / "gt_rgb.exr")["RGB"].mean(axis=2)
    cap = io.read_exr(tmp_path / "capture_rgb.exr")["RGB"].mean(axis=2)
    for img in (gt, cap):
        ys, xs = np.nonzero(img > 0.5 * img.max())
        H, W = img.shape
        # the bright block is the image's top-left: left half and top half of the lit region
        lit_y, lit_x = np.nonzero(img > 0.01 * img.max())  # grey 40/255 is 0.017 of white (Adobe RGB EOTF)
        assert xs.mean() < lit_x.mean() and ys.mean() < lit_y.mean()
    assert rec["spp"] == 8


def test_determinism_with_a_seed(ideal_session, tmp_path):
    a = ideal_session.capture(_asym_image(), tmp_path / "a", seed=7)
    b = ideal_session.capture(_asym_image(), tmp_path / "b", seed=7)
    c = ideal_session.capture(_asym_image(), tmp_path / "c", seed=8)
    ra, rb, rc = (io.read_exr(Path(r["out_dir"]) / "capture_raw.exr")["raw"] for r in (a, b, c))
    np.testing.assert_array_equal(ra, rb)
    assert np.mean(ra != rc) > 0.1  # another seed: other samples and other noise
    assert a["seed"] == 7 and json.loads((tmp_path / "a" / "capture.json").read_text())["seed"] == 7


def test_gt_equals_capture_for_the_ideal_lens(ideal_session, tmp_path):
    """With the ideal lens the capture's mean image (noise-free path) and the GT are the same optics."""
    rec = ideal_session.capture(None, tmp_path, seed=2, overrides={"spp": 32, "gt_spp": 32})
    gt = io.read_exr(tmp_path / "gt_rgb.exr")["RGB"]
    cap = io.read_exr(tmp_path / "capture_rgb.exr")["RGB"]
    m = gt.mean(axis=2) > 0.05 * gt.max()
    ratio = cap[m].mean() / gt[m].mean()
    assert ratio == pytest.approx(1.0, abs=0.03)
    assert np.corrcoef(cap[m].ravel(), gt[m].ravel())[0, 1] > 0.9
    assert rec["scene"]["gt"]["mode"] == "lens"


def test_band_skipping_drops_bands_without_emission_or_sensitivity(mono_variant, tmp_path):
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd_ideal.xml", {**SMALL, "bands": "360:800:11"})
    rec = sess.capture(None, tmp_path, seed=0)
    sel = rec["bands"]["selection"]
    kept = sel["kept_center_nm"]
    skipped = {round(s["center_nm"]) for s in sel["skipped"]}
    # 40 nm bands: 380 nm and 780 nm have (almost) no display emission x camera QE; the visible ones stay
    assert 380 in skipped and 780 in skipped
    assert all(420 <= c <= 700 for c in kept) and len(kept) >= 6
    assert all(s["relative_weight"] < sel["threshold"] for s in sel["skipped"])
    assert len(rec["bands"]["per_band"]) == len(kept)  # only kept bands were rendered


def test_second_band_reuses_the_compiled_kernel(jit_variant, tmp_path):
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd.xml", {**SMALL, "resolution": "32x24"})
    rec = sess.capture(None, tmp_path, seed=0)
    bands = rec["bands"]["per_band"]
    assert bands[0]["eta"] != bands[1]["eta"]  # dispersion: a different IOR per band
    for b in bands[1:]:
        assert b["jit"]["kernels"] > 0 and b["jit"]["cache_hits"] == b["jit"]["kernels"], b


def test_mc_error_follows_inverse_sqrt_spp(ideal_session, tmp_path):
    lo = ideal_session.capture(None, tmp_path / "lo", seed=3, overrides={"spp": 16, "batches": 16})
    hi = ideal_session.capture(None, tmp_path / "hi", seed=3, overrides={"spp": 256, "batches": 16})
    # the exponent of err ∝ spp^-α: 0.5 for independent samples. With K = 16 batches over 896 lit pixels
    # α scatters by ±0.01 between seeds (8 seeds: 0.489-0.508), so ±0.04 in α (±12 % in the ratio, was ±30 %)
    # holds for Monte Carlo and fails for correlated batches or a wrong √K
    alpha = math.log(lo["mc_rel_error"] / hi["mc_rel_error"]) / math.log(256 / 16)
    assert alpha == pytest.approx(0.5, abs=0.04), alpha


def test_interrupted_capture_leaves_no_partial_files(ideal_session, tmp_path, monkeypatch):
    real = io.write_png
    calls = {"n": 0}

    def interrupted_png(path, image, **kw):
        calls["n"] += 1
        if Path(path).name == "gt.png":  # Ctrl-C while the GT preview is written (the files are written in parallel)
            with io.atomic_path(path) as tmp:
                tmp.write_bytes(b"half a png")
                raise KeyboardInterrupt
        return real(path, image, **kw)

    monkeypatch.setattr(io, "write_png", interrupted_png)
    with pytest.raises(KeyboardInterrupt):
        ideal_session.capture(None, tmp_path, seed=0)
    names = sorted(os.listdir(tmp_path))
    assert not [n for n in names if n.endswith(io.PARTIAL_SUFFIX)], names
    assert "gt.png" not in names and "capture.json" not in names  # no record of an incomplete capture
    for n in names:  # what was written is whole
        if n.endswith(".exr"):
            io.read_exr(tmp_path / n)


def test_record_has_every_parameter_versions_and_timings(ideal_session, tmp_path):
    rec = ideal_session.capture(None, tmp_path, seed=0)
    on_disk = io.read_json(tmp_path / "capture.json")
    assert on_disk["seed"] == 0 and on_disk["variant"] == rec["variant"]
    for k in ("spp", "mc_rel_error", "times_s", "versions", "bands", "params", "scene", "sensor", "isp"):
        assert k in on_disk
    assert on_disk["versions"]["mitsuba"] == "3.9.1"
    assert on_disk["params"]["exposure_s"] > 0 and on_disk["params"]["lens"] == "ideal"
    # the timings are nested intervals of one clock: bands within the render, render within the total
    t = on_disk["times_s"]
    assert sum(b["time_s"] for b in on_disk["bands"]["per_band"]) + t["gt"] + t["display"] <= t["render"] <= t["total"]
    assert t["display"] > 0
    assert t["render"] + t["sensor"] + t["isp"] + t["files"] <= t["total"] and min(t["sensor"], t["isp"], t["files"]) > 0
    for f in ("capture_raw.exr", "capture_rgb.exr", "gt_rgb.exr", "capture.png", "gt.png"):
        assert (tmp_path / f).is_file()
    raw = io.read_exr(tmp_path / "capture_raw.exr")["raw"]
    assert raw.min() >= 0 and raw.max() <= 16383 and abs(np.median(raw[:2, :2]) - 512) < 20  # black level


def test_per_capture_overrides_are_validated(ideal_session, tmp_path):
    with pytest.raises(ParameterError, match="exposure_s"):
        ideal_session.capture(None, tmp_path, overrides={"exposure_s": 0})
    with pytest.raises(ParameterError, match="spp"):
        ideal_session.capture(None, tmp_path, overrides={"spp": -4})
    with pytest.raises(ParameterError, match="new CaptureSession"):
        ideal_session.capture(None, tmp_path, overrides={"lens": "peng2019_3mm"})


def test_scene_files_load_and_include_defaults():
    d = read_defaults("scenes/lcd_pinhole.xml")
    assert d["lens"] == "pinhole" and float(d["exposure"]) == 2.0 and d["resolution"] == "600x400"
    p = resolve_params("scenes/lcd_offaxis.xml", {"spp": "3"})
    assert p.display_x_mm == 300 and p.spp == 3
    for f in ("lcd.xml", "lcd_10mm.xml", "lcd_ideal.xml", "lcd_pinhole.xml", "lcd_offaxis.xml", "depth.xml"):
        assert resolve_params(f"scenes/{f}").spp >= 1


def test_plain_mitsuba_loads_the_scene_file(mono_variant):
    import mitsuba as mi

    from simcapture.render import register_plugins

    register_plugins()
    scene = mi.load_file("scenes/lcd.xml")
    ids = {s.id() for s in scene.sensors()}
    assert ids == {"camera", "gt_camera"}
    assert {s.id() for s in scene.shapes()} >= {"display", "lens", "stop"}


def test_nothing_is_culled(mono_variant):
    """The whole panel is uploaded even where most of it is outside the view (issue "Capture fidelity"):
    the thin plate's flare brings light from there onto the film."""
    from simcapture.render.scene import plan_scene

    plan = plan_scene(resolve_params("scenes/lcd_offaxis.xml"))
    disp = plan.display
    assert not disp["culled"]
    assert disp["half_size_mm"] == pytest.approx([v / 2 for v in disp["shown_size_mm"]])
    assert plan.derived["display_x"] == plan.params.display_x_mm


@pytest.mark.parametrize("defines, match", [
    ({"spp": "-1"}, "spp"),
    ({"resolution": "0x400"}, "resolution"),
    ({"resolution": "600"}, "resolution"),
    ({"exposure": "0"}, "exposure"),
    ({"exposure": "-1"}, "exposure"),
    ({"iso": "abc"}, "iso"),
    ({"bogus": "1"}, "unknown parameter"),
    ({"gt": "maybe"}, "gt"),
])
def test_bad_parameters_are_named(defines, match):
    with pytest.raises(ParameterError, match=match):
        resolve_params("scenes/lcd.xml", defines)


def _cli(capsys, *args):
    from simcapture.render.__main__ import main

    rc = main(["scenes/lcd_ideal.xml", "--no-progress", *args])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, (err[-1] if err else "")


@pytest.mark.parametrize("args, match", [
    (["-D", "image=/no/such/image.png"], "does not exist"),
    (["-D", "lens=no_such_lens"], "unknown lens"),
    (["-D", "spp=-5"], "'spp'"),
    (["-D", "resolution=0x10"], "'resolution'"),
    (["-D", "exposure=0"], "'exposure'"),
    (["-D", "image=skimage:no_such_sample"], "no sample image"),
    (["-D", "spp"], "expected name=value"),
    (["-D", "=8"], "empty parameter name"),
    (["-D", " =8"], "empty parameter name"),
    (["--method", "fast", "-D", "spp=0"], "'spp'"),
    (["-D", "png_compression=10"], "'png_compression' = '10' must be a zlib level 0-9"),
    (["-D", "exr_compression=lzma"], "'exr_compression' = 'lzma' is not one of zip, zips, piz, rle, none"),
])
def test_cli_one_line_errors(capsys, mono_variant, tmp_path, args, match):
    out = tmp_path / "out"
    rc, err = _cli(capsys, *args, "--out", str(out))
    assert rc == 2 and err.startswith("simcapture.render: error:") and match in err
    assert not out.exists() or not any(out.iterdir())  # a bad argument writes nothing


def test_cli_unreadable_image_and_unwritable_output(capsys, mono_variant, tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"this is not a png")
    rc, err = _cli(capsys, "-D", f"image={bad}", "--out", str(tmp_path / "o"), "--preview")
    assert rc == 2 and "broken.png" in err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, err = _cli(capsys, "--out", str(blocker / "sub"))
    assert rc == 2 and "output folder" in err


def test_cli_renders_and_says_where(capsys, mono_variant, tmp_path):
    from simcapture.render.__main__ import main

    rc = main(["scenes/lcd_ideal.xml", "--no-progress", "--preview", "--save-bands", "-D", "resolution=40x26",
               "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0 and str(tmp_path) in out
    bands = io.read_exr(tmp_path / "bands.exr")
    kept = io.read_json(tmp_path / "capture.json")["bands"]["selection"]["kept_center_nm"]
    # the QD panel's red ends near 670 nm: its 670-700 nm band carries 1e-4 of the strongest and is skipped
    assert len(kept) == 9 and 685.0 not in kept
    assert len([k for k in bands if k.startswith("E_")]) == len(kept) and all(v.shape == (26, 40) for k, v in
                                                                              bands.items() if k.startswith("E_"))
    assert math.isfinite(io.read_json(tmp_path / "capture.json")["mc_rel_error"])


def test_lensfollow_agrees_with_mitsuba_path_integrator(mono_variant):
    """The fast integrator (refracted ray + Fresnel weight) vs Mitsuba's path (max_depth 8, ghosts)."""
    from simcapture.render.scene import RenderScene, plan_scene

    out = {}
    for integ in ("lensfollow", "path"):
        plan = plan_scene(resolve_params("scenes/lcd.xml", {"resolution": "40x28", "integrator": integ,
                                                            "max_depth": "8", "texture": "64x43"}))
        rs = RenderScene(plan)
        rs.set_eta(1.4936)  # PMMA at 535 nm
        rs.set_display(np.full((43, 64), 1e-3, np.float32))
        out[integ] = rs.render_pixels("camera", None, 64, seed=5)
    lit = out["path"] > 0.5 * out["path"].max()
    ratio = out["lensfollow"][lit].mean() / out["path"][lit].mean()
    # ghosts (internal reflections, ~0.4 % per surface pair) only add light in path: ratio slightly < 1
    assert 0.95 < ratio < 1.005, ratio


def test_noise_off_gives_the_expected_raw(mono_variant, tmp_path):
    """noise=none skips every noise stage: the raw is the noise-free expectation (deterministic in the seed
    of the sensor, only the MC samples differ)."""
    from simcapture.camera import display_band_qe, expected_raw, sensor_band_qe
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd_ideal.xml", {**SMALL, "noise": "none"})
    rec = sess.capture(None, tmp_path, seed=4, save_bands=True)
    assert not any(rec["noise_switches"].values())
    raw = io.read_exr(tmp_path / "capture_raw.exr")["raw"]
    bands = io.read_exr(tmp_path / "bands.exr")
    E = np.stack([bands[f"E_{c:.1f}nm"] for c in sess.bands.center_nm])
    cfg = sess.sensor_config
    # the session's sensor uses the band QE weighted by the display white (ARCHITECTURE), not the plain average
    qe = display_band_qe(sess.bands, sess.lcd, cfg)
    np.testing.assert_allclose(raw, expected_raw(E, sess.bands, cfg, qe=qe), rtol=1e-5, atol=1e-3)
    plain = expected_raw(E, sess.bands, cfg, qe=sensor_band_qe(sess.bands, cfg))
    assert np.abs(raw - plain).max() > 10.0  # the two QEs differ measurably (red ~3 % of the signal)
    with pytest.raises(ParameterError, match="noise"):
        resolve_params("scenes/lcd.xml", {"noise": "shot,gremlins"})


def test_scalar_fallback_renders_the_same_irradiance(jit_variant, tmp_path):
    """scalar_rgb (no JIT: mi.render per film, Python integrator per ray) vs the JIT variant."""
    import mitsuba as mi

    mono_variant = jit_variant  # never scalar_rgb itself: the comparison would be with itself

    from simcapture.render.session import CaptureSession

    means = {}
    try:
        for v in ("scalar_rgb", mono_variant):
            mi.set_variant(v)
            sess = CaptureSession("scenes/lcd_ideal.xml", {**SMALL, "resolution": "24x16", "spp": "16"})
            assert sess.variant == v
            sess.capture(np.full((16, 24, 3), 200, np.uint8), tmp_path / v, seed=1, save_bands=True)
            bands = io.read_exr(tmp_path / v / "bands.exr")
            means[v] = np.mean([a.mean() for k, a in bands.items() if k.startswith("E_")])
    finally:
        mi.set_variant(mono_variant)
    assert means["scalar_rgb"] == pytest.approx(means[mono_variant], rel=0.05)


def test_pinhole_and_ideal_lens_irradiance_ratio(mono_variant, tmp_path):
    """Same display through a 0.2 mm pinhole and the 23.5 mm ideal lens: central irradiance ratio
    (d/D)^2 (s_ideal/s_pinhole)^2 -- both pi L r^2 / s^2 on axis (the pinhole's image is blurred by
    its own diameter, so compare a uniform central patch)."""
    from simcapture.render.session import CaptureSession

    flat = np.full((64, 64, 3), 180, np.uint8)
    E, s = {}, {}
    for scene in ("lcd_ideal", "lcd_pinhole"):
        sess = CaptureSession(f"scenes/{scene}.xml", {**SMALL, "spp": "32"})
        sess.capture(flat, tmp_path / scene, seed=1, save_bands=True)
        b = io.read_exr(tmp_path / scene / "bands.exr")
        E[scene] = np.mean([a[12:20, 20:28].mean() for k, a in b.items() if k.startswith("E_")])
        s[scene] = sess.plan.sensor_z_mm
        lens = sess.plan.lens
    expected = (lens.stop.diameter_mm / 23.5) ** 2 * (s["lcd_ideal"] / s["lcd_pinhole"]) ** 2
    assert E["lcd_pinhole"] / E["lcd_ideal"] == pytest.approx(expected, rel=0.05)


def test_depth_scene_blur_grows_away_from_the_focus(mono_variant, tmp_path):
    """depth.xml: checkerboards at 0.5, 1, 2, 5 m, focus at 1.2 m: the 1 m board keeps the most contrast."""
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/depth.xml", {"resolution": "120x80", "spp": "16", "gt_spp": "4", "batches": "2",
                                               "bands": "rgb_3"})
    assert not sess.scene.has_display
    rec = sess.capture(None, tmp_path, seed=0, save_bands=True)
    b = io.read_exr(tmp_path / "bands.exr")
    img = np.mean([a for k, a in b.items() if k.startswith("E_")], axis=0)
    H, W = img.shape
    pitch = rec["params"]["pixel_pitch_um"] * 1e-3
    m_per_tan = sess.plan.sensor_z_mm  # film x = f * tan(angle) (small-field approximation)
    contrast = {}
    for name, t, y in (("0.5m", -0.30, -0.05), ("1m", -0.10, -0.05), ("2m", 0.10, 0.05), ("5m", 0.30, 0.05)):
        cx = W / 2 + t * m_per_tan / pitch  # upright read-out: scene +x to the right, +y up
        cy = H / 2 - y * m_per_tan / pitch
        half = 0.05 * m_per_tan / pitch  # inner part of the board (its half size is 0.08 rad)
        patch = img[int(cy - half):int(cy + half), int(cx - half):int(cx + half)]
        contrast[name] = patch.std() / patch.mean()
    assert contrast["1m"] > contrast["0.5m"] and contrast["1m"] > contrast["5m"], contrast


def test_display_roll_turns_the_image_counterclockwise(mono_variant, tmp_path):
    """display_roll = +90 deg (about +z, toward the camera): the image's top-left block moves to the
    bottom-left as the camera sees it (counterclockwise)."""
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd_ideal.xml", {**SMALL, "display_roll": "90"})
    sess.capture(_asym_image(), tmp_path, seed=1)
    gt = io.read_exr(tmp_path / "gt_rgb.exr")["RGB"].mean(axis=2)
    ys, xs = np.nonzero(gt > 0.5 * gt.max())
    lit_y, lit_x = np.nonzero(gt > 0.01 * gt.max())  # grey 40/255 is 0.017 of white (Adobe RGB EOTF)
    assert xs.mean() < lit_x.mean() and ys.mean() > lit_y.mean()
    # the rotated panel is taller than wide on the film
    assert np.ptp(lit_y) > np.ptp(lit_x)


def test_gt_distortion_modes(mono_variant):
    """gt=lens fits the thin plate's PSF-peak mapping (small residual); gt=none keeps only its paraxial
    scale. The off-axis scene maps the field out to the film corner (the plate distorts there by ~0.5 %,
    i.e. ~100 um at the corner)."""
    from simcapture.render.scene import plan_scene

    lens_gt = plan_scene(resolve_params("scenes/lcd_offaxis.xml", {"gt": "lens"})).gt
    none_gt = plan_scene(resolve_params("scenes/lcd_offaxis.xml", {"gt": "none"})).gt
    assert none_gt["k1"] == none_gt["k2"] == none_gt["k3"] == 0.0
    assert lens_gt["g0"] == pytest.approx(none_gt["g0"], rel=0.01)
    assert abs(lens_gt["distortion_at_edge_percent"]) > 0.2  # the modes really differ
    # < 0.75 of a 59.7 um preview pixel: the literal reading's -5 % barrel distortion bends the mapping
    # at the corner more than g0 (1 + k1 r^2 + k2 r^4 + k3 r^6) follows (measured 35-38 um; 5 terms: 31,
    # 6 terms: 11); a tabulated remap is issue "Capture fidelity" item 3
    assert lens_gt["fit_max_error_um"] < 45.0
    assert none_gt["fit_max_error_um"] > 2 * lens_gt["fit_max_error_um"]  # 'none' is off by the distortion


# ------------------------------------------------------------------------------------------------
# exposure fractions, GT distortion wiring, GT radiometric scale
# ------------------------------------------------------------------------------------------------
def test_exposure_accepts_exact_fractions():
    """The scene default is exactly 1/30 s (not 0.0333333, 1e-5 short); any number parameter takes a/b."""
    assert read_defaults("scenes/lcd.xml")["exposure"] == "1/30"
    assert resolve_params("scenes/lcd.xml").exposure_s == 1.0 / 30.0
    assert resolve_params("scenes/lcd.xml", {"exposure": " 1 / 8 "}).exposure_s == 0.125
    assert resolve_params("scenes/lcd.xml", {"exposure": "2.5e-3"}).exposure_s == 0.0025
    assert resolve_params("scenes/lcd.xml", {"display_x": "-600/4"}).display_x_mm == -150.0


@pytest.mark.parametrize("value, match", [
    ("1/0", "nonzero b"), ("inf/2", "finite a"), ("1/2/3", "fraction a/b"), ("a/30", "fraction a/b"),
    ("/30", "fraction a/b"), ("-1/30", "must be > 0"), ("1/-30", "must be > 0"), ("0/5", "must be > 0"),
])
def test_bad_exposure_fractions_are_named(value, match):
    with pytest.raises(ParameterError, match=r"'exposure' = '" + value.replace("/", "/").replace("+", r"\+")
                       + r"'.*" + match.replace("/", "/")):
        resolve_params("scenes/lcd.xml", {"exposure": value})


def test_gt_camera_gets_the_fitted_distortion_even_without_xml_properties(mono_variant):
    """The scene files pass plan.gt's g0..k3 as $gt_distortion_*; RenderScene also writes them through
    mi.traverse when a scene declares none (here: reset to the plain ideal lens, then re-applied)."""
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd_pinhole.xml", {**SMALL, "resolution": "24x16"})
    gt = sess.scene.sensors["gt_camera"]
    want = [sess.plan.gt[k] for k in ("g0", "k1", "k2", "k3")]
    # pinhole: r_film = rho 44/1200 against the ideal lens' rho v/o: g0 = v 1200 / (o 44), no distortion
    v, o = sess.plan.gt["sensor_z_mm"] - sess.plan.gt["aperture_z_mm"], sess.plan.gt["object_distance_mm"]
    assert want[0] == pytest.approx(v * 1200.0 / (o * 44.0), rel=1e-9) and want[0] > 1.03
    for k in ("g0", "k1", "k2", "k3"):
        sess.scene.params[f"gt_camera.distortion_{k}"] = type(sess.scene.params[f"gt_camera.distortion_{k}"])(
            [1.0 if k == "g0" else 0.0])
    sess.scene.params.update()
    assert gt.value("distortion_g0") == 1.0
    sess.scene._set_gt_distortion()
    assert [gt.value(f"distortion_{k}") for k in ("g0", "k1", "k2", "k3")] == pytest.approx(want, rel=1e-6,
                                                                                              abs=1e-12)


def test_pinhole_gt_scale_is_the_film_distance_ratio(mono_variant):
    """Pinhole (film 44 mm behind a 0.2 mm hole) vs the GT ideal lens (same 0.2 mm stop, film at the Gaussian
    image distance v = 45.68 mm): on axis E = L A / d² against π L R² / v² (R²/v² ≪ 1), so the GT's
    scale is (v / 44)² = 1.0776 to < 1e-4; measured by tracing both cameras on a uniform display."""
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd_pinhole.xml", {**SMALL, "resolution": "24x16"})
    v = sess.plan.gt["sensor_z_mm"] - sess.plan.gt["aperture_z_mm"]
    assert v == pytest.approx(1.0 / (1 / 44.0 - 1 / 1199.5), rel=1e-9)  # GT plane 0.5 mm before the hole
    s = sess.gt_scale
    assert s["ratio"] == pytest.approx((v / 44.0) ** 2, rel=1e-4)
    assert s["ratio_se"] < 1e-4 and s["pixels"] >= 4


@pytest.mark.parametrize("scene, spp", [("lcd_pinhole", 16), ("lcd", 1024)])
def test_gt_matches_the_capture_flat_field_level(mono_variant, tmp_path, scene, spp):
    """Flat field as the lab takes it (white frame minus black frame, noise off): gt_rgb = capture_rgb at the
    film centre, to the MC error (pinhole: < 0.1 %; thin plate at 1024 spp: ~1 % per channel after the ISP's
    colour matrix, which anti-correlates the channels' noise: 256 spp gave +3.9 / -1.6 % in R / G). The black
    frame removes the capture's mean dark signal (0.4 e- of ~80-210 e- in the 2 s pinhole frame), which the
    GT (the scene, not the sensor) never has. Without the scale the GT would be 7.2 % dimmer (pinhole) or
    15 % brighter (thin plate: the ideal lens has no Fresnel, riser or valley losses)."""
    from simcapture.render.session import CaptureSession

    sess = CaptureSession(f"scenes/{scene}.xml", {**SMALL, "noise": "none", "spp": str(spp), "batches": "4"})
    frames = {}
    for code in (255, 0):
        rec = sess.capture(np.full((40, 60, 3), code, np.uint8), tmp_path / str(code), seed=5)
        frames[code] = [io.read_exr(tmp_path / str(code) / n)["RGB"] for n in ("capture_rgb.exr", "gt_rgb.exr")]
    cap, gt = (frames[255][i] - frames[0][i] for i in range(2))
    c = (slice(14, 18), slice(22, 26))  # the central 4x4 pixels of the 48x32 film (r < 3 mm)
    ratio = cap[c].mean(axis=(0, 1)) / gt[c].mean(axis=(0, 1))
    np.testing.assert_allclose(ratio, 1.0, atol=0.003 if scene == "lcd_pinhole" else 0.02)
    assert abs(rec["gt_radiometric_scale"]["ratio"] - 1.0) > 0.07  # the scale matters for both lenses


def test_gt_scale_is_measured_on_the_display_when_it_misses_the_film_centre(mono_variant):
    """Display moved to (+300, +180) mm: its edge passes ~0.04 mm from the film centre, so the flat field is
    taken around the image of the visible panel part's centre (upright: film x, y > 0); the ideal
    lens against the ideal GT lens gives 1 there (the GT lens sits 0.5 mm further from the display: 4e-4)."""
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd_ideal.xml", {**SMALL, "display_x": "300", "display_y": "180"})
    s = sess.gt_scale
    x0, y0 = s["centre_mm"]
    m = sess.plan.display["magnification"]
    # the centre of the panel part the film sees: film half-extent / m clipped by the panel's lower-left edge
    fx, fy = (0.5 * v / m for v in sess.params.film_size_mm)
    hw, hh = sess.plan.display["half_size_mm"]
    want_x, want_y = (300 - hw + fx) / 2, (180 - hh + fy) / 2
    assert x0 == pytest.approx(m * want_x, rel=0.02) and y0 == pytest.approx(m * want_y, rel=0.02)
    assert x0 > 5.0 and y0 > 3.0  # well away from the film centre, which the panel does not cover
    assert s["ratio"] == pytest.approx(1.0, abs=1e-3)


def test_cli_method_fast_writes_a_capture(capsys, mono_variant, tmp_path):
    """``--method fast`` through the CLI: the PSF path's capture, its record says so."""
    rc, err = _cli(capsys, "--method", "fast", "--preview", "-D", "resolution=24x16", "--out", str(tmp_path))
    assert rc == 0, err
    rec = io.read_json(tmp_path / "capture.json")
    assert rec["method"] == "fast" and rec["mc_rel_error"] is None  # no Monte Carlo in the fast path
    raw = io.read_exr(tmp_path / "capture_raw.exr")["raw"]
    assert raw.shape == (16, 24) and raw.max() > 512 + 100  # the display's light reached the film


@pytest.mark.parametrize("bands", ["520:580:2", "550:560:1"])
def test_narrow_band_capture_skips_the_colour_matrix_with_a_warning(capsys, mono_variant, tmp_path, bands):
    """Fewer than three independent band responses: raw and bands.exr are written, the colour matrix is
    skipped with a ColourMatrixWarning, capture_rgb/gt_rgb are white-balanced camera RGB."""
    from simcapture.camera.isp import ColourMatrixWarning
    from simcapture.render.__main__ import main

    with pytest.warns(ColourMatrixWarning, match="colour matrix skipped"):
        rc = main(["scenes/lcd_ideal.xml", "--no-progress", "--preview", "--save-bands", "-D", f"bands={bands}",
                   "-D", "resolution=24x16", "--out", str(tmp_path)])
    assert rc == 0, capsys.readouterr().err
    rec = io.read_json(tmp_path / "capture.json")
    n = int(bands.split(":")[2])
    assert len([k for k in io.read_exr(tmp_path / "bands.exr") if k.startswith("E_")]) == n
    assert io.read_exr(tmp_path / "capture_raw.exr")["raw"].shape == (16, 24)
    assert rec["isp"]["colour_matrix"] is None and rec["isp"]["output"] == "camera_rgb"
    assert f"rank {min(n, 2)} < 3" in rec["isp"]["colour_matrix_skipped"]
    rgb = io.read_exr(tmp_path / "capture_rgb.exr")["RGB"]
    gt = io.read_exr(tmp_path / "gt_rgb.exr")["RGB"]
    assert np.all(np.isfinite(rgb)) and np.all(np.isfinite(gt)) and gt.mean() > 0
