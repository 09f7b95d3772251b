"""The rendered thin-plate lens against the numpy optics tracer (an independent implementation).

- PSF of one bright LCD pixel (0.1845 mm, 3.2° off axis) through the folded 3 mm lens: centroid, RMS
  radius and transmitted power of the Mitsuba render vs the spot of 20 000 traced rays. Both are
  restricted to the same film window (80 px of 17.9 µm, ~96 % of the traced power), so the far tail
  counts alike. Tolerance: 3 standard errors of the render, from 4 independent batches (a tiny
  source is hard to hit by backward tracing: ~15 % power noise per 256-spp batch), plus 0.5 px / 5 %
  for the difference between the mesh and the tracer's sequential model of the Fresnel risers
  (at 8.5° the risers shadow several % of the aperture and the two models part by ~10 %).
- Dispersion: the peak-focus film position at 460 nm and at 640 nm, found by sweeping the film
  through the renders (traverse, no reload), moves by the amount and in the direction that
  :func:`simcapture.optics.focus.best_focus` predicts for the same wavelengths.
"""

import math

import numpy as np
import pytest

from simcapture.optics.focus import best_focus, pupil_disk, trace_field
from simcapture.optics.trace import trace_rays

SCENE = "scenes/lcd.xml"


def _scene(defines):
    from simcapture.render.params import resolve_params
    from simcapture.render.scene import RenderScene, plan_scene

    plan = plan_scene(resolve_params(SCENE, defines))
    return plan, RenderScene(plan)


def _texel_position(lcd, col, row):
    (w_mm, h_mm), (tx, ty) = lcd.shown_size_mm, lcd.texel_pitch_mm
    return -w_mm / 2 + (col + 0.5) * tx, h_mm / 2 - (row + 0.5) * ty


def _eta(lens, lam):
    s0 = lens.surfaces[0]
    return float(s0.material_after.n(lam) / s0.material_before.n(lam))


@pytest.fixture(scope="module")
def psf_scene(mono_variant):
    return _scene({"resolution": "2000x1334", "texture": "native"})


def _spot_stats(img, r0, c0, n):
    sub = img[r0:r0 + n, c0:c0 + n]
    yy, xx = np.mgrid[r0:r0 + n, c0:c0 + n]
    tot = sub.sum()
    cx, cy = (sub * xx).sum() / tot, (sub * yy).sum() / tot
    return cx, cy, math.sqrt((sub * ((xx - cx) ** 2 + (yy - cy) ** 2)).sum() / tot), tot


def test_single_lcd_pixel_psf_matches_tracer_spot(psf_scene):
    plan, rs = psf_scene
    lens, lcd = plan.lens, plan.display["lcd"]
    gw, gh = lcd.grid_px
    col, row = 1900, 850  # 51.8 mm right, 42.0 mm up: 3.2 deg off axis
    X, Y = _texel_position(lcd, col, row)
    tex = np.zeros((gh, gw), np.float32)
    tex[row, col] = 1.0  # radiance 1 W sr^-1 m^-2 nm^-1 in one LCD pixel
    rs.set_display(tex)
    lam = 550.0
    rs.set_eta(_eta(lens, lam))

    # tracer: rays from the pixel centre to an area-uniform pattern on the stop
    o = np.array([X, Y, -plan.params.display_distance_mm])
    pup = pupil_disk(20000) * (0.5 * lens.stop.diameter_mm)
    d = np.column_stack([pup, np.full(len(pup), lens.stop.z_mm)]) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tr = trace_rays(lens, np.broadcast_to(o, d.shape).copy(), d, lam)
    xy, w = tr.at_z(plan.sensor_z_mm), tr.weight
    H, W = rs.film_shape()
    pitch = plan.params.pixel_pitch_um * 1e-3
    # lens-frame film point (x, y) -> upright read-out pixel coordinates (centre of pixel i at i)
    colf = -xy[:, 0] / pitch + W / 2 - 0.5
    rowf = H / 2 - 0.5 + xy[:, 1] / pitch
    n = 80  # +-0.7 mm: holds 70 % of the literal reading's wide PSF (93 % within +-1.5 mm); both sides use it
    c0 = int(round(np.sum(w * colf) / w.sum())) - n // 2
    r0 = int(round(np.sum(w * rowf) / w.sum())) - n // 2
    inside = (colf >= c0 - 0.5) & (colf < c0 + n - 0.5) & (rowf >= r0 - 0.5) & (rowf < r0 + n - 0.5)
    wt = w * inside
    assert wt.sum() / w.sum() > 0.65
    tcx, tcy = np.sum(wt * colf) / wt.sum(), np.sum(wt * rowf) / wt.sum()
    trms2 = np.sum(wt * ((colf - tcx) ** 2 + (rowf - tcy) ** 2)) / wt.sum()
    # the film pixel box (1/12 px^2 per axis) and the pixel's own geometric image widen the render
    src_px = plan.display["magnification"] * lcd.texel_pitch_mm[0] / pitch
    trms = math.sqrt(trms2 + 2 / 12 + 2 * src_px ** 2 / 12)
    dist = float(np.linalg.norm(o))
    cos = plan.params.display_distance_mm / dist
    omega = math.pi * (0.5 * lens.stop.diameter_mm) ** 2 * cos / dist ** 2
    p_traced = 1.0 * lcd.texel_pitch_mm[0] * lcd.texel_pitch_mm[1] * cos * omega * float(np.mean(wt))

    # render in K independent batches: their spread is the Monte-Carlo error of the comparison
    rows, cols = np.arange(r0, r0 + n), np.arange(c0, c0 + n)
    idx = (rows[:, None] * W + cols[None, :]).ravel().astype(np.uint32)
    K, spp = 4, 1536  # the literal reading's tail fills the window: centroid noise 0.6 px at this count
    imgs = [rs.render_pixels("camera", idx, spp, seed=40 + k) for k in range(K)]
    stats = np.array([_spot_stats(im, r0, c0, n) for im in imgs])  # (K, 4)
    mcx, mcy, mrms, _ = _spot_stats(np.mean(imgs, axis=0), r0, c0, n)
    p_render = float(np.mean(stats[:, 3])) * pitch * pitch
    se = stats.std(axis=0, ddof=1) / math.sqrt(K)
    # tolerance: 3 standard errors of the render + a stated floor (0.5 px, 5 %) for the mesh vs the
    # tracer's sequential model of the Fresnel risers
    assert abs(mcx - tcx) < 3 * se[0] + 0.5, (mcx, tcx, se[0])
    assert abs(mcy - tcy) < 3 * se[1] + 0.5, (mcy, tcy, se[1])
    assert abs(mrms / trms - 1) < 3 * se[2] / trms + 0.05, (mrms, trms, se[2])
    assert abs(p_render / p_traced - 1) < 3 * se[3] * pitch * pitch / p_traced + 0.05, (p_render, p_traced)
    # the error budget is a real constraint, not a free pass
    print("PSF render vs tracer:", (mcx, mcy, mrms, p_render), (tcx, tcy, trms, p_traced), "SE", se)
    assert 3 * se[2] / trms < 0.2 and 3 * se[0] < 0.2 * trms


