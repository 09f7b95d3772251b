"""Continuous dispersion: each sample refracts at its own wavelength (issue "Capture fidelity", item 1).

One lit display texel through the folded 3 mm lens at the native 5.97 um pitch. Reference: the sum over
1 nm sub-bands, each at its own centre IOR and weighted by the display white in it (the sampling density
of the continuous mode), rendered as one pass whose samples pick their sub-band with the white-weighted
probabilities: an eta table that is constant across each 1 nm sub-band, built here from the sub-band
centres and the PMMA formula. It uses the same random numbers as the continuous render (common random
numbers: their difference is the dispersion model, nearly noise-free). The blue band is where PMMA
disperses most (0.004 over 30 nm): there the one-index band mode is visibly off, and the continuous mode
is not. A renderer that ignored the per-sample IOR would make all three equal and fail the band-mode check.
"""

import numpy as np
import pytest

N = 21  # film pixels (native pitch): a 125 um crop around the axis
K = 4   # independent batches for the error bars
SPP = 1 << 14


@pytest.fixture(scope="module")
def point_psfs():
    from simcapture.display import display_spectra
    from simcapture.render import CaptureSession
    from simcapture.spectral import band_inverse_cdf

    sess = CaptureSession("scenes/lcd.xml", {
        "resolution": f"{N}x{N}", "film_width": str(N * 0.00597), "texture": "native", "bands": "430:640:7",
        "gt_spp": "1", "spp": "16", "display_x": str(0.5 * 0.1845), "display_y": str(0.5 * 0.1845)})
    assert sess.params.dispersion == "continuous"
    tw, th = sess.plan.display["texture_px"]
    tex = np.zeros((th, tw), np.float32)
    tex[th // 2, tw // 2] = 1.0
    sess.scene.set_display(tex)
    spec = display_spectra(sess.lcd)
    white_tab = (spec.wavelength_nm, spec.white)
    out = {}
    for b in (0, len(sess.bands) - 1):      # 430-460 nm and 610-640 nm
        lo, hi = sess.bands.edges_nm[b]
        sess.set_band_ior(b, batch=0, batches=1, seed=0)
        pilot = sess.scene.render_pixels("camera", None, 1024, 5)
        r0, c0 = np.unravel_index(np.argmax(pilot), pilot.shape)
        rr, cc = np.mgrid[r0 - 3:r0 + 4, c0 - 3:c0 + 4]
        px = (rr * N + cc).ravel()
        cont = np.array([sess.scene.render_pixels("camera", px, SPP, 11 + k) for k in range(K)])
        lam_u = band_inverse_cdf(white_tab, float(lo), float(hi), n=4096)
        lam_q = lo + np.minimum(np.floor(lam_u - lo), hi - lo - 1) + 0.5        # the 1 nm sub-band centre
        sess.scene.set_eta_table(sess.plan.lens.relative_index(lam_q))
        ref = np.array([sess.scene.render_pixels("camera", px, SPP, 11 + k) for k in range(K)])
        sess.scene.set_eta(sess.eta[b])
        band = np.array([sess.scene.render_pixels("camera", px, SPP, 11 + k) for k in range(K)])
        out[float(lo)] = {"cont": cont, "band": band, "ref": ref, "peak": (r0, c0), "win": (rr, cc)}
    return out


def _measures(a, peak, win):
    r0, c0 = peak
    rr, cc = win
    e1 = a[:, r0 - 1:r0 + 2, c0 - 1:c0 + 2].sum(axis=(1, 2))    # within 1 px of the peak pixel
    e2 = a[:, r0 - 2:r0 + 3, c0 - 2:c0 + 3].sum(axis=(1, 2))    # within 2 px
    w = a[:, rr, cc]
    cy, cx = (w * rr).sum(axis=(1, 2)) / w.sum(axis=(1, 2)), (w * cc).sum(axis=(1, 2)) / w.sum(axis=(1, 2))
    return {k: (v.mean(), v.std(ddof=1) / np.sqrt(len(v))) for k, v in (("e1", e1), ("e2", e2), ("cy", cy), ("cx", cx))}


@pytest.mark.parametrize("lo", [430.0, 610.0])
def test_continuous_dispersion_matches_1nm_subbands(point_psfs, lo):
    d = point_psfs[lo]
    got, ref, band = (_measures(d[k], d["peak"], d["win"]) for k in ("cont", "ref", "band"))
    diff = _measures(d["cont"] - d["ref"] + d["ref"].mean(axis=0), d["peak"], d["win"])  # paired spread
    print(f"\n{lo:.0f} nm band: E1 cont/ref {got['e1'][0] / ref['e1'][0]:.4f}, band/ref {band['e1'][0] / ref['e1'][0]:.4f}; "
          f"E2 cont/ref {got['e2'][0] / ref['e2'][0]:.4f}, band/ref {band['e2'][0] / ref['e2'][0]:.4f}; "
          f"centroid cont-ref {got['cy'][0] - ref['cy'][0]:+.3f}, {got['cx'][0] - ref['cx'][0]:+.3f} px")
    for k in ("e1", "e2"):
        assert got[k][0] == pytest.approx(ref[k][0], rel=0.03)
        assert diff[k][1] < 0.01 * ref[k][0]   # the paired comparison resolves 3 %
    for k in ("cy", "cx"):
        assert got[k][0] == pytest.approx(ref[k][0], abs=0.1)


def test_band_mode_shows_the_bias_in_blue(point_psfs):
    """The one-index mode puts ~8 % too much energy into the blue peak (measured: band/ref 1.08)."""
    d = point_psfs[430.0]
    band, ref = (_measures(d[k], d["peak"], d["win"]) for k in ("band", "ref"))
    assert band["e1"][0] / ref["e1"][0] > 1.04
