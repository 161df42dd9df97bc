"""The scripted robot teacher: instruction parsing and its turn-by-turn calls, replayed over tool outputs."""

from __future__ import annotations

import json
import re

import pytest

from spacetools.agent.prompts import build_messages
from spacetools.robot_study.scripted import ScriptedRobotTeacher, parse_instruction
from spacetools.robot_study.tasks import TASKS


@pytest.mark.parametrize("instruction, query, selector, relation, reference", [
    ("Pick up the dark blue object.", "blue object", None, None, None),
    ("Pick up the soft toy.", "teddy bear", None, None, None),
    ("Pick up the tall cylindrical container.", "can", "tall", None, None),
    ("Pick up the white can that is closer to the camera.", "white can", "near", None, None),
    ("Pick up the further purple can.", "purple can", "far", None, None),
    ("Pick up the leftmost can and place it in the white bin.", "can", "left", "in", "white bin"),
    ("Pick up the white box and place it next to the red can.", "white box", None, "next_to", "red can"),
    ("Pick up the lego and place it left of the two ducks.", "lego", None, "left", "duck"),
])
def test_parse_instruction(instruction, query, selector, relation, reference):
    parsed = parse_instruction(instruction)
    assert (parsed.target.query, parsed.target.selector, parsed.relation) == (query, selector, relation)
    assert (parsed.reference.query if parsed.reference else None) == reference


def test_every_task_instruction_parses_to_its_goal():
    for task in TASKS.values():
        parsed = parse_instruction(task.instruction)
        assert parsed.relation == (task.place.relation if task.place else None), task.task_id


def _calls(text: str) -> list[dict]:
    return [json.loads(body) for body in re.findall(r"<tool_call>\s*(.*?)\s*</tool_call>", text, re.DOTALL)]


def _conversation(instruction: str, turns: list[tuple[str, list[str]]]) -> list[dict]:
    messages = build_messages(instruction, [], "system")
    for text, outputs in turns:
        messages.append({"role": "assistant", "content": text})
        messages += [{"role": "tool", "content": [{"type": "text", "text": o}]} for o in outputs]
    return messages


DEPTH = "Depth map 128x128 px, focal length 122.9 px; depth min 0.5 m, max 3.1 m, mean 1.2 m, median 0.760 m."


def test_far_selector_uses_3d_points_and_a_failed_grasp_is_retried():
    teacher = ScriptedRobotTeacher()
    instruction = "Pick up the far white can."
    history: list[tuple[str, list[str]]] = []
    first = teacher.respond(_conversation(instruction, history))
    names = [c["name"] for c in _calls(first)]
    assert names == ["robot.capture_image", "robot.get_depth_with_pointcloud", "point1.detect_all"]
    history.append((first, ["Captured.", DEPTH, "Detected 2 instance(s) of 'white can': (0.400, 0.600), (0.500, 0.300)."]))
    second = teacher.respond(_conversation(instruction, history))
    assert [c["name"] for c in _calls(second)] == ["image_ops.point_to_3d"] * 2
    history.append((second, ["3D point of (0.400, 0.600) at depth 0.62 m: [-0.0252, 0.0478, 0.6201] m.",
                             "3D point of (0.500, 0.300) at depth 0.74 m: [0.0061, -0.0845, 0.7381] m."]))
    third = _calls(teacher.respond(_conversation(instruction, history)))
    assert [c["name"] for c in third] == ["sam2.segment_from_point", "grasp_generator.compute_grasp",
                                          "robot.execute_grasp"]
    assert (third[0]["arguments"]["x"], third[0]["arguments"]["y"]) == (0.5, 0.3)  # the deeper one
    assert third[2]["arguments"] == {"grasp_pose": "$grasp_pose"}
    history.append((teacher.respond(_conversation(instruction, history)),
                    ["Segmented.", "Best grasp.", "Grasp failed: the object slipped out of the gripper."]))
    retry = teacher.respond(_conversation(instruction, history))
    assert "again" in retry and _calls(retry)[0]["name"] == "robot.capture_image"


def test_relation_place_fits_the_table_and_offsets_along_camera_left():
    teacher = ScriptedRobotTeacher()
    instruction = "Pick up the duck and place it left of the white can."
    history = []
    first = teacher.respond(_conversation(instruction, history))
    history.append((first, ["Captured.", DEPTH, "Detected 'duck' at (0.700, 0.600) (confidence 0.90).",
                            "Detected 'white can' at (0.500, 0.500) (confidence 0.80)."]))
    second_text = teacher.respond(_conversation(instruction, history))
    second = _calls(second_text)
    assert len(second) == 6 and all(c["name"] == "image_ops.point_to_3d" for c in second)
    # A table plane z = 0.8 (camera looking straight down), the can's top 10 cm above it.
    outputs = ["3D point: [0.0000, 0.0000, 0.7000] m.", "3D point: [0.1000, 0.0500, 0.8000] m."]
    outputs += [f"3D point: [{x:.4f}, {y:.4f}, 0.8000] m." for x, y in [(-0.1, 0.0), (-0.05, 0.02), (-0.14, 0.02), (-0.1, -0.03)]]
    history.append((second_text, outputs))
    third = teacher.respond(_conversation(instruction, history))
    history.append((third, ["Segmented.", "Best grasp.", "Grasp succeeded: the object is held, lifted 14 cm."]))
    place = _calls(teacher.respond(_conversation(instruction, history)))
    assert place[0]["name"] == "robot.place_object_at_3d_location"
    x, y, z = place[0]["arguments"]["point_3d"]
    assert (x, y, z) == pytest.approx((-0.11, 0.0, 0.8), abs=1e-3)  # 11 cm camera-left of the can, on the table


def test_mock_robot_variant_and_final_answer():
    teacher = ScriptedRobotTeacher(robot="mock_robot")
    instruction = "Pick up the red box."
    history = [(teacher.respond(_conversation(instruction, [])),
                ["Captured.", DEPTH, "Detected 'red box' at (0.500, 0.500) (confidence 0.90)."])]
    second = teacher.respond(_conversation(instruction, history))
    assert _calls(second)[-1]["name"] == "mock_robot.execute_grasp"
    history.append((second, ["Segmented.", "Best grasp.", "Grasp executed successfully at [0.0, 0.0, 0.8] m."]))
    assert "<answer>Picked up the red box.</answer>" in teacher.respond(_conversation(instruction, history))
