"""Tiny policies, images and a Toolshed (real tools plus a slow pointer) for the training tests."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest

TESTING = "spacetools.toolshed.testing"
SLOW_LATENCY_S = 1.0

TRAIN_TOOLS = {
    "toolshed": {"name": "test-train", "default_timeout_s": 60},
    "tools": {
        "point1": {"class": f"{TESTING}:LatencyPointer", "init": {"latency_s": 0.02}, "resources": {"num_cpus": 0}},
        "point2": {"class": f"{TESTING}:LatencyPointer", "init": {"latency_s": 0.02}, "resources": {"num_cpus": 0}},
        "slow_pointer": {"class": f"{TESTING}:LatencyPointer", "init": {"latency_s": SLOW_LATENCY_S},
                         "num_actors": 4, "resources": {"num_cpus": 0}, "cache": False},
        "image_ops": {"class": "spacetools.tools.image_ops:ImageOps", "resources": {"num_cpus": 0}},
    },
}


@pytest.fixture(scope="session")
def tiny_policy_dir(tmp_path_factory):
    """A saved tiny random-init Qwen2.5-VL (an HF dir, as every variant's start is)."""
    from spacetools.policy.testing import save_tiny_policy

    return str(save_tiny_policy(tmp_path_factory.mktemp("policy") / "tiny", max_length=2048))


@pytest.fixture()
def tiny_policy(tiny_policy_dir):
    from spacetools.policy import load_policy

    return load_policy(tiny_policy_dir)


@pytest.fixture(scope="session")
def scene_image():
    from spacetools.toolshed.testing import make_scene_image

    return make_scene_image(0, width=112, height=112)


@pytest.fixture(scope="session")
def toolshed():
    from spacetools.toolshed import serve
    from spacetools.toolshed.testing import start_test_cluster

    start_test_cluster()
    shed = serve(TRAIN_TOOLS, detached=False, replace=True)
    yield shed
    shed.stop()


@pytest.fixture(scope="session")
def tool_dialogue():
    """Builds a two-turn tool dialogue (images in the user and the tool turn)."""
    return _tool_dialogue


def _tool_dialogue(image, question="Where is the mug?", answer="(0.5, 0.5)"):
    """A two-turn tool dialogue with an image in the user turn and one in the tool turn."""
    call = '{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "mug"}}'
    return [
        {"role": "system", "content": "You are a spatial reasoning assistant."},
        {"role": "user", "content": [{"type": "image", "image": image}, {"type": "text", "text": question}]},
        {"role": "assistant", "content": f"<think>point at it</think><tool_call>{call}</tool_call>"},
        {"role": "tool", "name": "point1.detect_one", "content": [{"type": "text", "text": "TOOLTEXT (0.5, 0.5)"},
                                                                  {"type": "image", "image": image}]},
        {"role": "assistant", "content": f"<think>done</think><answer>{answer}</answer>"},
    ]
