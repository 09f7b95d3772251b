"""Shared test fixtures.

``mono_variant``: the Mitsuba variant the renderer would use for mono bands on this machine
(llvm_ad_mono here, scalar_rgb where LLVM is unusable), activated for the test.
"""

import os

import pytest

# Tests must not depend on how many threads drjit/torch/BLAS grab on a 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "2")


@pytest.fixture(scope="session")
def mono_variant():
    from simcapture.variants import set_variant

    return set_variant("mono")
