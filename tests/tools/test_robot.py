"""`robot` (pybullet Franka Panda) and `mock_robot`: physical grasp and place outcomes, inputs, Toolshed."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spacetools.scenes.geometry import unproject_pixel
from spacetools.tools.image_ops import depth_to_point_cloud
from spacetools.tools.robot import MockRobot, Robot, as_grasp_pose
from spacetools.tools.robot_eval import free_table_point, run_trial, summarise


@pytest.fixture(scope="module")
def robot():
    tool = Robot()
    yield tool
    tool.close()


@pytest.fixture(scope="module")
def mock():
    return MockRobot()


def _annotated(sample, index=None):
    """(index, best annotated grasp pose) of the first graspable object (or of ``index``)."""
    for annotation in sample.annotations.objects:
        if annotation.grasps and (index is None or annotation.index == index):
            return annotation.index, max(annotation.grasps, key=lambda g: g.quality).pose_camera
    raise AssertionError("no annotated grasp in the scene")


@contextlib.contextmanager
def _world(robot, scene):
    """(world id, its driver) of ``scene`` loaded into ``robot``; the world is released afterwards."""
    world = robot.load_scene(scene).variables["robot_world"]
    try:
        yield world, robot.world_driver(world)
    finally:
        robot.release_world(world)


def _surface_point(sample, x, y):
    """Camera-frame point of the true depth at normalised (x, y)."""
    depth = sample.observation.depth
    height, width = depth.shape
    row, column = min(int(y * height), height - 1), min(int(x * width), width - 1)
    return unproject_pixel(x * width, y * height, float(depth[row, column]), sample.observation.intrinsics)


def test_annotated_grasp_lifts_and_holds_the_object(robot, rendered_scenes):
    sample = rendered_scenes[0][0]
    with _world(robot, sample.scene) as (world, driver):
        index, pose = _annotated(sample)
        before = driver.object_positions_world()
        out = robot.execute_grasp(pose, world)
        assert not out.error and out.value["success"], out.text
        assert out.value["object_index"] == index and driver.holding == index
        after = driver.object_positions_world()
        rise = after[:, 2] - before[:, 2]
        assert rise[index] > 0.1  # lifted 15 cm, measured from the physics
        others = np.delete(np.arange(len(rise)), index)
        assert np.all(np.abs(rise[others]) < 0.01)  # nothing else was dragged along
        # The object sits between the fingertips of the gripper that holds it.
        tcp = driver.tcp_pose_world()
        assert np.linalg.norm(after[index, :2] - tcp[:2, 3]) < 0.04
        assert out.value["execution_time_s"] > 0 and out.value["simulated_time_s"] > 1.0
        assert out.images and out.images[0].size == (sample.scene.camera.width, sample.scene.camera.height)
        again = robot.execute_grasp(pose, world)
        assert again.error and "already holds" in again.text


def test_annotated_grasp_success_rate(robot, rendered_scenes):
    rows = []
    for sample, _, _ in rendered_scenes:
        graspable = [a.index for a in sample.annotations.objects if a.grasps and a.visible_pixels >= 30][:2]
        rows += [run_trial(robot, sample, index, "annotated", place=False) for index in graspable]
    picked = sum(r["picked_target"] for r in rows)
    assert len(rows) >= 5
    assert picked >= 0.8 * len(rows), [(r["object"], r["reason"]) for r in rows]
    assert all(r["lift_m"] >= 0.05 for r in rows if r["picked_target"])


def test_generator_grasps_execute_with_physical_outcomes(robot, rendered_scenes):
    """The `grasp_generator` tool's best grasp on true depth and masks, executed physically."""
    from spacetools.tools.grasp_generator import GraspGenerator

    grasper = GraspGenerator()
    rows = []
    for sample, _, _ in rendered_scenes:
        visible = [a.index for a in sample.annotations.objects if a.category != "bin" and a.visible_pixels >= 30]
        rows += [run_trial(robot, sample, index, "generator", grasper, place=False) for index in visible[:2]]
    summary = summarise(rows)[0]
    assert summary["grasps_executed"] >= 5
    # Measured 2 of 6 on these scenes (tilted rim grasps slip, far side grasps are out of reach).
    assert summary["grasp_success_rate"] >= 0.3, rows
    for row in rows:
        if row["grasp_found"] and not row["picked_target"]:
            assert any(word in row["reason"] for word in ("reach", "slipped", "nothing", "blocked")), row


