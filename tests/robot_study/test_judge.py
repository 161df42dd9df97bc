"""The simulator as judge, on real physics: an in-process `robot` grasps and places through its tools."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spacetools.agent.trajectory import ToolCallRecord, Trajectory, Turn
from spacetools.robot_study.judge import judge_episode, place_satisfied, time_to_first_movement
from spacetools.tools.grasp_generator import GraspGenerator
from spacetools.tools.robot import Robot


@pytest.fixture(scope="module")
def robot():
    tool = Robot()
    yield tool
    tool.close()


def _trajectory(*calls: ToolCallRecord) -> Trajectory:
    return Trajectory(id="t", question="q", turns=[Turn(index=0, text="", calls=list(calls), generation_s=0.5)])


def _grasp_target(robot, episode):
    """Load the episode and grasp its target with the grasp tool on the robot's own depth and the true mask."""
    world = robot.load_scene(episode.scene).variables["robot_world"]
    depth = robot.get_depth_with_pointcloud(world).value
    mask = episode.observation.instance_mask == episode.judge["target"]
    grasp = GraspGenerator().compute_grasp(depth["point_cloud"], mask, depth["image"], depth["focal_length_px"])
    assert not grasp.error, grasp.text
    return world, robot.execute_grasp(grasp.value["grasp_pose"], world)


def test_pick_is_judged_from_the_physics(robot, episodes):
    episode = episodes["pick_red_box"]
    world, grasped = _grasp_target(robot, episode)
    try:
        assert grasped.value["success"], grasped.text
        state = robot.inspect_world(world).value
        assert state["held"] == episode.judge["target_name"]
        assert [e["action"] for e in state["events"]] == ["grasp"]
        outcome = judge_episode(episode, state, _trajectory())
        assert outcome.picked and outcome.success and outcome.points == 1 and not outcome.failure
    finally:
        robot.release_world(world)


def test_bin_place_scores_inside_and_not_outside(robot, episodes):
    episode = episodes["pp_red_ball_black_bin"]
    bin_index = episode.judge["references"][0]
    rows, columns = np.nonzero(episode.observation.instance_mask == bin_index)
    for point, expected in [((columns.mean() / 128, rows.mean() / 128), True), ((0.5, 0.9), False)]:
        world, grasped = _grasp_target(robot, episode)
        try:
            assert grasped.value["success"], grasped.text
            placed = robot.place_object_at_2d_location(list(point), world)
            assert not placed.error, placed.text
            state = robot.inspect_world(world).value
            place_call = ToolCallRecord("robot.place_object_at_2d_location", {"point_2d": list(point)})
            outcome = judge_episode(episode, state, _trajectory(place_call))
            assert outcome.picked and outcome.placed is expected, (point, state["events"][-1])
            assert outcome.points == (2 if expected else 1)
            if not expected:  # the policy chose a point off the bin and the pointer saw no bin: tool error
                assert outcome.failure == "tool_error" and "reference" in outcome.failure_detail
        finally:
            robot.release_world(world)


def test_relation_check_on_moved_poses(episodes):
    episode = episodes["pp_duck_left_of_white_can"]
    scene, target, reference = episode.scene, episode.judge["target"], episode.judge["references"][0]
    poses = [o.box_pose() for o in scene.objects]
    camera_left = scene.camera.camera_to_world[:3, 0] * -1.0
    camera_left[2] = 0
    camera_left /= np.linalg.norm(camera_left)
    for offset, expected in [(0.11, True), (-0.11, False), (0.4, False)]:
        moved = [p.copy() for p in poses]
        moved[target][:2, 3] = poses[reference][:2, 3] + offset * camera_left[:2]
        assert place_satisfied(scene, moved, target, "left", [reference]) is expected, offset


def test_time_to_first_movement_counts_generation_and_earlier_calls():
    calls = [ToolCallRecord("point1.detect_one", {}, latency_s=0.2), ToolCallRecord("robot.execute_grasp", {},
                                                                                     latency_s=5.0)]
    trajectory = Trajectory(id="t", question="q", turns=[
        Turn(index=0, text="", generation_s=1.0, calls=[ToolCallRecord("robot.capture_image", {}, latency_s=0.1)]),
        Turn(index=1, text="", generation_s=2.0, calls=calls)])
    assert time_to_first_movement(trajectory) == pytest.approx(3.3)
    assert math.isnan(time_to_first_movement(Trajectory(id="u", question="q")))


def test_a_run_that_never_moves_is_a_reasoning_error_unless_a_tool_failed(episodes):
    episode = episodes["pick_red_box"]
    state = {"events": [], "held": None, "object_poses_world": [o.box_pose().tolist() for o in episode.scene.objects],
             "at_rest": [True] * len(episode.scene.objects)}
    silent = judge_episode(episode, state, _trajectory())
    assert not silent.success and silent.failure == "tool_error"  # no pointing output landed on the target
    failed_tool = _trajectory(ToolCallRecord("grasp_generator.compute_grasp", {}, error=True, error_kind="invalid_value",
                                             output_text="Error: none of 10 sampled grasps is collision-free"))
    assert judge_episode(episode, state, failed_tool).failure == "tool_error"
    bad_call = _trajectory(ToolCallRecord("robot.execute_grasp", {}, error=True, error_kind="bad_arguments",
                                          output_text="Error: grasp_pose must be a 4x4 matrix"))
    assert judge_episode(episode, state, bad_call).failure == "reasoning_error"
