"""Shared fixtures."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="session")
def random_ops() -> np.ndarray:
    """5,000 uniformly random operating points over the full box."""
    rng = np.random.default_rng(20261213)
    n = 5000
    return np.column_stack(
        [rng.uniform(100, 200, n), rng.uniform(-20, 20, n), rng.uniform(-20, 20, n)]
    )