def test_place_at_3d_point_leaves_the_object_at_rest_there(robot, rendered_scenes):
    sample = rendered_scenes[0][0]
    with _world(robot, sample.scene) as (world, driver):
        index, pose = _annotated(sample)
        assert robot.execute_grasp(pose, world).value["success"]
        x, y = free_table_point(sample, avoid=sample.observation.instance_mask == index)
        target_camera = _surface_point(sample, x, y)
        out = robot.place_object_at_3d_location(target_camera.tolist(), world)
        assert not out.error and out.value["success"], out.text
        assert driver.holding is None and out.value["ground_truth"]["held"] is None
        landed = out.value["ground_truth"]["object_poses_camera"][sample.scene.objects[index].name]
        assert np.linalg.norm(landed[:3, 3] - target_camera) < 0.1  # the judge's view agrees
        target_world = driver.point_to_world(target_camera)
        centre = driver.object_positions_world()[index]
        assert np.linalg.norm(centre[:2] - target_world[:2]) < 0.03
        assert abs(driver._object_bottom(index) - target_world[2]) < 0.01  # resting on the table
        body = driver.bodies["objects"][index]
        import pybullet

        linear, _ = pybullet.getBaseVelocity(body, physicsClientId=driver.client)
        assert np.linalg.norm(linear) < 0.01
        nothing = robot.place_object_at_3d_location(target_camera.tolist(), world)
        assert nothing.error and "holds nothing" in nothing.text


def test_place_at_2d_point_casts_the_ray_onto_the_scene(robot, rendered_scenes):
    sample = rendered_scenes[2][0]
    with _world(robot, sample.scene) as (world, driver):
        index, pose = _annotated(sample)
        x, y = free_table_point(sample, avoid=sample.observation.instance_mask == index)
        # The physics ray lands where the true depth says the table is.
        assert np.linalg.norm(driver.surface_point(x, y) - _surface_point(sample, x, y)) < 0.01
        assert robot.execute_grasp(pose, world).value["success"]
        out = robot.place_object_at_2d_location([x, y], world)
        assert not out.error and out.value["success"], out.text
        assert out.value["details"]["distance_m"] < 0.05


