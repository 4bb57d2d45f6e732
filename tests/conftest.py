"""Shared fixtures."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest

# the compiled bisection backend's cache (cisopt.projection.cbackend): one per test run, so
# the tests never write into the user's ~/.cache; worker processes inherit it
os.environ.setdefault("CISOPT_CACHE", tempfile.mkdtemp(prefix="cisopt-test-cache-"))


@pytest.fixture(scope="session")
def random_ops() -> np.ndarray:
    """5,000 uniformly random operating points over the full box."""
    rng = np.random.default_rng(20261213)
    n = 5000
    return np.column_stack(
        [rng.uniform(100, 200, n), rng.uniform(-20, 20, n), rng.uniform(-20, 20, n)]
    )
