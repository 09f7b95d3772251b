"""Camera: spectral sensitivities, EMVA-1288 raw sensor model, Bayer CFA helpers, minimal ISP.

Pure numpy; this package's ``__init__`` imports no Mitsuba. The film-plane Mitsuba sensor plugin lives
in :mod:`simcapture.camera.filmplane` and is imported explicitly by the renderer.

Typical use::

    import numpy as np
    from simcapture.camera import get_sensor, compute_raw, NoiseSwitches
    cfg = get_sensor("sony_ilce7m2")                      # ISO 50, 1/30 s, 14-bit, black 512, RGGB
    out = compute_raw(E_film, bands, cfg, np.random.default_rng(seed))  # E_film: (B, H, W) W/m^2/nm
    out.raw_dn                                             # (H, W) float32 DN
"""

from .bayer import BAYER_PATTERNS, cfa_index, cfa_masks, channel_means, mosaic, pattern_at
from .noise import dark_current_noise, dsnu_map, prnu_map, quantise, read_noise, shot_noise
from .sensitivities import (CAMERA_SENSITIVITIES, DEFAULT_CAMERA_SENSITIVITY, DEFAULT_PEAK_QE, CameraSensitivity,
                            band_qe, get_camera_sensitivity)
from .sensor import (DATA_SENSORS, SENSOR_PRESETS, NoiseSwitches, SensorConfig, SensorOutput, band_electrons,
                     compute_raw, compute_raw_from_electrons, display_band_qe, expected_electrons, expected_raw,
                     expected_raw_from_electrons, get_sensor, photons_per_pixel, select_display_bands,
                     sensor_band_qe)

__all__ = [
    "BAYER_PATTERNS", "cfa_index", "cfa_masks", "channel_means", "mosaic", "pattern_at",
    "dark_current_noise", "dsnu_map", "prnu_map", "quantise", "read_noise", "shot_noise",
    "CAMERA_SENSITIVITIES", "DEFAULT_CAMERA_SENSITIVITY", "DEFAULT_PEAK_QE", "CameraSensitivity", "band_qe",
    "get_camera_sensitivity",
    "DATA_SENSORS", "SENSOR_PRESETS", "NoiseSwitches", "SensorConfig", "SensorOutput", "band_electrons",
    "compute_raw", "compute_raw_from_electrons", "display_band_qe", "select_display_bands", "expected_electrons",
    "expected_raw", "expected_raw_from_electrons", "get_sensor", "photons_per_pixel", "sensor_band_qe",
]