def test_grasp_of_empty_space_fails_and_disturbs_nothing(robot, rendered_scenes):
    sample = rendered_scenes[1][0]
    with _world(robot, sample.scene) as (world, driver):
        x, y = free_table_point(sample)
        point = _surface_point(sample, x, y)
        pose = np.eye(4)
        pose[:3, :3] = sample.scene.camera.world_to_camera[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # top-down
        pose[:3, 3] = point + sample.scene.camera.world_to_camera[:3, :3] @ np.array([0, 0, 0.03])
        before = driver.object_positions_world()
        out = robot.execute_grasp(pose, world)
        assert not out.error and out.value["success"] is False
        assert "closed on nothing" in out.text and driver.holding is None
        assert np.abs(driver.object_positions_world() - before).max() < 0.005


def test_capture_and_depth_match_the_scene_render(robot, rendered_scenes):
    sample = rendered_scenes[0][0]
    with _world(robot, sample.scene.to_dict()) as (world, _):
        observation = sample.observation
        image = np.asarray(robot.capture_image(world).value["image"])
        same = np.abs(image.astype(int) - observation.rgb.astype(int)).max(axis=2) <= 2
        assert same.mean() > 0.85  # all but the arm and its pedestal at the image edge
        assert same[observation.instance_mask >= 0].mean() > 0.97  # the objects are not hidden
        depth = robot.get_depth_with_pointcloud(world)
        assert not depth.error and "Point cloud" in depth.text
        agree = np.abs(depth.value["depth_map"] - observation.depth) < 1e-3
        assert agree[same].mean() > 0.99
        assert depth.variables["point_cloud"].shape == (observation.depth.size, 3)


def test_robot_rejects_bad_calls_with_actionable_text(robot, rendered_scenes):
    unknown = robot.capture_image("no-such-world")
    assert unknown.error and "load_scene" in unknown.text
    bad_scene = robot.load_scene({"objects": []})
    assert bad_scene.error and "scene dict lacks" in bad_scene.text
    with _world(robot, rendered_scenes[0][0].scene) as (world, _):
        tilted = np.eye(4)
        tilted[:3, :3] *= 2
        tilted[2, 3] = 1.0
        for pose, expected in [(np.eye(3), "4x4"), (tilted, "not a rotation"), (np.eye(4), "in front of")]:
            out = robot.execute_grasp(pose, world)
            assert out.error and expected in out.text, out.text
        out = robot.place_object_at_2d_location([1.5, 0.2], world)
        assert out.error and "outside the image" in out.text


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_bad_inputs_never_raise(robot, mock, junk, data):
    """Junk for any argument gives an error output (or, for a point that happens to be valid, success)."""
    value = data.draw(junk)
    for call in (mock.place_object_at_2d_location, mock.place_object_at_3d_location):
        out = call(value)
        assert (out.error and out.text) or out.value["success"] is True
    for call in (mock.execute_grasp, mock.capture_image, mock.get_depth, mock.get_depth_with_pointcloud,
                 mock.load_scene, robot.capture_image, robot.load_scene):
        out = call(value)
        assert out.error and out.text
    # With a world loaded but nothing held, robot actions on junk fail in validation, before physics.
    for call in (robot.execute_grasp, robot.place_object_at_2d_location, robot.place_object_at_3d_location):
        out = call(value, "no-world")
        assert out.error and out.text


def test_mock_robot_serves_the_sample_data(mock, rendered_scenes):
    sample = rendered_scenes[1][0]
    loaded = mock.load_scene(sample.scene.to_dict())
    assert not loaded.error, loaded.text
    data = loaded.variables["mock_data"]
    observation = sample.observation
    captured = mock.capture_image(data)
    assert np.array_equal(np.asarray(captured.value["image"]), observation.rgb)
    depth = mock.get_depth(data)
    assert np.array_equal(depth.value["depth_map"], observation.depth)
    assert depth.value["focal_length_px"] == pytest.approx(observation.intrinsics[0, 0])
    cloud = mock.get_depth_with_pointcloud(data).variables["point_cloud"]
    assert np.allclose(cloud, depth_to_point_cloud(observation.depth, observation.intrinsics[0, 0]))
    _, pose = _annotated(sample)
    for out in (mock.execute_grasp(pose), mock.execute_grasp({"grasp_pose": pose.tolist()}),
                mock.place_object_at_2d_location([0.4, 0.6]), mock.place_object_at_3d_location([0.0, 0.1, 0.9])):
        assert not out.error and out.value["success"] is True and out.value["execution_time_s"] >= 0
        assert "success" in out.text


@settings(max_examples=80, deadline=None)
@given(x=st.floats(allow_nan=True, allow_infinity=True), y=st.floats(allow_nan=True, allow_infinity=True),
       z=st.floats(allow_nan=True, allow_infinity=True))
def test_mock_robot_accepts_exactly_the_valid_points(x, y, z):
    mock = MockRobot()
    inside = np.isfinite([x, y]).all() and 0 <= x <= 1 and 0 <= y <= 1
    assert mock.place_object_at_2d_location([x, y]).error != inside
    valid = bool(np.isfinite([x, y, z]).all() and z > 0 and max(abs(x), abs(y), z) < 10
                 and np.linalg.norm([x, y, z]) < 10)
    assert mock.place_object_at_3d_location([x, y, z]).error != valid


@settings(max_examples=60, deadline=None)
@given(angles=st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3),
       stretch=st.sampled_from([0.0, 0.001, 0.003, 0.05, 0.2, 1.0]), depth=st.floats(-1, 3))
