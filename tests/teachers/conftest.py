"""A tiny generated split, tiny trained tool models and one Toolshed (every tool + mock_robot) for the teacher tests."""

from __future__ import annotations

import json
import os
from pathlib import Path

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


def write_tool_config(tool_models, path, name: str) -> str:
    """configs/tools/default.yaml with the tiny models, served under Toolshed name ``name``; returns the path.

    Code that serves (and stops) its own Toolshed from a file needs a name of its own, so that it does not
    replace the session's ``toolshed``."""
    text = Path("configs/tools/default.yaml").read_text().replace("${SPACETOOLS_RESULTS:-results}/tools/models",
                                                                 str(tool_models))
    Path(path).write_text(text.replace("name: default", f"name: {name}"))
    return str(path)


@pytest.fixture(scope="session")
def tool_config(tool_models, tmp_path_factory):
    """configs/tools/default.yaml with the tiny models (a file, as the CLI takes it)."""
    return write_tool_config(tool_models, tmp_path_factory.mktemp("tools") / "tools.yaml", "test-teachers")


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


# ----------------------------------------------------------------------------------- a killed, resumed collection
def _engine_factory(toolshed, policy, config):
    from spacetools.agent.rollout import RolloutEngine

    return lambda writer: RolloutEngine(policy, toolshed, config, writer=writer)


def _tasks_for(split, system):
    from spacetools.agent.rollout import RolloutTask

    root = str(Path(split).parent)
    return lambda chunk: [RolloutTask.from_record(r, system, root=root) for r in chunk]


class _Killed(BaseException):
    """Stands for a SIGKILL: not an Exception, so nothing in the loop catches it."""


class _DiesAfter:
    """The scripted teacher, killed at its first generation call once ``written`` attempts are on disk.

    Counting written attempts rather than calls keeps the kill midway however slow the tools are: under load a
    call advances fewer conversations, and a fixed number of calls could end before any attempt was written.
    """

    concurrent = False

    def __init__(self, teacher, attempts: Path, written: int):
        self.teacher, self.attempts, self.written, self.name = teacher, attempts, written, teacher.name

    def generate(self, conversations, max_new_tokens=None):
        if self.attempts.exists() and len(self.attempts.read_text().splitlines()) >= self.written:
            raise _Killed()
        return self.teacher.generate(conversations, max_new_tokens)


@pytest.fixture(scope="session")
def collected(split, toolshed, profile, tmp_path_factory):
    """Collect on the tiny split, kill it midway (and tear the last line), resume; returns (out, stats, records)."""
    import dataclasses

    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.agent.rollout import RolloutConfig
    from spacetools.benchmarks import read_records
    from spacetools.teachers.collect import collect
    from spacetools.teachers.scripted import ScriptedTeacher

    records = read_records(split)
    out = tmp_path_factory.mktemp("universal")
    config = dataclasses.replace(profile.traces, workers=6, max_attempts_factor=3.0)
    system = profile_system_prompt(profile, toolshed, "stage2_irl")
    rollout = RolloutConfig(max_turns=6)
    teacher = ScriptedTeacher(seed=0)
    attempts = out / "attempts" / "trajectories.jsonl"
    dying = _DiesAfter(teacher, attempts, written=4)
    with pytest.raises(_Killed):
        collect(_engine_factory(toolshed, dying, rollout), _tasks_for(split, system), records, out, config,
                target=33, progress=False)
    before = [json.loads(line)["id"] for line in attempts.read_text().splitlines()]
    assert before, "the killed run wrote nothing"
    with open(attempts, "a") as handle:  # a write torn by the kill
        handle.write('{"id": "torn", "question": ')
    stats = collect(_engine_factory(toolshed, teacher, rollout), _tasks_for(split, system), records, out, config,
                    target=33, progress=False)
    return out, stats, records, before, system
