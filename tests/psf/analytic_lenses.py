"""An independent analytic lens for the PSF tests: an aberration-free thin lens (paraxial-exact).

A ray reaching the lens plane z = 0 at height (x, y) leaves with its slopes changed by -x/f, -y/f, so
every ray from a point at distance d meets at the Gaussian conjugate s' = 1/(1/f - 1/d). Rays beyond
the aperture radius are clipped (weight 0). Nothing here comes from simcapture.optics.
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class ThinTrace:
    positions: np.ndarray
    directions: np.ndarray
    weight: np.ndarray
    alive: np.ndarray
    tir: np.ndarray
    clipped: np.ndarray


@dataclass
class Stop:
    z_mm: float
    diameter_mm: float


@dataclass
class ThinLens:
    focal_length_mm: float
    aperture_radius_mm: float
    name: str = "thin_test_lens"
    surfaces: tuple = ()

    @property
    def stop(self):
        return Stop(0.0, 2 * self.aperture_radius_mm)

    def conjugate_mm(self, d_mm):
        return 1.0 / (1.0 / self.focal_length_mm - 1.0 / d_mm)

    def trace(self, lens, origins, directions, wavelength_nm):
        o = np.asarray(origins, float)
        d = np.asarray(directions, float)
        t = -o[:, 2] / d[:, 2]
        p = o + t[:, None] * d
        sx = d[:, 0] / d[:, 2] - p[:, 0] / self.focal_length_mm
        sy = d[:, 1] / d[:, 2] - p[:, 1] / self.focal_length_mm
        nd = np.stack([sx, sy, np.ones_like(sx)], axis=1)
        nd /= np.linalg.norm(nd, axis=1)[:, None]
        alive = np.hypot(p[:, 0], p[:, 1]) <= self.aperture_radius_mm
        return ThinTrace(p, nd, alive.astype(float), alive, np.zeros_like(alive), ~alive)


