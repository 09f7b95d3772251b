"""PSF maps and the fast spatially varying image-formation path (``--method fast``).

- :mod:`simcapture.psf.maps`: forward-traced radial PSF maps (throughput, distortion, ray offsets).
- :mod:`simcapture.psf.svconv`: polar-ring PSF interpolation compressed to eigen-PSFs.
- :mod:`simcapture.psf.fast`: display radiance -> film irradiance per band (the renderer's fast path).
"""

from simcapture.psf.fast import FastRenderer, FastSettings, FilmGrid, PanelGeometry, render_bands
from simcapture.psf.maps import PSFMap, PSFMapError, compute_psf_map

__all__ = ["FastRenderer", "FastSettings", "FilmGrid", "PanelGeometry", "render_bands",
           "PSFMap", "PSFMapError", "compute_psf_map"]
