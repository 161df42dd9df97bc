"""Mock-robot teaching traces: pick and pick-and-place tasks on our scenes, solved with the `mock_robot` tools.

The paper collects ~500 such traces with its universal teacher and a mock robot that always succeeds on valid
calls; here tasks come from the generated *training* scenes (an unambiguously named object to pick, and for
placing an anchor and a side), never from the robot study's 20 evaluation tasks (the paper keeps its robot and
its tasks unseen in training). What is shared with the study is one source of truth: instructions are worded in
its grammar (``robot_study.scripted.RELATIONS``, "Pick up X and place it left of Y.") and solved by its
perceive-then-act teacher (``ScriptedRobotTeacher(robot="mock_robot")``), so SFT teaches the very call pattern
the study evaluates. The environment loads the scene into each session before the model acts, and a trace is
kept only when the grasp landed on the named object and the placement (2D point or projected 3D point) on free
table on the asked side (checked against the scene's instance mask, after the fact: the teacher never sees it).
"""

from __future__ import annotations

import json
import random
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MockRobotEngine", "RobotTask", "make_robot_tasks", "make_teacher", "relation_words", "robot_success",
           "robot_tool_config"]

SIDES = ("left", "right", "front", "behind")


def relation_words(side: str) -> str:
    """The robot study's wording of a place relation (its parser reads it back).

    >>> relation_words("left"), relation_words("front")
    ('left of', 'in front of')
    """
    from spacetools.robot_study.scripted import RELATIONS

    return next(words for words, relation in RELATIONS if relation == side)


#: The Toolshed name the mock robot is served under: the simulated robot's (``spacetools.robot_study``), since
#: the two share one API, so the teaching traces teach exactly the calls a policy makes on the simulated arm.
ROBOT_TOOL = "robot"


def make_teacher(seed: int = 0, pointer: str = "point1"):
    """The mock-robot teacher: the robot study's scripted teacher, driving ``mock_robot`` (it is deterministic:
    ``seed`` is accepted for symmetry with the universal teacher and does not change its turns)."""
    from spacetools.robot_study.scripted import ScriptedRobotTeacher

    return ScriptedRobotTeacher(pointer=pointer, robot=ROBOT_TOOL, name="scripted_teacher")


def robot_tool_config(base: str | Path) -> dict:
    """The tool profile ``base`` plus the mock robot, served under the robot study's tool name (``ROBOT_TOOL``)."""
    import yaml

    from spacetools.toolshed.config import expand_variables

    config = yaml.safe_load(expand_variables(Path(base).read_text()))
    config.setdefault("toolshed", {})["name"] = "traces-robot"
    config["tools"][ROBOT_TOOL] = {"class": "spacetools.tools.robot:MockRobot", "num_actors": 1,
                                     "resources": {"num_cpus": 0}}
    return config


class RobotTask(dict):
    """A robot task as a plain mapping: id, question, scene path, image path, target / anchor indices, side."""


def make_robot_tasks(split_dir: str | Path, count: int, seed: int = 0, place_fraction: float = 0.5) -> list[dict]:
    """``count`` pick / pick-and-place tasks from the split's scenes (one per scene, objects named unambiguously)."""
    split_dir = Path(split_dir)
    scenes = sorted((split_dir / "scenes").glob("*.json"))
    rng = random.Random(seed)
    rng.shuffle(scenes)
    tasks = []
    for path in scenes:
        if len(tasks) >= count:
            break
        data = json.loads(path.read_text())
        scene = data["scene"]
        objects = data["objects"]
        shapes = {spec.get("name"): spec.get("shape") for spec in scene.get("objects", [])}
        pickable = [o for o in objects if o.get("expression_unambiguous") and o.get("visible_pixels", 0) >= 40
                    and o.get("in_frame", True) and shapes.get(o["name"]) != "bin" and o.get("grasps")]
        if not pickable:
            continue
        target = rng.choice(pickable)
        name = target["referring_expression"]
        task = {"id": f"robot-{path.stem}", "scene": str(path.resolve()),
                "image": str((split_dir / data["files"]["rgb"]).resolve()),
                "mask": str((split_dir / data["files"]["instance_mask_plus_one"]).resolve()),
                "target": target["index"], "anchor": None, "relation": None, "qa_type": "robot_pick"}
        anchors = [o for o in objects if o["index"] != target["index"] and o.get("expression_unambiguous")
                   and o.get("support", -1) < 0 and o.get("visible_pixels", 0) >= 40]
        if anchors and rng.random() < place_fraction:
            anchor = rng.choice(anchors)
            side = rng.choice(SIDES)
            task.update(anchor=anchor["index"], relation=side, qa_type="robot_pick_and_place",
                        question=f"Pick up {name} and place it {relation_words(side)} "
                                 f"{anchor['referring_expression']}.")
        else:
            task["question"] = f"Pick up {name}."
        tasks.append(task)
    return tasks


