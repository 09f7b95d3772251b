"""Fixtures of the PSF tests (the analytic lens lives in analytic_lenses.py)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from analytic_lenses import ThinLens  # noqa: E402


@pytest.fixture
def thin_lens():
    return ThinLens(focal_length_mm=44.0, aperture_radius_mm=4.0)
