import numpy as np
import pytest

from simcapture.optics.surfaces import EvenAsphere, SurfaceDomainError

TABLE1_BACK_3MM = EvenAsphere(-21.399, 0.0, (1.080e-5, -1.828e-8, 2.981e-10, -7.834e-13), "back")
SURFS = [TABLE1_BACK_3MM, EvenAsphere(226.656, 0.0, (1.492e-5, 1.139e-7, -5.886e-10)),
         EvenAsphere(30.0, -1.7, (1e-6, -2e-9)), EvenAsphere(-15.0, 0.5)]


@pytest.mark.parametrize("s", SURFS)
def test_slope_and_curvature_vs_finite_differences(s):
    r = np.linspace(0.1, 11.0, 40)
    h = 1e-5
    fd1 = (s.sag(r + h) - s.sag(r - h)) / (2 * h)
    h2 = 1e-3  # larger step for the 2nd difference: round-off ~ eps |h| / h2^2
    fd2 = (s.sag(r + h2) - 2 * s.sag(r) + s.sag(r - h2)) / h2 ** 2
    np.testing.assert_allclose(s.slope(r), fd1, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(s.sag_second_derivative(r), fd2, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("R", [21.399, -23.164, 5.0])
def test_sphere_closed_form(R):
    s = EvenAsphere(R)
    r = np.linspace(0, 0.99 * abs(R), 50)
    exact = np.sign(R) * (abs(R) - np.sqrt(R * R - r * r))
    np.testing.assert_allclose(s.sag(r), exact, rtol=1e-12, atol=1e-13)
    km, ks = s.curvature(r)
    np.testing.assert_allclose(km, 1 / R, rtol=1e-9)
    np.testing.assert_allclose(ks, 1 / R, rtol=1e-9)
    # normals of a sphere point along the radius (toward the centre for R > 0 in +z orientation)
    x, y = r / np.sqrt(2), r / np.sqrt(2)
    n = s.normal(x, y)
    c = np.array([0, 0, R])
    p = np.stack([x, y, s.sag(r)], axis=-1)
    radial = (c - p) / R
    np.testing.assert_allclose(n, radial, atol=1e-12)


def test_paraboloid_closed_form():
    s = EvenAsphere(10.0, -1.0)
    r = np.linspace(0, 40, 9)  # a paraboloid has no domain limit
    np.testing.assert_allclose(s.sag(r), r * r / 20.0, rtol=1e-13)


def test_stable_near_flat_and_small_r():
    # R = 1e12: sag must be r^2/(2R), not rounding noise
    s = EvenAsphere(1e12)
    assert s.sag(10.0) == pytest.approx(100 / 2e12, rel=1e-12)
    assert EvenAsphere(21.0).sag(1e-8) == pytest.approx(1e-16 / 42.0, rel=1e-12)
    flat = EvenAsphere("inf")
    assert flat.sag(5.0) == 0.0 and np.all(flat.normal(1.0, 2.0) == [0, 0, 1])


def test_domain_error_names_surface_and_radius():
    with pytest.raises(SurfaceDomainError, match=r"'back'.*r = 21\.5.*domain r < 21\.399"):
        TABLE1_BACK_3MM.sag(np.array([1.0, 21.5]))
    with pytest.raises(ValueError, match="non-zero"):
        EvenAsphere(0.0)
    with pytest.raises(ValueError, match="at most 9"):
        EvenAsphere(10.0, 0.0, tuple(range(10)))


def test_ndim_and_unit_normals():
    s = TABLE1_BACK_3MM
    x = np.random.default_rng(0).uniform(-8, 8, (3, 4))
    y = np.random.default_rng(1).uniform(-8, 8, (3, 4))
    n = s.normal(x, y)
    assert n.shape == (3, 4, 3)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, rtol=1e-14)
    assert s.sag(np.zeros((2, 2))).shape == (2, 2)


def test_flip():
    f = TABLE1_BACK_3MM.flipped()
    r = np.linspace(0, 11, 12)
    np.testing.assert_allclose(f.sag(r), -TABLE1_BACK_3MM.sag(r), rtol=0, atol=0)
