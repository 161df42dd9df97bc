"""Shared fixtures of the evaluation tests: a small generated split, a Ray cluster and a Toolshed."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest

#: Real served tools for tool-mode evaluations: a latency-bound pointer, classical SAM2 and image ops.
EVAL_TOOLS = {
    "toolshed": {"name": "test-eval", "default_timeout_s": 60},
    "tools": {
        "point1": {"class": "spacetools.toolshed.testing:LatencyPointer", "init": {"latency_s": 0.01},
                   "resources": {"num_cpus": 0}},
        "sam2": {"class": "spacetools.tools.sam2:SAM2", "init": {"backend": "classical"},
                 "resources": {"num_cpus": 0}},
        "image_ops": {"class": "spacetools.tools.image_ops:ImageOps", "resources": {"num_cpus": 0}},
    },
}


@pytest.fixture(scope="session")
def split_dir(tmp_path_factory):
    """A generated test split (3 scenes at 96 px, every task), as the data stage writes it."""
    from spacetools.benchmarks.config import DataConfig
    from spacetools.benchmarks.splits import generate_split

    root = tmp_path_factory.mktemp("data")
    config = DataConfig.from_dict({"image_size": 96, "splits": {"test": 3}, "shard_size": 4})
    return generate_split(config, "test", root, progress=False).parent


@pytest.fixture(scope="session")
def records(split_dir):
    from spacetools.benchmarks.schema import read_records

    return read_records(split_dir / "records.parquet")


@pytest.fixture(scope="session")
def profile():
    from spacetools.config import load_profile

    return load_profile("configs/smoke.yaml")


@pytest.fixture(scope="session")
def eval_toolshed():
    import ray

    from spacetools.toolshed import serve
    from spacetools.toolshed.testing import start_test_cluster

    started_here = start_test_cluster()
    shed = serve(EVAL_TOOLS, detached=False, replace=True)
    yield shed
    if ray.is_initialized():
        shed.stop()
        if started_here:
            ray.shutdown()
