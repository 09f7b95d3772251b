"""One function per noise source: statistics against their models, explicit generators."""

import numpy as np
import pytest

from simcapture.camera import dark_current_noise, dsnu_map, prnu_map, quantise, read_noise, shot_noise
from simcapture.camera.noise import fixed_pattern_rng

N = 200_000


@pytest.mark.parametrize("mu", [0.5, 3.0, 40.0, 1e4])
def test_shot_noise_is_poisson(mu):
    x = shot_noise(np.full(N, mu), np.random.default_rng(1))
    se = np.sqrt(mu / N)
    assert x.mean() == pytest.approx(mu, abs=5 * se)
    assert x.var() == pytest.approx(mu, rel=5 * np.sqrt(2 / N) + 5 / np.sqrt(N * mu))
    assert np.all(x == np.round(x))  # counts


def test_shot_noise_exact_at_low_counts():
    # exact Poisson, not a Gaussian approximation: P(0) = exp(-mu), and never negative
    x = shot_noise(np.full(N, 0.5), np.random.default_rng(2))
    assert np.mean(x == 0) == pytest.approx(np.exp(-0.5), abs=5 * np.sqrt(0.6 * 0.4 / N))
    assert x.min() >= 0
    with pytest.raises(ValueError, match=">= 0"):
        shot_noise(np.array([-1.0]), np.random.default_rng(0))


def test_dark_current():
    x = dark_current_noise((N,), 30.0, 0.1, np.random.default_rng(3))  # mean 3 e-
    assert x.mean() == pytest.approx(3.0, abs=5 * np.sqrt(3 / N))
    assert x.var() == pytest.approx(3.0, rel=0.03)


def test_read_noise():
    x = read_noise((N,), 2.5, np.random.default_rng(4))
    assert x.mean() == pytest.approx(0.0, abs=5 * 2.5 / np.sqrt(N))
    assert x.std() == pytest.approx(2.5, rel=0.01)


def test_fixed_pattern_maps():
    p = prnu_map((512, 512), 0.01, fixed_pattern_rng(7, "prnu"))
    assert p.mean() == pytest.approx(1.0, abs=1e-4) and p.std() == pytest.approx(0.01, rel=0.02)
    d = dsnu_map((512, 512), 1.5, fixed_pattern_rng(7, "dsnu"))
    assert d.std() == pytest.approx(1.5, rel=0.02)
    np.testing.assert_array_equal(p, prnu_map((512, 512), 0.01, fixed_pattern_rng(7, "prnu")))
    # PRNU and DSNU streams are independent
    assert abs(np.corrcoef(p.ravel(), d.ravel())[0, 1]) < 0.01


def test_generators_required_and_deterministic():
    a = read_noise((10,), 1.0, np.random.default_rng(9))
    b = read_noise((10,), 1.0, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="Generator"):
        read_noise((10,), 1.0, 9)
    with pytest.raises(ValueError, match="Generator"):
        shot_noise(np.ones(3), np.random.RandomState(0))


def test_quantise_half_up_and_variance():
    np.testing.assert_array_equal(quantise([0.49, 0.5, 1.5, 2.51, -0.5]), [0, 1, 2, 3, 0])
    x = np.random.default_rng(5).uniform(0, 100, N)
    assert np.var(quantise(x) - x) == pytest.approx(1 / 12, rel=0.02)
