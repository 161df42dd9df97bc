"""The simulator as judge: pick and place success from the physics, and who to blame for a failure.

A pick scores when the target object rose at least ``LIFT_M`` with the gripper and is held at the end
(pick tasks) or was so held before it was placed (pick and place). A place scores when the target,
released and at rest, satisfies the goal: inside the bin's walls, or in the camera-frame band in front
of / left of / next to every reference. Failures get the paper's three causes (Table "failure
breakdown"): *tool error* (a perception or grasp tool gave a wrong or no answer), *planning error* (the
arm could not reach, was blocked, or the motion dropped or toppled the object) and *reasoning error*
(the policy chose the wrong object or place from correct tool answers, malformed a call, or stopped).
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
from shapely.geometry import Point

from spacetools.scenes.free_space import relation_band_world
from spacetools.scenes.language import relation_holds
from spacetools.scenes.scene import Scene

__all__ = ["Outcome", "attribute_failure", "judge_episode", "place_satisfied", "time_to_first_movement"]

LIFT_M = 0.05
MOTION_METHODS = ("execute_grasp", "place_object_at_2d_location", "place_object_at_3d_location")
POINTER_TOOLS = ("point1", "point2")
# Call errors that are the policy's fault (the call itself was wrong), not the tool's.
POLICY_ERROR_KINDS = {"parse_error", "bad_arguments", "unknown_variable", "unknown_tool", "unknown_method",
                      "turn_limit", "too_many_calls", "no_tools"}
PLANNING_PHRASES = ("out of the arm's reach", "blocked", "did not come to rest", "toppled")
FAILURE_CAUSES = ("tool_error", "planning_error", "reasoning_error")
_POINT = re.compile(r"\((\d+(?:\.\d+)?), (\d+(?:\.\d+)?)\)")


@dataclasses.dataclass
class Outcome:
    """The judged result of one episode."""

    picked: bool
    placed: bool
    points: int
    max_points: int
    success: bool
    failure: str = ""
    failure_detail: str = ""
    ttfm_s: float = math.nan

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _moved_scene(scene: Scene, poses_world: list) -> Scene:
    """A copy of ``scene`` with each object's 3D box at its final pose (for the relation helpers)."""
    moved = Scene.from_dict(scene.to_dict())
    for spec, pose in zip(moved.objects, poses_world):
        spec.set_box_pose(np.asarray(pose))
    return moved


def place_satisfied(scene: Scene, poses_world: list, target: int, relation: str, references: list[int]) -> bool:
    """Whether the target's final pose satisfies ``relation`` to every reference (camera frame, metres)."""
    moved = _moved_scene(scene, poses_world)
    centre = np.asarray(poses_world[target])[:3, 3]
    if relation == "in":
        bin_spec = moved.objects[references[0]]
        local = np.linalg.inv(bin_spec.box_pose()) @ np.append(centre, 1.0)
        hx, hy, hz = bin_spec.half_extents
        return bool(abs(local[0]) < hx and abs(local[1]) < hy and local[2] < hz)
    on_table = moved.objects[target].half_extents[2] + 0.015 > centre[2]  # not stacked on anything
    if not on_table:
        return False
    if relation == "next_to":
        bands = [relation_band_world(moved, r, side, reach=0.15).buffer(0.02)
                 for r in references for side in ("left", "right", "front", "behind")]
        return any(band.contains(Point(centre[:2])) for band in bands)
    near = any(relation_band_world(moved, r, relation, reach=0.2).buffer(0.02).contains(Point(centre[:2]))
               for r in references)
    return near and all(relation_holds(moved, target, r, relation) is True for r in references)


def time_to_first_movement(trajectory) -> float:
    """Seconds from the task reaching the policy to the start of its first robot motion (nan: none).

    Generation and tool time of every earlier turn, plus this turn's generation and its earlier calls.
    """
    elapsed = 0.0
    for turn in trajectory.turns:
        elapsed += turn.generation_s
        for call in turn.calls:
            if call.name.split(".")[-1] in MOTION_METHODS and call.name.startswith(("robot.", "mock_robot.")):
                return elapsed
            elapsed += call.latency_s
    return math.nan


def _pointed_objects(trajectory, instance_mask: np.ndarray) -> set[int]:
    """Objects (indices) that any pointing output landed on, read against the first view's true mask."""
    height, width = instance_mask.shape
    hit = set()
    for turn in trajectory.turns:
        for call in turn.calls:
            if call.error or call.name.split(".")[0] not in POINTER_TOOLS:
                continue
            for x, y in _POINT.findall(call.output_text.split("(confidence")[0] if "detect_one" in call.name
                                       else call.output_text):
                row, column = min(int(float(y) * height), height - 1), min(int(float(x) * width), width - 1)
                if instance_mask[row, column] >= 0:
                    hit.add(int(instance_mask[row, column]))
    return hit


