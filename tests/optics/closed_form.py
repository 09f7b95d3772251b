"""Closed-form paraxial references for the optics tests (written apart from :mod:`simcapture.optics.paraxial`).

A refracting vertex has the power ``φ = (n' - n) c`` (aspheric terms and the Fresnel fold add no
paraxial power: the fold keeps the base asphere's vertex); a diffractive surface of design focal length
``f``, used at its design wavelength in order ``m``, has ``φ = m / f``.

``SULTANOVA_PMMA_N``: published PMMA indices (Sultanova et al. 2009, as quoted in DESIGN.md), 4 decimals.
"""

import numpy as np

SULTANOVA_PMMA_N = {486.1: 1.4971, 546.1: 1.4928, 587.6: 1.4906, 656.3: 1.4879}


def thick_lens_efl(c1: float, c2: float, t: float, n: float) -> float:
    """Lensmaker's equation of a thick singlet in air: ``1/f = (n-1)(c1 - c2) + (n-1)² t c1 c2 / n``."""
    return 1.0 / ((n - 1) * (c1 - c2) + (n - 1) ** 2 * t * c1 * c2 / n)


def surface_power(s, lam: float) -> float:
    g = s.geometry
    if hasattr(g, "kick"):  # diffractive: the phase of an ideal lens
        return g.order / g.focal_length_mm
    base = getattr(g, "base", g)  # Fresnel fold: the base asphere's vertex curvature
    return float(s.material_after.n(lam) - s.material_before.n(lam)) * float(base.c)


def ynu_efl(lens, lam: float) -> float:
    """EFL by a paraxial marginal-ray trace: ``(n u)' = n u - y φ``, ``y += t (n u)' / n'``; ``f = -y₁ / (n u)_last``."""
    y, nu = 1.0, 0.0
    surfs = lens.surfaces
    for i, s in enumerate(surfs):
        nu -= y * surface_power(s, lam)
        if i + 1 < len(surfs):
            y += (surfs[i + 1].z_vertex_mm - s.z_vertex_mm) * nu / float(np.asarray(s.material_after.n(lam)))
    return -1.0 / nu


def chief_ray_scale(lens, lam: float, film_z_mm: float, stop_z_mm: float = 0.0) -> float:
    """``dy/d tanθ`` on the film of the paraxial chief ray through the stop centre (stop at a vertex).

    The chief ray leaves the stop with ``y = 0``, ``n u = tanθ`` (in air) and is traced to ``film_z_mm``.
    """
    surfs = lens.surfaces
    i0 = [round(s.z_vertex_mm, 9) for s in surfs].index(round(stop_z_mm, 9))
    y, nu = 0.0, 1.0
    for i in range(i0, len(surfs)):
        s = surfs[i]
        nu -= y * surface_power(s, lam)
        z_next = surfs[i + 1].z_vertex_mm if i + 1 < len(surfs) else film_z_mm
        y += (z_next - s.z_vertex_mm) * nu / float(np.asarray(s.material_after.n(lam)))
    return y
