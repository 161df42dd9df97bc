"""Task generators: correct answers score 1 and wrong ones 0 with the rewards library, and every answer
agrees with the scene geometry it was computed from."""

import math

import numpy as np
import pytest
from matplotlib.path import Path
from shapely.affinity import rotate, translate
from shapely.geometry import Polygon
from shapely.geometry import box as shapely_box

from spacetools.benchmarks.schema import decode_ground_truth
from spacetools.benchmarks.tasks import TASK_NAMES, TASKS, Task, get_task
from spacetools.rewards import parse_points, score
from spacetools.scenes.free_space import camera_ground_axes, footprint
from spacetools.scenes.geometry import CORNER_SIGNS, project_points, transform_points, unproject_pixel


def _examples(samples, name):
    task = get_task(name)
    out = []
    for index, sample in enumerate(samples):
        example = task.make(sample, np.random.default_rng([index, 7]), index)
        if example is not None:
            out.append((index, sample, example))
    return task, out


def _wrong_answer(task: Task, example) -> str:
    gt = example.ground_truth
    if task.task_type == "yes_no":
        return "no" if gt["answer"] == "yes" else "yes"
    if task.task_type == "multiple_choice":
        return "(B)" if gt["answer"] == "A" else "(A)"
    if task.task_type == "boxes":
        return "[[0.0, 0.0, 0.01, 0.01]]"
    if task.task_type == "pose":
        return "[" + ", ".join(["(0.01, 0.01)"] * 4 + ["(0.02, 0.02)"] * 4) + "]"
    if task.task_type == "grasp":
        return "[(0.99, 0.01), (0.9, 0.0), (0.99, 0.1), (0.9, 0.05), (0.99, 0.12)]"
    return "[(0.002, 0.002)]"  # a corner of the image: never table nor object in our views


def test_every_main_table_column_has_a_task():
    assert set(TASK_NAMES) == {
        "robospatial_configuration", "robospatial_compatibility", "robospatial_vacant", "blink_depth",
        "cvbench_2d_relation", "cvbench_3d_depth", "refspatial_location", "refspatial_placement",
        "bopask_pose", "bopask_grasp", "grounding"}
    assert all(isinstance(t, Task) and t.task_type for t in TASKS.values())


@pytest.mark.parametrize("name", TASK_NAMES)
def test_correct_answers_score_one_and_wrong_answers_fail(task_samples, name):
    task, examples = _examples(task_samples, name)
    assert len(examples) >= len(task_samples) - 2, f"{name} made too few examples"
    for _, _, example in examples:
        correct = task.reward(f"<think>.</think><answer>{example.answer}</answer>", example.ground_truth)
        assert correct >= 0.97, (name, example.answer)
        wrong = task.reward(f"<answer>{_wrong_answer(task, example)}</answer>", example.ground_truth)
        assert wrong < 0.3, (name, _wrong_answer(task, example))
    result = task.evaluate([e.ground_truth for _, _, e in examples], [f"<answer>{e.answer}</answer>" for _, _, e in examples])
    assert result["count"] == len(examples) and result["score"] > 0.97


@pytest.mark.parametrize("name", ["robospatial_configuration", "robospatial_compatibility"])
def test_yes_no_tasks_alternate_answers_for_balance(task_samples, name):
    _, examples = _examples(task_samples, name)
    for index, _, example in examples:
        assert example.answer == ("yes" if index % 2 == 0 else "no")


def test_configuration_answers_agree_with_positions(task_samples):
    _, examples = _examples(task_samples, "robospatial_configuration")
    for _, sample, example in examples:
        a, b, relation = (example.metadata[k] for k in ("subject", "anchor", "relation"))
        centres = sample.scene.object_centres_camera()
        pixels = project_points(centres, sample.scene.camera.intrinsics)
        truth = {"left": pixels[a, 0] < pixels[b, 0], "right": pixels[a, 0] > pixels[b, 0],
                 "front": centres[a, 2] < centres[b, 2], "behind": centres[a, 2] > centres[b, 2],
                 "on": sample.scene.objects[a].support == b, "in": sample.scene.objects[a].support == b}[relation]
        assert truth == (example.answer == "yes"), (sample.scene.scene_id, example.question)


def _brute_force_fits(region, spec, step=0.003) -> bool:
    hx, hy, _ = spec.half_extents
    if spec.shape in ("sphere", "cylinder"):
        shapes = [Polygon([(hx * math.cos(t), hx * math.sin(t)) for t in np.linspace(0, 2 * math.pi, 24)])]
    else:
        shapes = [rotate(shapely_box(-hx, -hy, hx, hy), angle, origin=(0, 0)) for angle in range(0, 180, 15)]
    min_x, min_y, max_x, max_y = region.bounds
    for x in np.arange(min_x, max_x, step):
        for y in np.arange(min_y, max_y, step):
            if any(region.contains(translate(s, x, y)) for s in shapes):
                return True
    return False


