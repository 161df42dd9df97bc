"""One Ray cluster and one Toolshed for the whole toolshed test session (start-up is the slow part)."""

from __future__ import annotations

import sys

import pytest

TESTING = "spacetools.toolshed.testing"

MAIN_CONFIG = {
    "toolshed": {"name": "test-main", "default_timeout_s": 60},
    "tools": {
        "echo": {"class": f"{TESTING}:Echo", "num_actors": 2},
        "pointer": {"class": f"{TESTING}:LatencyPointer", "init": {"latency_s": 0.2}, "num_actors": 3},
        "depth": {"class": f"{TESTING}:DepthLike"},
        "segmenter": {"class": f"{TESTING}:RegionSegmenter"},
        "image_ops": {"class": f"{TESTING}:ImageOps"},
        "pointcloud": {"class": f"{TESTING}:PointCloudOps", "cache": False},
        "flaky": {"class": f"{TESTING}:Flaky", "num_actors": 2},
        "single": {"class": f"{TESTING}:Flaky", "num_actors": 1},
        "batcher": {"class": f"{TESTING}:BatchSquare"},
        "counter": {"class": f"{TESTING}:CountingSquare", "init": {"delay_s": 0.2}},
        "isolated": {
            "class": f"{TESTING}:Flaky",
            # An existing interpreter (here: this one) and extra environment, as for clashing dependencies.
            "runtime_env": {
                "env_vars": {"SPACETOOLS_MARKER": "isolated-env"},
                "py_executable": sys.executable,
            },
            "placement_group": {"strategy": "PACK"},
        },
    },
}


@pytest.fixture(scope="session")
def toolshed(ray_cluster):
    from spacetools.toolshed.testing import served_toolshed

    with served_toolshed(MAIN_CONFIG) as shed:
        yield shed


@pytest.fixture(scope="session")
def scene_image():
    from spacetools.toolshed.testing import make_scene_image

    return make_scene_image(0)
