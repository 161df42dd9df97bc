"""A tiny generated split, tiny trained tool models and one Toolshed (every tool + mock_robot) for the teacher tests."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest

TINY_DEPTH = {"steps": 6, "batch_size": 4, "image_size": 32, "base_channels": 8, "checkpoint_every": 50}
TINY_POINTER = {"steps": 6, "batch_size": 8, "image_size": 32, "width": 16, "checkpoint_every": 50}


@pytest.fixture(scope="session")
def split(tmp_path_factory):
    """A train split of 12 scenes at 96 px with every task, written as the data stage writes it."""
    from spacetools.benchmarks.config import DataConfig
    from spacetools.benchmarks.splits import generate_split

    root = tmp_path_factory.mktemp("data")
    config = DataConfig(image_size=96, splits={"train": 12}, shard_size=12)
    return generate_split(config, "train", root, progress=False)


@pytest.fixture(scope="session")
def tool_models(split, tmp_path_factory):
    from spacetools.tools.training.depth import train_depth_model
    from spacetools.tools.training.pointing import train_pointer

    root = tmp_path_factory.mktemp("models")
    train_depth_model(split, root / "depth", TINY_DEPTH, progress=False)
    for name, architecture in (("point1", "film"), ("point2", "xattn")):
        train_pointer(split, root / name, {**TINY_POINTER, "architecture": architecture}, name=name, progress=False)
    return root


@pytest.fixture(scope="session")
def tool_config(tool_models, tmp_path_factory):
    """configs/tools/default.yaml with the tiny models (a file, as the CLI takes it)."""
    from pathlib import Path

    text = Path("configs/tools/default.yaml").read_text().replace("${SPACETOOLS_RESULTS:-results}/tools/models",
                                                                 str(tool_models))
    path = tmp_path_factory.mktemp("tools") / "tools.yaml"
    path.write_text(text.replace("name: default", "name: test-teachers"))
    return str(path)


@pytest.fixture(scope="session")
def ray_cluster():
    import ray

    from spacetools.toolshed.testing import start_test_cluster

    start_test_cluster()
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def toolshed(ray_cluster, tool_config):
    from spacetools.teachers.mock_robot import robot_tool_config
    from spacetools.toolshed import serve

    config = robot_tool_config(tool_config)
    config["toolshed"]["name"] = "test-teachers"
    shed = serve(config, detached=False, replace=True)
    yield shed
    shed.stop()


@pytest.fixture(scope="session")
def profile(tmp_path_factory):
    from spacetools.config import load_profile

    return load_profile("configs/smoke.yaml")
