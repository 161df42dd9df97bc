"""One Ray cluster and one Toolshed (real tools plus a deliberately slow pointer) for the agent tests."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest

TESTING = "spacetools.toolshed.testing"
SLOW_LATENCY_S = 1.5
FAST_LATENCY_S = 0.05

AGENT_CONFIG = {
    "toolshed": {"name": "test-agent", "default_timeout_s": 60},
    "tools": {
        "point1": {"class": f"{TESTING}:LatencyPointer", "init": {"latency_s": FAST_LATENCY_S}, "num_actors": 2,
                   "resources": {"num_cpus": 0}},
        "point2": {"class": f"{TESTING}:LatencyPointer", "init": {"latency_s": FAST_LATENCY_S},
                   "resources": {"num_cpus": 0}},
        "slow_pointer": {"class": f"{TESTING}:LatencyPointer", "init": {"latency_s": SLOW_LATENCY_S},
                         "num_actors": 4, "resources": {"num_cpus": 0}, "cache": False},
        "sam2": {"class": "spacetools.tools.sam2:SAM2", "init": {"backend": "classical"},
                 "resources": {"num_cpus": 0}},
        "image_ops": {"class": "spacetools.tools.image_ops:ImageOps", "resources": {"num_cpus": 0}},
        "echo": {"class": f"{TESTING}:Echo", "resources": {"num_cpus": 0}},
    },
}


@pytest.fixture(scope="session")
def toolshed(ray_cluster):
    from spacetools.toolshed.testing import served_toolshed

    with served_toolshed(AGENT_CONFIG) as shed:
        yield shed


@pytest.fixture(scope="session")
def scene_image():
    from spacetools.toolshed.testing import make_scene_image

    return make_scene_image(0, width=128, height=96)


@pytest.fixture(scope="session")
def tiny_policy():
    """(model, processor) of a tiny random-init Qwen2.5-VL built with spacetools.policy."""
    from spacetools.policy.testing import tiny_policy as build_tiny

    model, processor = build_tiny(max_length=1024)
    return model.eval(), processor