def test_compatibility_answers_agree_with_a_brute_force_fit(task_samples):
    from shapely.ops import unary_union

    from spacetools.benchmarks.tasks import RoboSpatialCompatibility

    _, examples = _examples(task_samples, "robospatial_compatibility")
    checked = 0
    for _, sample, example in examples[:6]:
        a, b, relation = (example.metadata[k] for k in ("subject", "anchor", "relation"))
        scene = sample.scene
        if relation not in ("left", "right", "front", "behind", "on"):
            continue
        if relation == "on":
            region = footprint(scene, b)
        else:
            from spacetools.scenes.free_space import relation_band_world

            hx, hy, _ = scene.table_half_extents
            table = shapely_box(-hx + 0.01, -hy + 0.01, hx - 0.01, hy - 0.01)
            obstacles = unary_union([footprint(scene, i).buffer(0.01) for i, o in enumerate(scene.objects)
                                     if o.support < 0 and i != a])
            band = relation_band_world(scene, b, relation, reach=2 * max(scene.objects[a].half_extents[:2]) + 0.04)
            region = band.intersection(table.difference(obstacles))
        assert RoboSpatialCompatibility._fits(sample, a, b, relation) == (example.answer == "yes")
        assert _brute_force_fits(region, scene.objects[a]) == (example.answer == "yes"), example.question
        checked += 1
    assert checked >= 2


def _table_point(sample, point):
    """World point on the table plane seen at normalised image point ``point``."""
    camera = sample.scene.camera
    ray = unproject_pixel(point[0] * camera.width, point[1] * camera.height, 1.0, camera.intrinsics)
    c2w = camera.camera_to_world
    direction, origin = c2w[:3, :3] @ ray, c2w[:3, 3]
    return origin + direction * (-origin[2] / direction[2])


@pytest.mark.parametrize("name", ["robospatial_vacant", "refspatial_placement"])
def test_vacant_and_placement_regions_are_free_and_on_the_asked_side(task_samples, name):
    _, examples = _examples(task_samples, name)
    for _, sample, example in examples:
        gt = decode_ground_truth(example.ground_truth)
        size = sample.scene.camera.width
        ys, xs = np.mgrid[0:size, 0:size]
        centres = np.column_stack([xs.ravel() + 0.5, ys.ravel() + 0.5]) / size
        region = (Path(np.asarray(gt["polygon"])).contains_points(centres).reshape(size, size)
                  if "polygon" in gt else gt["mask"])
        assert region.any()
        assert not (region & (sample.observation.instance_mask >= 0)).any()
        assert sample.observation.table_mask[region].all()
        relation = example.metadata["relation"]
        if relation == "between":
            continue
        anchor = example.metadata.get("anchor", example.metadata.get("anchors", [None])[0])
        world = _table_point(sample, parse_points(example.answer)[0])
        right, forward = camera_ground_axes(sample.scene)
        fp = np.asarray(footprint(sample.scene, anchor).exterior.coords)
        r, f = fp @ right[:2], fp @ forward[:2]
        wr, wf = world[:2] @ right[:2], world[:2] @ forward[:2]
        assert {"left": wr < r.min(), "right": wr > r.max(), "front": wf < f.min(), "behind": wf > f.max()}[relation]


def test_blink_marks_points_and_answer_matches_depth(task_samples):
    _, examples = _examples(task_samples, "blink_depth")
    for _, sample, example in examples:
        points = example.metadata["points"]
        depth = sample.observation.depth
        size = depth.shape[0]
        d = {k: depth[int(p[1] * size), int(p[0] * size)] for k, p in points.items()}
        closer = "A" if d["A"] < d["B"] else "B"
        assert example.ground_truth["answer"] == closer and example.answer == f"({closer})"
        assert max(d.values()) >= 1.1 * min(d.values())
        assert example.image is not None and (example.image != sample.observation.rgb).any()


def test_cvbench_answers_agree_with_boxes_and_depth(task_samples):
    _, examples = _examples(task_samples, "cvbench_2d_relation")
    for _, sample, example in examples:
        a, b = example.metadata["subject"], example.metadata["anchor"]
        ba, bb = sample.annotations.objects[a].bbox_2d, sample.annotations.objects[b].bbox_2d
        chosen = example.ground_truth["choices"][ord(example.ground_truth["answer"]) - 65]
        centre = lambda box, k: (box[k] + box[k + 2]) / 2
        assert {"left": centre(ba, 0) < centre(bb, 0), "right": centre(ba, 0) > centre(bb, 0),
                "above": centre(ba, 1) < centre(bb, 1), "below": centre(ba, 1) > centre(bb, 1)}[chosen]
    _, examples = _examples(task_samples, "cvbench_3d_depth")
    for _, sample, example in examples:
        first, second = example.metadata["objects"]
        z = [sample.annotations.objects[i].pose_camera[2, 3] for i in (first, second)]
        assert example.ground_truth["answer"] == ("A" if z[0] < z[1] else "B")


