"""depth_estimator, point1, point2 on their learned backends: training (metrics, weights, resume), the tools
on rendered scenes with geometric checks, Toolshed serving, and bad input.

Models here are trained for a few steps on a handful of 64 px scenes: the tests check the pipeline and
that every metric is computed; accuracy thresholds belong to the measured run (results/tools/*.json).
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from spacetools.toolshed.outputs import ToolOutput

TINY_DEPTH = {"steps": 12, "batch_size": 4, "image_size": 32, "base_channels": 8, "checkpoint_every": 5}
TINY_POINTER = {"steps": 12, "batch_size": 8, "image_size": 32, "width": 16, "checkpoint_every": 5}


@pytest.fixture(scope="module")
def splits(tmp_path_factory):
    """A tiny generated dataset (8 train / 3 test scenes at 64 px), written as the data stage writes it."""
    from spacetools.benchmarks.config import DataConfig
    from spacetools.benchmarks.splits import generate_split

    root = tmp_path_factory.mktemp("data")
    config = DataConfig(image_size=64, splits={"train": 8, "test": 3}, tasks=["grounding"], shard_size=8)
    return {split: generate_split(config, split, root, progress=False) for split in ("train", "test")}


@pytest.fixture(scope="module")
def depth_model(splits, tmp_path_factory):
    from spacetools.tools.training.depth import train_depth_model

    out = tmp_path_factory.mktemp("depth")
    metrics = train_depth_model(splits["train"], out, TINY_DEPTH, test_dir=splits["test"],
                                metrics_path=out / "depth.json", progress=False)
    return out, metrics


@pytest.fixture(scope="module")
def pointer_models(splits, tmp_path_factory):
    from spacetools.tools.training.pointing import train_pointer

    models = {}
    for name, architecture in (("point1", "film"), ("point2", "xattn")):
        out = tmp_path_factory.mktemp(name)
        metrics = train_pointer(splits["train"], out, {**TINY_POINTER, "architecture": architecture},
                                test_dir=splits["test"], metrics_path=out / f"{name}.json", name=name,
                                progress=False)
        models[name] = (out, metrics)
    return models


def test_depth_training_writes_weights_metrics_log_and_resumes(depth_model, splits):
    from spacetools.tools.training.depth import train_depth_model

    out, _metrics = depth_model
    assert (out / "model.safetensors").exists() and (out / "checkpoint.pt").exists()
    saved = json.loads((out / "depth.json").read_text())
    test = saved["test"]
    assert 0 < test["abs_rel"] < 10 and 0 <= test["delta_1.25"] <= 1 and test["scenes"] == 3
    assert test["delta_1.25"] <= test["delta_1.25^2"] <= test["delta_1.25^3"]
    assert test["baseline_constant_abs_rel"] > 0 and test["focal_abs_rel"] < 1e-6  # one FOV for every render
    assert abs(saved["vertical_fov_deg"] - 55.0) < 1e-6
    log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == TINY_DEPTH["steps"] and all(math.isfinite(entry["loss"]) for entry in log)
    again = train_depth_model(splits["train"], out, TINY_DEPTH, progress=False)  # finished: resumes at the end
    assert again["resumed_from"] == TINY_DEPTH["steps"]


def test_depth_tool_on_a_rendered_scene(depth_model, rendered_scenes):
    from spacetools.tools.depth_estimator import DepthEstimator

    tool = DepthEstimator("learned", {"model": str(depth_model[0])})
    sample = rendered_scenes[0][0]
    observation = sample.observation
    out = tool.estimate_depth_with_pointcloud(Image.fromarray(observation.rgb))
    assert not out.error, out.text
    depth, focal, cloud = out.value["depth_map"], out.value["focal_length_px"], out.value["point_cloud"]
    assert depth.shape == observation.depth.shape and depth.dtype == np.float32 and (depth > 0).all()
    assert abs(focal - observation.intrinsics[0, 0]) < 1e-6 * focal  # the renders' known intrinsics
    # The cloud is the OpenCV back-projection of the depth map: re-projecting gives the pixel centres back.
    height, width = depth.shape
    assert cloud.shape == (height * width, 3)
    np.testing.assert_allclose(cloud[:, 2], depth.reshape(-1), rtol=1e-6)
    rows, columns = np.divmod(np.arange(height * width), width)
    np.testing.assert_allclose(cloud[:, 0] / cloud[:, 2] * focal + width / 2, columns + 0.5, atol=1e-3)
    np.testing.assert_allclose(cloud[:, 1] / cloud[:, 2] * focal + height / 2, rows + 0.5, atol=1e-3)
    assert set(out.variables) == {"depth_map", "focal_length_px", "point_cloud"}
    overlay = np.asarray(out.images[0])
    assert overlay.shape[0] >= 256 and overlay.shape[1] > overlay.shape[0]  # enlarged map + scale-bar panel
    assert (overlay[:, -40:] == 255).all(axis=2).mean() > 0.5  # the white panel holding the labels
    plain = tool.estimate_depth(observation.rgb)
    np.testing.assert_array_equal(plain.value["depth_map"], depth)
    assert "focal length" in plain.text and "point_cloud" not in plain.variables


def test_colourised_depth_runs_red_near_to_blue_far():
    from spacetools.tools.depth_estimator import colourise_depth

    ramp = np.tile(np.linspace(0.5, 3.0, 64), (64, 1))
    image = colourise_depth(ramp).astype(int)
    near, far = image[128, 4], image[128, 250]
    assert near[0] > near[2] and far[2] > far[0]


def test_pointer_training_metrics(pointer_models):
    for name, (out, metrics) in pointer_models.items():
        saved = json.loads((out / f"{name}.json").read_text())
        test = saved["test"]
        assert saved["tool"] == name and (out / "model.safetensors").exists()
        assert 0 <= test["point_in_mask_rate"] <= 1 and test["expression_queries"] > 0
        assert 0 <= test["mean_distance_to_mask"] <= math.sqrt(2)
        assert 0 <= test["detect_all_recall"] <= 1 and 0 <= test["detect_all_precision"] <= 1
    assert pointer_models["point2"][1]["vocabulary_size"] > 5
    assert pointer_models["point1"][1]["backend"] != pointer_models["point2"][1]["backend"]


def test_pointers_point_inside_the_image_with_named_variables_and_red_markers(pointer_models, rendered_scenes):
    from spacetools.tools.pointing import Pointer

    rgb = rendered_scenes[1][0].observation.rgb
    for (out, _) in pointer_models.values():
        tool = Pointer("learned", {"model": str(out)})
        one = tool.detect_one(rgb, "The red box")
        assert not one.error, one.text
        x, y = one.value
        assert 0 <= x <= 1 and 0 <= y <= 1 and one.variables == {"red_box_detection": [x, y]}
        marker = np.asarray(one.images[0])[min(int(y * 128), 127), min(int(x * 128), 127)]
        assert marker[0] > 200 and marker[1] < 60 and marker[2] < 60
        every = tool.detect_all(rgb, "mug")
        assert not every.error and 1 <= len(every.value) <= 10
        assert every.variables["mug_detections"] == every.value
        assert all(0 <= px <= 1 and 0 <= py <= 1 for px, py in every.value)
        assert tool.detect_one(rgb, "The red box").value == one.value  # deterministic
        assert "red box" in one.text


def test_heatmap_peaks_find_every_blob():
    from spacetools.tools.training.pointing import heatmap_peaks

    grid = np.zeros((16, 16))
    grid[3, 3], grid[12, 10], grid[8, 14] = 0.5, 0.3, 0.02
    peaks = heatmap_peaks(grid / grid.sum())
    assert len(peaks) == 2  # the weak third blob is under the relative threshold
    assert abs(peaks[0][0] - 3.5 / 16) < 1e-9 and abs(peaks[1][1] - 12.5 / 16) < 1e-9


def test_pointing_queries_cover_expressions_and_phrases(splits):
    from spacetools.tools.training.data import load_split, pointing_queries

    split = load_split(splits["train"])
    queries = pointing_queries(split)
    assert any(q.expression for q in queries) and any(not q.expression for q in queries)
    for query in queries:
        for index in query.targets:
            assert (split.instance[query.scene] == index).sum() >= 12  # every target is visible


def test_free_space_queries_target_open_table_beside_their_anchors(splits):
    from spacetools.scenes.free_space import relation_band_world
    from spacetools.scenes.scene import Scene
    from spacetools.tools.training.data import free_space_queries, load_split

    split = load_split(splits["train"])
    queries = free_space_queries(split, per_scene=3, seed=0)
    assert queries and all(q.region is not None and not q.targets for q in queries)
    assert free_space_queries(split, per_scene=0) == []
    assert [q.text for q in free_space_queries(split, per_scene=3, seed=0)] == [q.text for q in queries]
    per_scene = np.bincount([q.scene for q in queries])
    assert per_scene.max() <= 3
    for query in queries:
        instance = split.instance[query.scene]
        region = query.region
        assert region.shape == instance.shape and region.sum() >= 25
        # open table: no object pixel inside, and none within 2 px of it
        near = np.zeros_like(region)
        for dy in range(-2, 3):
            for dx in range(-2, 3):
                near |= np.roll(np.roll(instance >= 0, dy, 0), dx, 1)
        assert not (region & near).any()
        names = [split.objects[query.scene][a]["referring_expression"].lower().rstrip(".") for a in query.anchors]
        assert all(name in query.text for name in names), (query.text, names)
        if len(query.anchors) == 1 and " left of " in query.text and query.text.count(" left ") == 1:
            # a band to the camera's left of the anchor lies left of the anchor's pixels
            columns = np.nonzero(region)[1]
            anchor_columns = np.nonzero(instance == query.anchors[0])[1]
            assert columns.mean() < anchor_columns.mean()
    scene = Scene.from_dict(split.scenes[0])
    assert relation_band_world(scene, 0, "left").area > 0  # the scene's geometry round-trips from its file


def test_a_pointer_learns_free_space_and_reports_it(splits, pointer_models):
    for name, (out, metrics) in pointer_models.items():
        assert metrics["free_space_queries"] > 0, name  # trained on free-space queries beside the object ones
        test = metrics["test"]
        assert test["free_space_queries"] > 0
        assert 0.0 <= test["free_space_hit_rate"] <= 1.0 and 0.0 <= test["free_space_on_anchor_rate"] <= 1.0


@pytest.mark.slow  # four actors importing torch: ~5 min on the shared 2-core box, so outside the quick run
def test_learned_tools_through_toolshed(depth_model, pointer_models, rendered_scenes):
    import os
    import tempfile

    import ray

    from spacetools.tools.pointing import detection_response
    from spacetools.toolshed import serve

    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    started_here = not ray.is_initialized()
    if started_here:  # the settings of tests/tools/conftest.py, so either may start the cluster
        ray.init(num_cpus=4, include_dashboard=False, _temp_dir=tempfile.mkdtemp(prefix="rayts_", dir="/tmp"),
                 namespace="spacetools", log_to_driver=False, object_store_memory=1 << 30)
    config = {"toolshed": {"name": "test-learned-tools", "default_timeout_s": 300}, "tools": {
        "depth_estimator": {"class": "spacetools.tools.depth_estimator:DepthEstimator",
                            "init": {"backend_options": {"model": str(depth_model[0])}}, "resources": {"num_cpus": 0}},
        **{name: {"class": "spacetools.tools.pointing:Pointer", "init": {"backend_options": {"model": str(out)}},
                  "resources": {"num_cpus": 0}} for name, (out, _) in pointer_models.items()},
        "image_ops": {"class": "spacetools.tools.image_ops:ImageOps", "resources": {"num_cpus": 0}},
    }}
    shed = serve(config, detached=False, replace=True)
    sample = rendered_scenes[2][0]
    session = shed.create_session_sync(images=[Image.fromarray(sample.observation.rgb)])
    try:
        depth = shed.call_sync("depth_estimator.estimate_depth_with_pointcloud", session=session, image=0)
        assert not depth.error, depth.text
        assert depth.image_indices == [1]  # the colourised depth joined the conversation
        pointed = shed.call_sync("point1.detect_one", session=session, image=0, obj_name="box")
        assert not pointed.error, pointed.text
        x, y = shed.get_variable_sync(session, "box_detection")
        # phase 1's examples and the base corpus show the policy this very text
        confidence = float(re.search(r"confidence ([0-9.]+)", pointed.text).group(1))
        assert pointed.render_text() == detection_response("box", (x, y), confidence, image_index=2)
        # Chain: lift the pointed pixel to 3D with the estimated depth, as a policy would.
        lifted = shed.call_sync("image_ops.point_to_3d", session=session, x=x, y=y, depth_map="$depth_map",
                                focal_length_px="$focal_length_px")
        assert not lifted.error, lifted.text
        point = shed.get_variable_sync(session, "point_3d")
        depth_map = shed.get_variable_sync(session, "depth_map")
        row, column = min(int(y * 128), 127), min(int(x * 128), 127)
        assert abs(point[2] - depth_map[row, column]) < 0.05 * depth_map[row, column]
        every = shed.call_sync("point2.detect_all", session=session, image=0, obj_name="can")
        assert not every.error and isinstance(shed.get_variable_sync(session, "can_detections"), list)
        bad = shed.call_sync("point2.detect_one", session=session, image=0, obj_name="")
        assert bad.error and "names no object" in bad.text
    finally:
        shed.release_session_sync(session)
        shed.stop()
        if started_here:
            ray.shutdown()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_bad_input_never_raises(junk, depth_model, pointer_models, data):
    from spacetools.tools.depth_estimator import DepthEstimator
    from spacetools.tools.pointing import Pointer

    depth_tool = DepthEstimator("learned", {"model": str(depth_model[0])}, max_image_pixels=4096)
    pointer = Pointer("learned", {"model": str(pointer_models["point2"][0])}, max_image_pixels=4096)
    image = data.draw(st.one_of(junk, st.just(Image.new("RGB", (64, 48)))))
    choice = data.draw(st.integers(0, 3))
    if choice == 0:
        out = depth_tool.estimate_depth(image)
    elif choice == 1:
        out = depth_tool.estimate_depth_with_pointcloud(image)
    else:
        name = data.draw(st.one_of(junk, st.text(max_size=300), st.just("mug")))
        out = pointer.detect_one(image, name) if choice == 2 else pointer.detect_all(image, name)
    assert isinstance(out, ToolOutput) and out.text
