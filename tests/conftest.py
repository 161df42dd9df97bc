"""Fixtures shared by every test folder."""

from __future__ import annotations

import os

import pytest

# before any test module imports Ray (it reads this on import): local test clusters run without token auth
os.environ.setdefault("RAY_AUTH_MODE", "disabled")


@pytest.fixture(scope="session")
def ray_cluster():
    """One local Ray cluster for the whole session (start-up is the slow part); folders serve their own tools."""
    import ray

    from spacetools.toolshed.testing import start_test_cluster

    start_test_cluster()
    yield ray
    ray.shutdown()
