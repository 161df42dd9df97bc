"""Task generators mirroring each column of the paper's main table, behind one small ``Task`` class.

A task turns one annotated scene into at most one example (question, the answer a correct model
gives, the reward's ground truth); ``reward``/``evaluate`` score outputs through ``spacetools.rewards``.
Answers are computed from exact geometry with margins: ambiguous cases are skipped, never guessed.
Yes/no and two-way choices alternate with the example index, so every split is balanced by design.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from PIL import Image, ImageDraw
from shapely.geometry import Polygon
from shapely.geometry import box as shapely_box
from shapely.ops import unary_union

from ..rewards import score
from ..scenes.catalog import BIN_WALL
from ..scenes.free_space import (
    between_band_world,
    footprint,
    free_space_world,
    mask_to_polygons,
    polygon_interior_point,
    region_mask,
    relation_band_world,
)
from ..scenes.language import RELATION_PHRASES, relation_holds
from ..scenes.scene import SceneSample
from .schema import decode_ground_truth, encode_mask

MIN_VISIBLE_PIXELS = 20
POINT_SUFFIX = (" Your answer should be formatted as a list of tuples, i.e. [(x1, y1)], where each tuple "
                "contains the x and y coordinates of a point satisfying the conditions above. The coordinates "
                "should be between 0 and 1, indicating the normalized pixel locations of the points in the image.")


@dataclass
class Example:
    """What a task makes from one scene. ``image`` replaces the scene's RGB when the task marks it."""

    question: str
    answer: str
    ground_truth: dict
    metadata: dict = field(default_factory=dict)
    image: np.ndarray | None = None


def format_point(point: Sequence[float]) -> str:
    """``(0.1234, 0.5678)`` (four decimals: a tenth of a pixel at 1000 px).

    >>> format_point((0.123456, 0.5))
    '(0.1235, 0.5)'
    """
    return f"({round(float(point[0]), 4)}, {round(float(point[1]), 4)})"


def format_points(points: Iterable[Sequence[float]]) -> str:
    """``[(x, y), ...]`` with four decimals."""
    return "[" + ", ".join(format_point(p) for p in points) + "]"


def format_boxes(boxes: Iterable[Sequence[float]]) -> str:
    """``[[x1, y1, x2, y2], ...]`` with four decimals."""
    return "[" + ", ".join("[" + ", ".join(str(round(float(v), 4)) for v in b) + "]" for b in boxes) + "]"


