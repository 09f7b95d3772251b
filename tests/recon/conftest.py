"""Fixtures for the recon tests: small synthetic capture sets in the dataset layout (written by
recon.synthetic through the real writer, read back by the real reader)."""

import os
import warnings

import pytest
import torch



@pytest.fixture(autouse=True)
def _torch_threads():
    """1 torch thread in the recon tests (many small tensor ops: a second thread mostly spin-waits on a
    busy 2-core machine); RECON_TEST_THREADS overrides. Restored afterwards for other packages' tests."""
    before = torch.get_num_threads()
    torch.set_num_threads(int(os.environ.get("RECON_TEST_THREADS", "1")))
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def small_set(tmp_path_factory):
    """6 train / 3 test frames of 64² (fast tests)."""
    from recon.synthetic import SyntheticConfig, make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("small"), SyntheticConfig(n_train=6, n_test=3, size_px=64, seed=3))


@pytest.fixture(scope="session")
def must_show_set(tmp_path_factory):
    """The must-show set: 32 train / 8 test frames of 128²."""
    from recon.synthetic import SyntheticConfig, make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("mustshow"), SyntheticConfig(n_train=32, n_test=8, size_px=128, seed=0))


@pytest.fixture(autouse=True)
def _quiet_vgg():
    from recon.models import VGGWeightsWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", VGGWeightsWarning)
        yield
