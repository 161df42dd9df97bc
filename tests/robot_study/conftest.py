"""Shared episodes for the robot-study tests (built once per session: ~0.05 s each)."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest


@pytest.fixture(scope="session")
def episodes():
    """Seed 0 of every task, by task id."""
    from spacetools.robot_study.tasks import iter_episodes, task_ids

    return {episode.task.task_id: episode for episode in iter_episodes(task_ids(), [0])}
