"""Shared pytest set-up: numba's cache in the build area, seeded random generators."""

import numpy as np
import pytest

from runtime.numba_env import configure_numba_cache

configure_numba_cache()


@pytest.fixture
def rng():
    """A seeded generator: every random input in the suite is reproducible."""
    return np.random.default_rng(20261213)