def mask_inner_point(mask: np.ndarray) -> tuple[float, float]:
    """Normalised centre of the mask pixel farthest from the mask's border."""
    distance = cv2.distanceTransform(np.pad(mask.astype(np.uint8), 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    row, col = np.unravel_index(int(np.argmax(distance)), distance.shape)
    return (col + 0.5) / mask.shape[1], (row + 0.5) / mask.shape[0]


def _seen(sample: SceneSample, minimum: int = MIN_VISIBLE_PIXELS) -> list[int]:
    """Objects with at least ``minimum`` visible pixels."""
    return [a.index for a in sample.annotations.objects if a.visible_pixels >= minimum]


def _visible(sample: SceneSample, minimum: int = MIN_VISIBLE_PIXELS) -> list[int]:
    """Objects a question may name: enough visible pixels and an unambiguous referring expression."""
    return [a.index for a in sample.annotations.objects
            if a.visible_pixels >= minimum and a.expression_unambiguous]


def _want_yes(index: int) -> bool:
    return index % 2 == 0


class Task:
    """Base class: ``make`` one example from a scene; ``reward``/``evaluate`` score model outputs."""

    name: str = ""
    task_type: str = ""
    data_source: str = "spacetools_synthetic"
    description: str = ""

    def make(self, sample: SceneSample, rng: np.random.Generator, index: int) -> Example | None:
        raise NotImplementedError

    def reward(self, output_text: str, ground_truth: dict) -> float:
        """Reward in [0, 1] of raw model text (with ``<answer>…</answer>``) against ground truth."""
        return score(self.task_type, output_text, decode_ground_truth(ground_truth)).value

    def evaluate(self, ground_truths: Sequence[dict], outputs: Sequence[str]) -> dict:
        """Mean reward over examples, and the count."""
        values = [self.reward(o, g) for o, g in zip(outputs, ground_truths, strict=True)]
        return {"score": float(np.mean(values)) if values else 0.0, "count": len(values)}


def _expr(sample: SceneSample, index: int) -> str:
    return sample.annotations.objects[index].referring_expression


def _nameable_pair(sample: SceneSample, a: int, b: int) -> bool:
    """Whether a question may name objects ``a`` and ``b`` together: neither phrase is defined by the other.

    A relational phrase ("the yellow can inside the bin") beside its own anchor ("the bin") makes a question
    that answers itself or parses two ways ("Is the yellow can inside the bin inside the bin?").
    """
    first, second = _expr(sample, a), _expr(sample, b)
    return not (first.endswith(" " + second) or second.endswith(" " + first))


def _capital(text: str) -> str:
    return text[:1].upper() + text[1:]


class RoboSpatialConfiguration(Task):
    name, task_type = "robospatial_configuration", "yes_no"
    description = "Is X left of / right of / in front of / behind / on top of / inside Y (camera frame)?"

    def make(self, sample, rng, index):
        visible = _visible(sample)
        scene = sample.scene
        centres = scene.object_centres_camera()
        want = _want_yes(index)
        relations = ["left", "right", "front", "behind", "on", "in"]
        rng.shuffle(relations)
        for relation in relations:
            pairs = [(a, b) for a in visible for b in visible if a != b and _nameable_pair(sample, a, b)]
            rng.shuffle(pairs)
            for a, b in pairs:
                if relation in ("on", "in") and scene.objects[b].shape != ("bin" if relation == "in" else "box"):
                    continue
                if relation == "on" and not any(o.support == b for o in scene.objects) and want:
                    continue
                holds = relation_holds(scene, a, b, relation, centres)
                if holds is None or holds != want:
                    continue
                phrase = RELATION_PHRASES[relation]
                question = (f"Is {_expr(sample, a)} {phrase} {_expr(sample, b)} in the image? "
                            "Answer yes or no.")
                answer = "yes" if want else "no"
                return Example(question, answer, {"answer": answer},
                               {"subject": a, "anchor": b, "relation": relation})
        return None


def _inscribed_and_circumscribed(spec) -> tuple[float, float]:
    hx, hy, _ = spec.half_extents
    if spec.shape in ("sphere", "cylinder"):
        return hx, hx
    return min(hx, hy), math.hypot(hx, hy)


def _fits(region, spec) -> bool | None:
    """Whether ``spec``'s footprint fits in ``region``: True if its circumscribed disk fits, False if
    not even its inscribed disk does, ``None`` (ambiguous) in between."""
    if region is None or region.is_empty:
        return False
    inner, outer = _inscribed_and_circumscribed(spec)
    if not region.buffer(-(outer + 0.004)).is_empty:
        return True
    if region.buffer(-inner).is_empty:
        return False
    return None


class RoboSpatialCompatibility(Task):
    name, task_type = "robospatial_compatibility", "yes_no"
    description = "Can X fit on top of / inside / next to Y, given sizes and free space?"

    def make(self, sample, rng, index):
        scene = sample.scene
        visible = _visible(sample)
        want = _want_yes(index)
        candidates = []
        for a in visible:
            if scene.objects[a].shape == "bin":
                continue
            for b in visible:
                if a == b or not _nameable_pair(sample, a, b):
                    continue
                shape_b = scene.objects[b].shape
                if shape_b == "box" and scene.objects[a].support != b and not any(
                        o.support == b for o in scene.objects):
                    candidates.append((a, b, "on"))
                if shape_b == "bin" and scene.objects[a].support != b:
                    candidates.append((a, b, "in"))
                if scene.objects[b].support < 0 and shape_b != "bin":
                    candidates += [(a, b, r) for r in ("left", "right", "front", "behind")]
        order = rng.permutation(len(candidates))
        cache: dict = {}
        for k in order:
            a, b, relation = candidates[int(k)]
            fits = self._fits(sample, a, b, relation, cache)
            if fits is None or fits != want:
                continue
            subject, anchor = _expr(sample, a), _expr(sample, b)
            if relation == "on":
                question = f"Can {subject} fit on top of {anchor}?"
            elif relation == "in":
                question = f"Can {subject} fit inside {anchor}?"
            else:
                question = f"Can {subject} be placed {RELATION_PHRASES[relation]} {anchor}?"
            answer = "yes" if want else "no"
            return Example(question + " Answer yes or no.", answer, {"answer": answer},
                           {"subject": a, "anchor": b, "relation": relation})
        return None

    @staticmethod
    def _fits(sample, a, b, relation, cache: dict | None = None):
        """Whether object ``a`` fits ``relation`` of ``b``; ``cache`` shares footprints across calls."""
        scene = sample.scene
        cache = {} if cache is None else cache
        if "footprints" not in cache:
            cache["footprints"] = [footprint(scene, i) for i in range(len(scene.objects))]
        footprints = cache["footprints"]
        subject, anchor = scene.objects[a], scene.objects[b]
        if relation == "on":
            return _fits(footprints[b], subject)
        if relation == "in":
            pose = anchor.box_pose()
            hx, hy = anchor.half_extents[0] - BIN_WALL, anchor.half_extents[1] - BIN_WALL
            corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ pose[:2, :2].T + pose[:2, 3]
            interior = Polygon(corners)
            inside = [footprints[i].buffer(0.005) for i, o in enumerate(scene.objects) if o.support == b]
            if inside:
                interior = interior.difference(unary_union(inside))
            if subject.half_extents[2] * 2 > 2.5 * anchor.half_extents[2] * 2:
                return False  # far taller than the bin: it would not sit inside
            return _fits(interior, subject)
        reach = 2 * max(subject.half_extents[:2]) + 0.04
        band = relation_band_world(scene, b, relation, reach=reach)
        if ("free_without", a) not in cache:
            hx, hy, _ = scene.table_half_extents
            table = shapely_box(-hx + 0.01, -hy + 0.01, hx - 0.01, hy - 0.01)
            obstacles = [footprints[i].buffer(0.01) for i, o in enumerate(scene.objects) if o.support < 0 and i != a]
            cache[("free_without", a)] = table.difference(unary_union(obstacles)) if obstacles else table
        return _fits(band.intersection(cache[("free_without", a)]), subject)


def _region_example_mask(sample, geometry) -> np.ndarray:
    return region_mask(geometry, sample.scene, sample.observation)


class RoboSpatialVacant(Task):
    name, task_type = "robospatial_vacant", "point"
    description = "Point to vacant table space in a relation to an object; scored by point-in-polygon."

    def make(self, sample, rng, index):
        scene = sample.scene
        anchors = [i for i in _visible(sample) if scene.objects[i].support < 0]
        relations = ["left", "right", "front", "behind"]
        order = [(a, r) for a in anchors for r in relations]
        rng.shuffle(order)
        for anchor, relation in order:
            band = relation_band_world(scene, anchor, relation).intersection(free_space_world(scene))
            polygons = mask_to_polygons(_region_example_mask(sample, band), min_pixels=25)
            if not polygons:
                continue
            polygon = polygons[0]
            phrase = RELATION_PHRASES[relation]
            question = (f"In the image, there is {_expr(sample, anchor)}. Pinpoint a point within the vacant "
                        f"space situated {phrase} {_expr(sample, anchor)}." + POINT_SUFFIX)
            point = polygon_interior_point(polygon)
            return Example(question, format_points([point]),
                           {"polygon": [list(p) for p in np.round(polygon, 5).tolist()], "metric": "binary"},
                           {"anchor": anchor, "relation": relation})
        return None


def draw_points(rgb: np.ndarray, points: dict[str, tuple[float, float]]) -> np.ndarray:
    """BLINK-style marks: a red circle at each normalised point with its label beside it."""
    image = Image.fromarray(rgb)
    draw = ImageDraw.Draw(image)
    height, width = rgb.shape[:2]
    radius = max(2, width // 40)
    for label, (x, y) in points.items():
        u, v = x * width, y * height
        draw.ellipse([u - radius, v - radius, u + radius, v + radius], outline=(255, 0, 0), width=max(1, radius // 2))
        draw.text((u + radius + 1, v - 3 * radius), label, fill=(255, 0, 0))
    return np.asarray(image)


def draw_boxes(rgb: np.ndarray, boxes: Sequence[tuple[Sequence[float], tuple[int, int, int]]]) -> np.ndarray:
    """Draw normalised boxes in the given colours (CV-Bench 3D highlights)."""
    image = Image.fromarray(rgb)
    draw = ImageDraw.Draw(image)
    height, width = rgb.shape[:2]
    for box, colour in boxes:
        draw.rectangle([box[0] * width, box[1] * height, box[2] * width - 1, box[3] * height - 1], outline=colour)
    return np.asarray(image)


def _choice_letters(choices: Sequence[str]) -> str:
    return "\n".join(f"({chr(65 + i)}) {c}" for i, c in enumerate(choices))


class BlinkRelativeDepth(Task):
    name, task_type = "blink_depth", "multiple_choice"
    description = "Two marked points A and B: which is closer to the camera?"

    def make(self, sample, rng, index):
        obs = sample.observation
        height, width = obs.depth.shape
        border = max(6, width // 12)
        surfaces = [obs.instance_mask == i for i in _seen(sample, 40)] + [obs.table_mask]
        kernel = np.ones((3, 3), np.uint8)
        pools = []
        for mask in surfaces:
            inner = cv2.erode(mask.astype(np.uint8), kernel).astype(bool)
            inner[:border], inner[-border:], inner[:, :border], inner[:, -border:] = False, False, False, False
            ys, xs = np.nonzero(inner)
            if len(xs):
                pools.append((xs, ys))
        if len(pools) < 2:
            return None
        a_closer = _want_yes(index)
        for _ in range(30):
            i, j = rng.choice(len(pools), 2, replace=False)
            ka, kb = int(rng.integers(len(pools[i][0]))), int(rng.integers(len(pools[j][0])))
            pa = (int(pools[i][0][ka]), int(pools[i][1][ka]))
            pb = (int(pools[j][0][kb]), int(pools[j][1][kb]))
            da, db = float(obs.depth[pa[1], pa[0]]), float(obs.depth[pb[1], pb[0]])
            if math.hypot(pa[0] - pb[0], pa[1] - pb[1]) < width / 6 or max(da, db) < 1.1 * min(da, db):
                continue
            if (da < db) != a_closer:
                pa, pb, da, db = pb, pa, db, da
            points = {"A": ((pa[0] + 0.5) / width, (pa[1] + 0.5) / height),
                      "B": ((pb[0] + 0.5) / width, (pb[1] + 0.5) / height)}
            choices = ["A", "B"]
            question = ("Two points are circled on the image, labeled by A and B beside each circle. Which point "
                        "is closer to the camera?\nSelect from the following choices.\n" + _choice_letters(choices))
            answer = "A" if da < db else "B"
            return Example(question, f"({answer})", {"answer": answer, "choices": choices},
                           {"points": points, "depths_m": [da, db]}, image=draw_points(obs.rgb, points))
        return None


class CVBench2DRelation(Task):
    name, task_type = "cvbench_2d_relation", "multiple_choice"
    description = "Where is X with respect to Y in the image (left/right or above/below)?"

    def make(self, sample, rng, index):
        anns = sample.annotations.objects
        visible = [i for i in _visible(sample, 30) if anns[i].bbox_2d is not None]
        pairs = [(a, b) for a in visible for b in visible if a != b and _nameable_pair(sample, a, b)]
        rng.shuffle(pairs)
        first_correct = _want_yes(index)
        for a, b in pairs:
            ba, bb = anns[a].bbox_2d, anns[b].bbox_2d
            ca = ((ba[0] + ba[2]) / 2, (ba[1] + ba[3]) / 2)
            cb = ((bb[0] + bb[2]) / 2, (bb[1] + bb[3]) / 2)
            options = []
            if ba[2] <= bb[0] or bb[2] <= ba[0]:  # no horizontal overlap: left/right is unambiguous
                options.append(("left", "right") if ca[0] < cb[0] else ("right", "left"))
            if ba[3] <= bb[1] or bb[3] <= ba[1]:
                options.append(("above", "below") if ca[1] < cb[1] else ("below", "above"))
            if not options:
                continue
            correct, wrong = options[int(rng.integers(len(options)))]
            choices = [correct, wrong] if first_correct else [wrong, correct]
            question = (f"Considering the relative positions of {_expr(sample, a)} and {_expr(sample, b)} in the "
                        f"image, where is {_expr(sample, a)} located with respect to {_expr(sample, b)}?\n"
                        "Select from the following choices.\n" + _choice_letters(choices))
            letter = "A" if first_correct else "B"
            return Example(question, f"({letter})", {"answer": letter, "choices": choices},
                           {"subject": a, "anchor": b, "relation": correct})
        return None


class CVBench3DDepth(Task):
    name, task_type = "cvbench_3d_depth", "multiple_choice"
    description = "Which of two highlighted objects is closer to the camera?"

    def make(self, sample, rng, index):
        anns = sample.annotations.objects
        visible = [i for i in _visible(sample, 30) if anns[i].bbox_2d is not None]
        pairs = [(a, b) for a in visible for b in visible if a < b and _nameable_pair(sample, a, b)]
        rng.shuffle(pairs)
        first_correct = _want_yes(index)
        for a, b in pairs:
            za, zb = anns[a].pose_camera[2, 3], anns[b].pose_camera[2, 3]
            if abs(za - zb) < 0.06:
                continue
            near, far = (a, b) if za < zb else (b, a)
            first, second = (near, far) if first_correct else (far, near)
            names = [_expr(sample, first), _expr(sample, second)]
            image = draw_boxes(sample.observation.rgb, [(anns[first].bbox_2d, (255, 0, 0)),
                                                        (anns[second].bbox_2d, (0, 0, 255))])
            choices = [n.removeprefix("the ") for n in names]
            question = (f"Which object is closer to the camera taking this photo, {names[0]} (highlighted by a red "
                        f"box) or {names[1]} (highlighted by a blue box)?\nSelect from the following choices.\n"
                        + _choice_letters(choices))
            letter = "A" if first_correct else "B"
            return Example(question, f"({letter})", {"answer": letter, "choices": choices},
                           {"objects": [first, second], "depths_m": [float(anns[first].pose_camera[2, 3]),
                                                                     float(anns[second].pose_camera[2, 3])]},
                           image=image)
        return None


class RefSpatialLocation(Task):
    name, task_type = "refspatial_location", "point"
    description = "Point to an object described by attributes and relations; success = point in its mask."

    def make(self, sample, rng, index):
        candidates = [i for i in _visible(sample, 30) if sample.scene.objects[i].shape != "bin"]
        if not candidates:
            return None
        relational = [i for i in candidates if " of " in _expr(sample, i) or "most " in _expr(sample, i)
                      or " behind " in _expr(sample, i) or " inside " in _expr(sample, i)]
        pool = relational if relational and rng.random() < 0.7 else candidates
        target = pool[int(rng.integers(len(pool)))]
        mask = sample.observation.instance_mask == target
        question = f"Please point to {_expr(sample, target)}." + POINT_SUFFIX
        gt = {**encode_mask(mask), "metric": "binary"}
        return Example(question, format_points([mask_inner_point(mask)]), gt,
                       {"target": target, "step": 2 if target in relational else 1})


class RefSpatialPlacement(Task):
    name, task_type = "refspatial_placement", "point"
    description = "Point to a free placement location (beside or between objects); success = point in mask."

    def make(self, sample, rng, index):
        scene = sample.scene
        anchors = [i for i in _visible(sample) if scene.objects[i].support < 0]
        free = free_space_world(scene)
        options = [("between", a, b) for a in anchors for b in anchors if a < b and _nameable_pair(sample, a, b)]
        options += [(r, a, -1) for a in anchors for r in ("left", "right", "front", "behind")]
        rng.shuffle(options)
        for relation, a, b in options:
            if relation == "between":
                band = between_band_world(scene, a, b)
                phrase = f"between {_expr(sample, a)} and {_expr(sample, b)}"
            else:
                band = relation_band_world(scene, a, relation, reach=0.1)
                phrase = f"{RELATION_PHRASES[relation]} {_expr(sample, a)}"
            mask = region_mask(band.intersection(free), scene, sample.observation)
            if mask.sum() < 25:
                continue
            question = f"Please point to a free area on the table {phrase}." + POINT_SUFFIX
            return Example(question, format_points([mask_inner_point(mask)]), {**encode_mask(mask), "metric": "binary"},
                           {"relation": relation, "anchors": [a] if b < 0 else [a, b]})
        return None


class BopAskPose(Task):
    name, task_type = "bopask_pose", "pose"
    description = "The 8 projected corners of an object's 3D box (convex-hull IoU)."

    def make(self, sample, rng, index):
        anns = sample.annotations.objects
        pool = [i for i in _visible(sample, 40) if anns[i].in_frame]
        if not pool:
            return None
        target = pool[int(rng.integers(len(pool)))]
        corners = np.round(anns[target].corners_2d, 4).tolist()
        question = (f"Estimate the 3D pose of {_expr(sample, target)}: output the 8 corners of its 3D bounding "
                    "box projected into the image as a list [(x1, y1), ..., (x8, y8)] in normalized coordinates "
                    "(0 to 1): the four bottom corners, then the four top corners in the same order.")
        return Example(question, format_points(corners), {"corners": corners},
                       {"target": target, "pose_camera": np.round(anns[target].pose_camera, 5).tolist(),
                        "dimensions_m": list(anns[target].dimensions_m)})


class BopAskGrasp(Task):
    name, task_type = "bopask_grasp", "grasp"
    description = "A parallel-jaw grasp as 5 key points (centre, finger bases, finger tips); MACE."

    def make(self, sample, rng, index):
        anns = sample.annotations.objects
        pool = [i for i in _visible(sample, 40) if anns[i].grasps and anns[i].in_frame
                and all(0 <= v <= 1 for v in np.ravel(anns[i].grasps[0].keypoints_2d))]
        if not pool:
            return None
        target = pool[int(rng.integers(len(pool)))]
        grasp = anns[target].grasps[0]
        keypoints = np.round(grasp.keypoints_2d, 4).tolist()
        question = (f"Predict a grasp for {_expr(sample, target)} with a parallel gripper. Output 5 key points "
                    "[(x, y), ...] in normalized coordinates: the grasp center, the left finger base, the right "
                    "finger base, the left fingertip and the right fingertip.")
        return Example(question, format_points(keypoints),
                       {"keypoints": keypoints, "width": round(grasp.width_normalised, 5)},
                       {"target": target, "grasp_pose_camera": np.round(grasp.pose_camera, 5).tolist(),
                        "width_m": grasp.width_m})


class Grounding(Task):
    name, task_type = "grounding", "boxes"
    description = "2D boxes of every object of a category (mean IoU)."

    def make(self, sample, rng, index):
        anns = sample.annotations.objects
        visible = [i for i in _seen(sample) if anns[i].bbox_2d is not None]
        if not visible:
            return None
        categories = sorted({anns[i].category for i in visible})
        category = categories[int(rng.integers(len(categories)))]
        targets = [i for i in visible if anns[i].category == category]
        boxes = [[round(v, 4) for v in anns[i].bbox_2d] for i in targets]
        noun = category if len(targets) == 1 else f"{category}s" if not category.endswith("x") else f"{category}es"
        question = (f"Locate every {category} in the image and output the 2D bounding box of each as "
                    "[[x1, y1, x2, y2], ...] in normalized coordinates (0 to 1).")
        return Example(question, format_boxes(boxes), {"boxes": boxes},
                       {"category": category, "targets": targets, "noun": noun})


TASKS: dict[str, Task] = {task.name: task for task in (
    RoboSpatialConfiguration(), RoboSpatialCompatibility(), RoboSpatialVacant(), BlinkRelativeDepth(),
    CVBench2DRelation(), CVBench3DDepth(), RefSpatialLocation(), RefSpatialPlacement(), BopAskPose(),
    BopAskGrasp(), Grounding(),
)}
TASK_NAMES = tuple(TASKS)


def get_task(name: str) -> Task:
    """The task called ``name`` (a ``qa_type``)."""
    if name not in TASKS:
        raise KeyError(f"task {name!r}: expected one of {', '.join(TASK_NAMES)}")
    return TASKS[name]