@pytest.fixture(scope="module")
def axial_scene(mono_variant):
    # a small film on the axis at (nearly) the native pitch: 61 x 61 px of 5.97 um
    return _scene({"resolution": "61x61", "film_width": str(61 * 5.97e-3), "texture": "native",
                   "sensor_z": "45.5"})


def _peak_energy(rs, plan, z_mm, spp, seed):
    """Power within 2.5 px (15 um) of the axis for the film at z_mm (traverse: no reload)."""
    import mitsuba as mi

    rs.params["camera.sensor_z"] = mi.Float(z_mm)
    rs.params.update()
    H, W = rs.film_shape()
    c = W // 2
    rows = np.arange(c - 4, c + 5)
    idx = (rows[:, None] * W + rows[None, :]).ravel().astype(np.uint32)
    img = rs.render_pixels("camera", idx, spp, seed)
    yy, xx = np.mgrid[0:H, 0:W]
    disk = (xx - c) ** 2 + (yy - c) ** 2 <= 2.5 ** 2
    return float(img[disk].sum())


def _through_focus(rs, plan, lam, zs, spp=2048):
    """The render's power within 2.5 px of the axis at each film distance ``zs`` (one seed per z)."""
    rs.set_eta(_eta(plan.lens, lam))
    return np.array([_peak_energy(rs, plan, z, spp, seed=100 + i) for i, z in enumerate(zs)])


def test_dispersion_moves_focus_as_the_tracer_predicts(axial_scene):
    plan, rs = axial_scene
    lcd = plan.display["lcd"]
    gw, gh = lcd.grid_px
    tex = np.zeros((gh, gw), np.float32)
    tex[gh // 2, gw // 2] = 1.0  # one LCD pixel next to the axis (its image is 3.5 um off axis)
    rs.set_display(tex)
    lens = plan.lens
    pred = {lam: best_focus(lens, plan.params.display_distance_mm, criterion="peak", wavelengths_nm=(lam,),
                            pixel_pitch_um=5.97, k_pixels=2.5).sensor_z_mm for lam in (460.0, 640.0)}
    dz_pred = pred[640.0] - pred[460.0]
    # PMMA: n(460) > n(640), the blue focus is nearer the lens
    assert dz_pred > 0.3
    # the whole through-focus curve (±0.8 mm, 17 films), not its argmax: the folded lens' axial energy
    # has two near-equal maxima ~0.4 mm apart (the 0.4 mm zones), so an argmax jumps between them. The
    # render's normalised curve must match the tracer's (same 2.5 px disc) after a focus shift of at most
    # 0.1 mm, with an RMS residual under 0.1 (measured: the render's source pixel, 1.1 px, and pixel box
    # flatten the two maxima by up to 0.18 of the peak; MC noise at 2048 spp ~0.03). A wrong IOR moves the
    # curve by the dispersion shift (~0.7 mm between 460 and 640 nm) and fails.
    shifts = np.arange(-0.3, 0.3 + 1e-9, 0.01)
    for lam in (460.0, 640.0):
        zs = pred[lam] + np.arange(-0.8, 0.8 + 1e-9, 0.1)
        e = _through_focus(rs, plan, lam, zs)
        tr = trace_field(lens, 0.0, lam, plan.params.display_distance_mm, 60_000)
        w = tr.weight[tr.alive]

        def traced(z_films):
            et = np.array([w[np.hypot(*tr.at_z(z)[tr.alive].T) < 2.5 * 5.97e-3].sum() for z in z_films])
            return et / et.max()

        cost = np.array([np.sqrt(np.mean((e / e.max() - traced(zs + dz)) ** 2)) for dz in shifts])
        best = float(shifts[np.argmin(cost)])
        print("through focus vs tracer:", lam, "nm, shift", best, "mm, RMS residual", float(cost.min()))
        assert abs(best) <= 0.1 and cost.min() < 0.1, (lam, best, float(cost.min()))
