"""Shared episodes for the robot-study tests (built once per session: ~0.05 s each)."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest


@pytest.fixture(scope="session")
def study_tools():
    """The runner tests' tools: Toolshed's test pointer as point1, classical SAM2, image ops, grasps.

    ``study_tool_config(study_tools, name=...)`` adds the pybullet robot and names the Toolshed.
    """
    return {
        "toolshed": {"default_timeout_s": 120},
        "tools": {
            "point1": {"class": "spacetools.toolshed.testing:LatencyPointer", "init": {"latency_s": 0.0},
                       "resources": {"num_cpus": 0}},
            "sam2": {"class": "spacetools.tools.sam2:SAM2", "init": {"backend": "classical"},
                     "resources": {"num_cpus": 0}},
            "image_ops": {"class": "spacetools.tools.image_ops:ImageOps", "resources": {"num_cpus": 0}},
            "grasp_generator": {"class": "spacetools.tools.grasp_generator:GraspGenerator",
                                "resources": {"num_cpus": 0}},
        },
    }


@pytest.fixture(scope="session")
def episodes():
    """Seed 0 of every task, by task id."""
    from spacetools.robot_study.tasks import iter_episodes, task_ids

    return {episode.task.task_id: episode for episode in iter_episodes(task_ids(), [0])}
