import os
import tempfile

import numpy as np
import pytest

# keep the code-generation cache of the test run out of the user's cache
_CACHE = os.path.join(tempfile.gettempdir(), "deepc_cache_tests")
os.environ.setdefault("DEEPC_CASADI_CACHE", _CACHE)


@pytest.fixture(scope="session")
def paper_data():
    """The paper's data set: paper_lti, u ~ N(0, 1e-3), output noise N(0, 1e-6), T = 600."""
    from plants import GaussianNoise, collect_data, paper_lti

    plant = paper_lti()
    u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
    return plant, u, y


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