def test_grasp_pose_check_accepts_rigid_poses_in_front_of_the_camera(angles, stretch, depth):
    from scipy.spatial.transform import Rotation

    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("xyz", angles).as_matrix()
    pose[:3, 0] *= 1.0 + stretch  # a stretched axis is no rotation (small numeric drift is tolerated)
    pose[:3, 3] = [0.1, -0.1, depth]
    valid = stretch < 0.01 and depth > 0
    out = MockRobot().execute_grasp(pose)
    assert out.error != valid, out.text
    if valid:
        assert np.allclose(as_grasp_pose(pose)[:3, :3].T @ as_grasp_pose(pose)[:3, :3], np.eye(3))


@pytest.fixture(scope="module")
def robot_shed(toolshed):
    """`robot` and `mock_robot` served by their own Toolshed on the tests' Ray cluster."""
    from spacetools.toolshed.testing import served_toolshed

    config = {
        "toolshed": {"name": "test-robot", "default_timeout_s": 120},
        "tools": {
            "robot": {"class": "spacetools.tools.robot:Robot", "num_actors": 1, "resources": {"num_cpus": 0}},
            "mock_robot": {"class": "spacetools.tools.robot:MockRobot", "resources": {"num_cpus": 0}},
        },
    }
    with served_toolshed(config) as shed:
        yield shed


def test_robot_through_toolshed_sessions(robot_shed, rendered_scenes):
    """Two conversations, two worlds: calls without a world argument act in their own session's scene."""
    first, second = rendered_scenes[0][0], rendered_scenes[2][0]
    sessions = [robot_shed.create_session_sync(), robot_shed.create_session_sync()]
    try:
        for session, sample in zip(sessions, (first, second)):
            out = robot_shed.call_sync("robot.load_scene", session=session, scene=sample.scene.to_dict())
            assert not out.error, out.text
            loaded = robot_shed.call_sync("mock_robot.load_scene", session=session, scene=sample.scene.to_dict())
            assert not loaded.error, loaded.text
        _, pose = _annotated(first)
        grasped = robot_shed.call_sync("robot.execute_grasp", session=sessions[0], grasp_pose=pose.tolist())
        assert not grasped.error and grasped.get_value()["success"], grasped.text
        assert grasped.image_indices  # the after-grasp view joined the conversation
        # The second conversation's world is untouched: its camera still sees its own scene.
        image = robot_shed.call_sync("robot.capture_image", session=sessions[1])
        seen = np.asarray(robot_shed.get_variable_sync(sessions[1], "captured_image"))
        truth = second.observation
        assert not image.error and (np.abs(seen.astype(int) - truth.rgb.astype(int)).max(axis=2) <= 2).mean() > 0.85
        depth = robot_shed.call_sync("mock_robot.get_depth_with_pointcloud", session=sessions[1])
        assert not depth.error, depth.text
        cloud = robot_shed.get_variable_sync(sessions[1], "point_cloud")
        assert cloud.shape == (truth.depth.size, 3)
        fresh = robot_shed.create_session_sync()
        missing = robot_shed.call_sync("robot.capture_image", session=fresh)
        assert missing.error and "$robot_world" in missing.text
        robot_shed.release_session_sync(fresh)
        for session in sessions:
            assert not robot_shed.call_sync("robot.release_world", session=session).error
    finally:
        for session in sessions:
            robot_shed.release_session_sync(session)


@pytest.mark.slow
def test_generator_grasp_success_rate_over_more_scenes(robot):
    """The benchmark's measurement on 12 scenes (see benchmarks/bench_robot.py)."""
    from spacetools.scenes.generator import SceneConfig, SceneGenerator
    from spacetools.tools.robot_eval import measure_robot

    with SceneGenerator(SceneConfig(image_size=128)) as generator:
        samples = [generator.generate(seed) for seed in range(100, 112)]
    summary = {row["source"]: row for row in summarise(measure_robot(samples, robot=robot))}
    assert summary["annotated"]["grasp_success_rate"] >= 0.8
    assert summary["annotated"]["place_success_rate"] >= 0.8
    assert summary["generator"]["grasp_success_rate"] >= 0.3
