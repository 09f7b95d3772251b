"""No light is culled: the one geometric bound left (the film-plane camera's exit-aperture disc) is conservative."""

import math

import numpy as np
import pytest

from simcapture.render.params import resolve_params


@pytest.mark.parametrize("lens", ["peng2019_3mm_folded", "peng2019_10mm_folded"])
def test_every_ray_that_reaches_the_film_crosses_the_exit_disc(lens):
    """Rays from display points out to 30 deg, through the stop, traced by the numpy tracer: each one
    that lands on the film crosses the plane of the exit-aperture disc inside it (the camera samples
    only that disc, so a ray outside would be light the render never sees)."""
    from simcapture.optics.focus import field_rays
    from simcapture.optics.trace import trace_rays
    from simcapture.render.scene import plan_scene

    plan = plan_scene(resolve_params("scenes/lcd.xml", {"lens": lens}))
    fw, fh = plan.params.film_size_mm
    z_ap, r_ap = plan.aperture_z_mm, plan.aperture_diameter_mm / 2
    worst, landed = 0.0, 0
    for field in np.linspace(0.0, 30.0, 13):
        o, d, _ = field_rays(plan.lens, float(field), plan.params.display_distance_mm, 4000, seed=int(field))
        res = trace_rays(plan.lens, o, d, 550.0)
        film = res.at_z(plan.sensor_z_mm)
        on = res.alive & (res.weight > 0) & (np.abs(film[:, 0]) <= fw / 2) & (np.abs(film[:, 1]) <= fh / 2)
        landed += int(on.sum())
        r = np.hypot(*res.at_z(z_ap)[on].T)
        worst = max(worst, float(r.max()) if r.size else 0.0)
    assert landed > 10_000
    assert worst <= r_ap  # the disc holds every ray that reaches the film
    assert worst > 0.7 * r_ap  # and the check reaches the rim (the bound is not vacuous)


def test_whole_film_is_traced_and_whole_panel_uploaded(tmp_path):
    """Structure: a capture renders every film pixel (no pre-pass mask) and uploads every texel."""
    from simcapture.render.session import CaptureSession

    sess = CaptureSession("scenes/lcd.xml", {"resolution": "24x16", "film_width": "35.82", "spp": "2",
                                             "gt_spp": "1", "bands": "520:580:30"})
    seen = {}
    real = sess.scene.render_pixels

    def spy(sensor_id, pixels, spp, seed, **kw):
        seen.setdefault(sensor_id, []).append(pixels)
        return real(sensor_id, pixels, spp, seed, **kw)

    sess.scene.render_pixels = spy
    uploads = []
    real_set = sess.scene.set_display
    sess.scene.set_display = lambda a: (uploads.append(np.shape(a)), real_set(a))[1]
    sess.capture("skimage:astronaut", out_dir=tmp_path)
    assert seen["camera"] and all(px is None for px in seen["camera"])
    tw, th = sess.plan.display["texture_px"]
    assert uploads and all(s == (th, tw) for s in uploads)
    assert not sess.plan.display["culled"]
    assert math.isclose(sess.plan.display["half_size_mm"][0], sess.lcd.shown_size_mm[0] / 2)