def _call_errors(trajectory) -> tuple[list, list]:
    """(policy-side errors, tool-side errors) among the calls of a trajectory."""
    policy, tool = [], []
    for turn in trajectory.turns:
        for call in turn.calls:
            if call.error:
                (policy if (call.error_kind or "") in POLICY_ERROR_KINDS else tool).append(call)
    return policy, tool


def _nearest_object(scene: Scene, position_camera) -> int:
    centres = scene.object_centres_camera()
    return int(np.argmin(np.linalg.norm(centres - np.asarray(position_camera)[None, :3], axis=1)))


def attribute_failure(episode, state: dict, trajectory, picked: bool) -> tuple[str, str]:
    """(cause, detail) of a failed episode; see the module docstring for the causes."""
    judge = episode.judge
    scene = episode.scene
    target = judge["target"]
    events = state.get("events", [])
    grasps = [e for e in events if e["action"] == "grasp"]
    places = [e for e in events if e["action"] == "place"]
    policy_errors, tool_errors = _call_errors(trajectory)
    pointed = _pointed_objects(trajectory, episode.observation.instance_mask)

    def without_motion(stage: str) -> tuple[str, str]:
        if tool_errors:
            call = tool_errors[-1]
            return "tool_error", f"{call.name}: {call.output_text[:160]}"
        if policy_errors:
            call = policy_errors[-1]
            return "reasoning_error", f"{call.name}: {call.output_text[:160]}"
        if stage == "grasp" and target not in pointed:
            return "tool_error", "no pointing output landed on the target"
        return "reasoning_error", f"stopped before the {stage} ({trajectory.stop_reason})"

    if not picked:
        if not grasps:
            return without_motion("grasp")
        last = grasps[-1]
        intended = _nearest_object(scene, np.asarray(last["pose_camera"])[:3, 3])
        if intended != target and last.get("object_index") != target:
            if target in pointed:
                return "reasoning_error", f"grasped near {scene.objects[intended].name} although the pointer found the target"
            return "tool_error", f"the pointer never landed on the target; the grasp went to {scene.objects[intended].name}"
        reason = last.get("reason", "")
        if any(phrase in reason for phrase in PLANNING_PHRASES):
            return "planning_error", reason
        if last["success"]:
            return "tool_error", f"the grasp lifted {last.get('object_name')} instead of the target"
        return "tool_error", f"grasp failed: {reason}"
    if not places:
        return without_motion("place")
    last = places[-1]
    reason = last.get("reason", "")
    references = judge["references"]
    commanded = last.get("point_camera")
    if commanded is not None:
        # Had the object landed exactly where commanded, would the goal hold?
        poses = [np.asarray(p) for p in state["object_poses_world"]]
        aimed = [p.copy() for p in poses]
        world = scene.camera.camera_to_world @ np.append(np.asarray(commanded, dtype=np.float64), 1.0)
        aimed[target][:3, 3] = [world[0], world[1], world[2] + scene.objects[target].half_extents[2]]
        if judge["relation"] == "in":
            aimed[target][2, 3] = poses[references[0]][2, 3]
        if place_satisfied(scene, aimed, target, judge["relation"], references):
            return "planning_error", (reason or "the commanded point satisfies the goal but the object came to "
                                      "rest elsewhere")
    if not set(references) <= pointed:
        return "tool_error", "the pointer never landed on the place reference"
    return "reasoning_error", "the chosen place point does not satisfy the relation" + (f" ({reason})" if reason else "")


def judge_episode(episode, state: dict, trajectory) -> Outcome:
    """Score one episode from the simulator's final state (``robot.inspect_world``) and its trajectory."""
    judge = episode.judge
    target = judge["target"]
    poses = state.get("object_poses_world") or []
    events = state.get("events", [])
    lifted_target = [e for e in events if e["action"] == "grasp" and e["success"] and e.get("object_index") == target
                     and float(e["details"].get("lift_m", 0.0)) >= LIFT_M]
    start_z = float(episode.scene.objects[target].box_pose()[2, 3])
    if judge["relation"] is None:
        held = state.get("held") == judge["target_name"]
        raised = bool(poses) and float(np.asarray(poses[target])[2, 3]) - start_z >= LIFT_M
        picked = bool(lifted_target) and held and raised
        placed = False
    else:
        picked = bool(lifted_target)
        at_rest = bool(state.get("at_rest", [False] * (target + 1))[target])
        placed = (picked and state.get("held") is None and at_rest and bool(poses)
                  and place_satisfied(episode.scene, poses, target, judge["relation"], judge["references"]))
    points = int(picked) + int(placed)
    success = points == judge["points"]
    outcome = Outcome(picked=picked, placed=placed, points=points, max_points=judge["points"], success=success,
                      ttfm_s=time_to_first_movement(trajectory))
    if not success:
        outcome.failure, outcome.failure_detail = attribute_failure(episode, state, trajectory, picked)
    return outcome
