"""The task suite: the paper's 20 tasks, deterministic settled scenes, nothing of the judge in the prompt."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spacetools.robot_study.tasks import PAPER_MAPPING, TASKS, build_episode, task_ids


def test_suite_mirrors_the_papers_task_list():
    assert [len(task_ids([c])) for c in ("pick", "relational_pick", "pick_and_place")] == [7, 6, 7]
    assert len(PAPER_MAPPING) == 20 and len({row["paper"] for row in PAPER_MAPPING}) == 20
    for task in TASKS.values():
        assert task.points == (2 if task.category == "pick_and_place" else 1)
        assert task.target in {role.role for role in task.objects}
        if task.place:
            assert set(task.place.references) <= {role.role for role in task.objects}


def test_every_task_builds_a_settled_scene_with_a_visible_target(episodes):
    for task_id, episode in episodes.items():
        judge = episode.judge
        mask = episode.observation.instance_mask
        assert (mask == judge["target"]).sum() >= 25, task_id
        for reference in judge["references"]:
            assert (mask == reference).sum() >= 25, task_id
        # Every object rests on the table, inside the arm's workspace.
        for spec in episode.scene.objects:
            assert abs(spec.position[0]) < 0.25 and abs(spec.position[1]) < 0.25, (task_id, spec.name)
            assert spec.box_pose()[2, 3] - spec.half_extents[2] == pytest.approx(0.0, abs=0.01), (task_id, spec.name)


def test_episodes_are_deterministic_and_seeds_differ():
    first = build_episode("rel_left_yellow_can", 3)
    again = build_episode("rel_left_yellow_can", 3)
    other = build_episode("rel_left_yellow_can", 4)
    assert json.dumps(first.scene.to_dict()) == json.dumps(again.scene.to_dict())
    assert np.array_equal(first.observation.rgb, again.observation.rgb)
    assert first.scene.camera != other.scene.camera


def test_relations_hold_in_the_built_scene(episodes):
    """The instruction's selector is true of the scene: far is further, left is left (camera frame)."""
    for task_id, axis, sign in [("rel_far_white_can", 2, 1), ("rel_near_white_can", 2, -1),
                                ("rel_left_yellow_can", 0, -1), ("rel_right_yellow_can", 0, 1)]:
        episode = episodes[task_id]
        centres = episode.scene.object_centres_camera()
        target = episode.judge["target"]
        twin = next(i for i, o in enumerate(episode.scene.objects)
                    if i != target and o.category == episode.scene.objects[target].category
                    and o.colour == episode.scene.objects[target].colour)
        assert sign * (centres[target, axis] - centres[twin, axis]) > 0.05, task_id


def test_rollout_task_shows_the_instruction_and_image_only(episodes):
    episode = episodes["pp_duck_left_of_white_can"]
    task = episode.rollout_task("system")
    assert task.question == "Pick up the duck and place it left of the white can."
    assert len(task.images) == 1 and task.images[0].size == (128, 128)
    text = json.dumps(task.metadata) + json.dumps([m["content"] if isinstance(m["content"], str) else
                                                   [c.get("text", "") for c in m["content"]] for m in task.messages])
    assert "target" not in text and "references" not in text


def test_unknown_task_is_named():
    with pytest.raises(KeyError, match="unknown robot task 'nope'"):
        build_episode("nope", 0)