def test_refspatial_location_mask_is_the_described_object(task_samples):
    _, examples = _examples(task_samples, "refspatial_location")
    for _, sample, example in examples:
        target = example.metadata["target"]
        mask = decode_ground_truth(example.ground_truth)["mask"]
        np.testing.assert_array_equal(mask, sample.observation.instance_mask == target)
        spec = sample.scene.objects[target]
        assert f"{spec.category}" in example.question
        x, y = parse_points(example.answer)[0]
        assert sample.observation.instance_mask[int(y * 128), int(x * 128)] == target


def test_pose_grasp_and_grounding_targets_match_annotations(task_samples):
    _, examples = _examples(task_samples, "bopask_pose")
    for _, sample, example in examples:
        ann = sample.annotations.objects[example.metadata["target"]]
        np.testing.assert_allclose(example.ground_truth["corners"], ann.corners_2d, atol=1e-4)
        # the stored 6-D pose and box size reproduce the asked-for corners through the camera intrinsics
        local = CORNER_SIGNS * np.asarray(example.metadata["dimensions_m"]) / 2.0
        camera_points = transform_points(np.asarray(example.metadata["pose_camera"]), local)
        pixels = project_points(camera_points, sample.scene.camera.intrinsics) / 128.0
        np.testing.assert_allclose(pixels, example.ground_truth["corners"], atol=2e-3)
    _, examples = _examples(task_samples, "bopask_grasp")
    for _, sample, example in examples:
        keypoints = np.asarray(example.ground_truth["keypoints"])
        assert keypoints.shape == (5, 2) and ((0 <= keypoints) & (keypoints <= 1)).all()
        assert example.ground_truth["width"] == pytest.approx(np.linalg.norm(keypoints[4] - keypoints[3]), abs=2e-4)
    _, examples = _examples(task_samples, "grounding")
    for _, sample, example in examples:
        for target, box in zip(example.metadata["targets"], example.ground_truth["boxes"]):
            ys, xs = np.nonzero(sample.observation.instance_mask == target)
            assert box[0] <= xs.min() / 128 + 1e-3 and box[2] >= (xs.max() + 1) / 128 - 1e-3
            assert box[1] <= ys.min() / 128 + 1e-3 and box[3] >= (ys.max() + 1) / 128 - 1e-3
        others = [a.index for a in sample.annotations.objects
                  if a.category == example.metadata["category"] and a.visible_pixels >= 20]
        assert sorted(others) == sorted(example.metadata["targets"])


def test_scores_use_rewards_library_for_every_task(task_samples):
    sample = task_samples[0]
    for task in TASKS.values():
        example = task.make(sample, np.random.default_rng(1), 0)
        if example is None:
            continue
        gt = decode_ground_truth(example.ground_truth)
        assert score(task.task_type, f"<answer>{example.answer}</answer>", gt).value == pytest.approx(
            task.reward(f"<answer>{example.answer}</answer>", example.ground_truth))


def test_questions_never_name_an_object_by_its_partner():
    """"Is the yellow can inside the bin inside the bin?" answers itself and parses two ways: such pairs are skipped."""
    from types import SimpleNamespace

    from spacetools.benchmarks.tasks import _nameable_pair

    def sample(*phrases):
        objects = [SimpleNamespace(referring_expression=p) for p in phrases]
        return SimpleNamespace(annotations=SimpleNamespace(objects=objects))

    scene = sample("the yellow can inside the bin", "the bin", "the red mug", "the red mug left of the bin")
    assert not _nameable_pair(scene, 0, 1) and not _nameable_pair(scene, 1, 0)
    assert not _nameable_pair(scene, 3, 1)
    assert _nameable_pair(scene, 0, 2) and _nameable_pair(scene, 2, 3)  # "the red mug" is not a suffix there


@pytest.mark.parametrize("name", ["robospatial_configuration", "robospatial_compatibility", "cvbench_2d_relation"])
def test_pair_questions_name_two_independent_phrases(task_samples, name):
    from spacetools.benchmarks.tasks import _nameable_pair

    _, examples = _examples(task_samples, name)
    for _, sample, example in examples:
        assert _nameable_pair(sample, example.metadata["subject"], example.metadata["anchor"]), example.question
