"""Shared tolerances and small analytic lenses for the numerical-stability suite."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "psf"))
from analytic_lenses import ThinLens, ThinTrace  # noqa: E402,F401  (the analytic thin lens of tests/psf)


@pytest.fixture
def thin_lens():
    return ThinLens(focal_length_mm=44.0, aperture_radius_mm=4.0)
