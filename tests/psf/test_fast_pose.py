"""The fast path honours the display's pose (yaw about +y, roll about the axis) as the traced scene does.

Reference: the traced capture of the same posed panel (Mitsuba, ``scenes/lcd.xml``). The ideal lens keeps
the comparison about geometry (its image of a dot is sharp, so a centroid is a sub-pixel position).
"""

import numpy as np
import pytest
from scipy import ndimage

from simcapture.psf.fast import FastSettings, PanelGeometry

W, H = 200, 134  # default film pitch (59.7 um), a central crop of the film
DEFINES = {"lens": "ideal", "resolution": f"{W}x{H}", "film_width": str(W * 0.0597), "spp": "16",
           "bands": "520:580:30", "gt_spp": "1", "batches": "1"}


def _dots() -> np.ndarray:
    img = np.zeros((216, 384, 3), np.uint8)
    for r in range(20, 216, 44):
        for c in range(22, 384, 44):
            img[r - 2:r + 2, c - 2:c + 2] = 255
    return img


def _centroids(a: np.ndarray, ref: np.ndarray, h: int = 5) -> np.ndarray:
    """Intensity centroids of ``a`` in (2h+1)² windows around the dots of ``ref`` (row, col), px."""
    sm = ndimage.gaussian_filter(ref, 1.0)
    peaks = (sm == ndimage.maximum_filter(sm, 11)) & (sm > 0.3 * sm.max())
    y, x = np.mgrid[-h:h + 1, -h:h + 1]
    out = []
    for r, c in zip(*np.nonzero(peaks)):
        if h <= r < a.shape[0] - h and h <= c < a.shape[1] - h:
            w = np.maximum(a[r - h:r + h + 1, c - h:c + h + 1], 0.0)
            out.append(((w * y).sum() / w.sum() + r, (w * x).sum() / w.sum() + c))
    return np.asarray(out)


@pytest.fixture(scope="module")
def posed():
    from simcapture.render import CaptureSession
    from simcapture.report import make_fast

    sess = CaptureSession("scenes/lcd.xml", DEFINES | {"display_yaw": "10", "display_roll": "5"})
    lin = sess._display_linear(_dots())
    P, black = sess._band_radiance()
    radiance = np.stack([black[b] + lin @ P[b] for b in range(len(sess.bands))])
    traced = np.zeros((H, W))
    for b in range(len(sess.bands)):
        sess.scene.set_eta(sess.eta[b])
        sess.scene.set_display(radiance[b])
        traced += sess.scene.render_pixels("camera", None, 16, 7 + b)
    fr, _ = make_fast(sess, FastSettings(n_rings=4, rays_per_psf=1024))
    fast, _ = fr.render_bands(radiance, sess.panel_geometry(), background_radiance=0.0)
    unposed, _ = fr.render_bands(radiance, PanelGeometry(*sess.lcd.shown_size_mm), background_radiance=0.0)
    return traced, fast.sum(0), unposed.sum(0)


def test_fast_and_trace_agree_for_a_yawed_rolled_display(posed):
    traced, fast, _ = posed
    ct, cf = _centroids(traced, traced), _centroids(fast, traced)
    assert len(ct) >= 10
    err = np.hypot(*(ct - cf).T)
    assert err.max() < 0.5  # px at 59.7 um (measured 0.02 px)


def test_the_pose_moves_the_dots(posed):
    """Teeth: ignoring yaw and roll (the old fast path) misplaces the dots by pixels."""
    traced, _, unposed = posed
    err = np.hypot(*(_centroids(traced, traced) - _centroids(unposed, traced)).T)
    assert err.max() > 2.0


def test_panel_local_coordinates_invert_the_pose():
    """A posed panel's corner, projected onto the nominal plane, maps back to the corner (closed form)."""
    p = PanelGeometry(200.0, 100.0, center_x_mm=30.0, center_y_mm=-10.0, yaw_deg=25.0, roll_deg=-40.0)
    ex, ey, _ = p._axes()
    d, pivot = 1000.0, -5.0
    q = np.array([30.0, -10.0, -d]) + 100.0 * ex + 50.0 * ey
    s = (-d - pivot) / (q[2] - pivot)
    u, v = p.local_mm(q[0] * s, q[1] * s, distance_mm=d, pivot_z_mm=pivot)
    assert (float(u), float(v)) == pytest.approx((100.0, 50.0), abs=1e-9)
    hx, hy = p.nominal_half_extent_mm(distance_mm=d, pivot_z_mm=pivot)
    assert hx >= abs(q[0] * s) and hy >= abs(q[1] * s)
    with pytest.raises(ValueError, match="yaw_deg"):
        PanelGeometry(1.0, 1.0, yaw_deg=85.0)