def rollout_tasks(tasks: Sequence[dict], system_prompt: str) -> list[Any]:
    """Rollout tasks for the engine (no reward type: :func:`robot_success` judges them)."""
    from spacetools.agent.rollout import RolloutTask

    out = []
    for task in tasks:
        rollout = RolloutTask.from_question(task["question"], [task["image"]], system_prompt, id=task["id"],
                                            metadata={"qa_type": task["qa_type"], "scene": task["scene"],
                                                      "mask": task["mask"], "target": task["target"],
                                                      "anchor": task["anchor"], "relation": task["relation"]})
        out.append(rollout)
    return out


def _calls(trajectory: Any, name: str) -> list[Any]:
    return [c for t in trajectory.turns for c in t.calls if c.name == name]


def _placed_point(trajectory: Any, width: int, height: int) -> tuple[float, float] | None:
    """Where the last successful placement put the object, as a normalised image point (3D points are
    projected with the focal length the robot's depth sensor reported in the same conversation)."""
    import re

    placements = [c for t in trajectory.turns for c in t.calls if not c.error and c.name in
                  (f"{ROBOT_TOOL}.place_object_at_2d_location", f"{ROBOT_TOOL}.place_object_at_3d_location")]
    if not placements:
        return None
    text = placements[-1].output_text
    found = re.search(r"image point \((-?[\d.]+), (-?[\d.]+)\)", text)
    if found:
        return float(found.group(1)), float(found.group(2))
    found = re.search(r"at \[(-?[\d.]+), (-?[\d.]+), (-?[\d.]+)\] m", text)
    focal = None
    for call in _calls(trajectory, f"{ROBOT_TOOL}.get_depth_with_pointcloud") + _calls(trajectory, f"{ROBOT_TOOL}.get_depth"):
        match = re.search(r"focal length ([\d.]+) px", call.output_text)
        focal = float(match.group(1)) if match and not call.error else focal
    if not found or not focal:
        return None
    x, y, z = (float(v) for v in found.groups())
    if z <= 0:
        return None
    return (x / z * focal + width / 2.0) / width, (y / z * focal + height / 2.0) / height


def robot_success(trajectory: Any) -> bool:
    """A kept robot trace: an answer that claims success, the grasp executed on the named object, and
    (pick-and-place) the object placed on free table on the asked side of the anchor. Judged from the scene's
    instance mask, after the rollout."""
    from PIL import Image

    from spacetools.teachers.scripted import Observation, _grasp_points

    meta = trajectory.metadata
    answer = (trajectory.final_answer or "").strip().lower()
    if trajectory.stop_reason != "answer" or not answer or answer.startswith("failed"):
        return False
    executed = [c for c in _calls(trajectory, f"{ROBOT_TOOL}.execute_grasp") if not c.error]
    grasps = [c for c in _calls(trajectory, "grasp_generator.compute_grasp") if not c.error]
    if not executed or not grasps:
        return False
    points = _grasp_points(Observation(grasps[-1].output_text))
    if points is None:
        return False
    mask = np.asarray(Image.open(meta["mask"])).astype(np.int32) - 1
    height, width = mask.shape[:2]

    def at(point: Sequence[float]) -> int:
        column = min(max(int(point[0] * width), 0), width - 1)
        row = min(max(int(point[1] * height), 0), height - 1)
        return int(mask[row, column])

    if at(points[0]) != meta["target"]:
        return False
    if meta.get("anchor") is None:
        return True
    placed = _placed_point(trajectory, width, height)
    if placed is None or not (0.0 <= placed[0] <= 1.0 and 0.0 <= placed[1] <= 1.0):
        return False
    x, y = placed
    if at((x, y)) != -1:
        return False  # not on free table
    ys, xs = np.nonzero(mask == meta["anchor"])
    if not len(xs):
        return False
    x0, x1, y0, y1 = xs.min() / width, (xs.max() + 1) / width, ys.min() / height, (ys.max() + 1) / height
    side = meta["relation"]
    return {"left": x < x0, "right": x > x1, "front": y > y1, "behind": y < y0}[side]


class MockRobotEngine:
    """A :class:`~spacetools.agent.RolloutEngine` whose sessions start with the scene loaded into ``mock_robot``
    (the environment's step before the model acts, as in the paper)."""

    def __new__(cls, *args: Any, **kwargs: Any):
        from spacetools.agent.rollout import RolloutEngine

        class _Engine(RolloutEngine):
            async def _open_sessions(self, episodes):  # noqa: D401 - override
                await super()._open_sessions(episodes)
                import asyncio

                await asyncio.gather(*[
                    self.toolshed.call_with(f"{ROBOT_TOOL}.load_scene", {"scene": e.task.metadata["scene"]},
                                            session=e.session) for e in episodes if e.session is not None])

        return _Engine(*args, **kwargs)
