"""A tiny results folder for the demo tests: two generated splits and tool models trained for a few steps.

The layout is the agreed one (``data/{train,test}/records.parquet``, ``tools/models/{point1,point2,depth}``),
so ``configs/tools/default.yaml`` serves it with ``SPACETOOLS_RESULTS`` pointing here: the demo tests use the
real tool classes and backends, only smaller models.
"""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
TINY_POINTER = {"steps": 12, "batch_size": 8, "image_size": 32, "width": 16, "checkpoint_every": 6}
TINY_DEPTH = {"steps": 12, "batch_size": 4, "image_size": 32, "base_channels": 8, "checkpoint_every": 6}
#: The tools of the default profile the demo tests serve (the teacher's yes/no strategies use these).
DEMO_TOOLS = ("image_ops", "sam2", "depth_estimator", "point1", "point2", "code_executor")


@pytest.fixture(scope="session")
def tiny_results(tmp_path_factory) -> Path:
    """``<tmp>/results`` with ``data/train`` (8 grounding scenes), ``data/test`` (3 scenes, spatial-relation
    yes/no questions) at 64 px, and tiny learned tool models."""
    from spacetools.benchmarks.config import DataConfig
    from spacetools.benchmarks.splits import generate_split
    from spacetools.tools.training.depth import train_depth_model
    from spacetools.tools.training.pointing import train_pointer

    results = tmp_path_factory.mktemp("demo") / "results"
    data = results / "data"
    train = generate_split(DataConfig(image_size=64, splits={"train": 8}, tasks=["grounding"], shard_size=8),
                           "train", data, progress=False)
    generate_split(DataConfig(image_size=64, splits={"test": 3}, tasks=["robospatial_configuration"],
                              shard_size=8), "test", data, progress=False)
    models = results / "tools" / "models"
    for name, architecture in (("point1", "film"), ("point2", "xattn")):
        train_pointer(train, models / name, {**TINY_POINTER, "architecture": architecture}, name=name,
                      progress=False)
    train_depth_model(train, models / "depth", TINY_DEPTH, progress=False)
    return results


@pytest.fixture(scope="session")
def demo_tool_config(tiny_results) -> Path:
    """``configs/tools/default.yaml`` restricted to :data:`DEMO_TOOLS`, its model paths in ``tiny_results``."""
    from spacetools.toolshed.config import expand_variables

    text = expand_variables((REPO / "configs/tools/default.yaml").read_text(),
                            {**os.environ, "SPACETOOLS_RESULTS": str(tiny_results)})
    config = yaml.safe_load(text)
    config["tools"] = {name: spec for name, spec in config["tools"].items() if name in DEMO_TOOLS}
    config["toolshed"]["name"] = "demo-tests"
    path = tiny_results.parent / "demo_tools.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


@pytest.fixture(scope="session")
def demo_toolshed(ray_cluster, demo_tool_config):
    """A served :class:`~spacetools.demo.runs.ToolshedHandle` over the demo tool config (shared by the tests)."""
    from spacetools.demo.runs import ToolshedHandle

    handle = ToolshedHandle(str(demo_tool_config), name="demo-tests")
    handle.start()
    handle.get(timeout_s=240)
    yield handle
    handle.close()
