"""Fixtures shared by every test folder."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def ray_cluster():
    """One local Ray cluster for the whole session (start-up is the slow part); folders serve their own tools."""
    import ray

    from spacetools.toolshed.testing import start_test_cluster

    start_test_cluster()
    yield ray
    ray.shutdown()
