"""The robot study's task suite: the paper's 20 manipulation tasks, rebuilt as simulated tabletop scenes.

Each :class:`RobotTask` mirrors one row of the paper's per-task table (Appendix, "Robot Manipulation
Setup") with objects our simulator has (procedural boxes, cans, balls and bins; the bundled mug, duck,
lego and teddy meshes); :data:`PAPER_MAPPING` documents each substitution. A seed re-draws the camera,
the jitter of every slot, the yaws and one or two distractors, so ``build_episode(task_id, seed)`` is a
deterministic, settled scene. What a policy may see is only :meth:`Episode.rollout_task` (the instruction
and the camera image); the indices a judge needs ride in ``Episode.judge`` and never reach the policy.

Reuse (e.g. mock-robot traces): ``build_episode`` / ``iter_episodes`` give scenes and instructions;
``Episode.scene.to_dict()`` is what ``robot.load_scene`` / ``mock_robot.load_scene`` take.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator

import numpy as np
import pybullet
from shapely.geometry import Point, Polygon

from spacetools.scenes.catalog import COLOURS
from spacetools.scenes.geometry import make_pose, quat_to_matrix, yaw_quat
from spacetools.scenes.scene import CameraSpec, ObjectSpec, Observation, Scene
from spacetools.scenes.world import mesh_box

__all__ = [
    "CATEGORIES",
    "PAPER_MAPPING",
    "TASKS",
    "Episode",
    "ObjectRole",
    "PlaceGoal",
    "RobotTask",
    "build_episode",
    "iter_episodes",
    "task_ids",
]

CATEGORIES = ("pick", "relational_pick", "pick_and_place")
CATEGORY_LABELS = {"pick": "Pick", "relational_pick": "Rel. Pick", "pick_and_place": "Pick & Place"}

# Bundled meshes (pybullet_data) with their upright orientation and a scale range that fits the gripper.
MESHES = {
    "mug": ("objects/mug.urdf", (0.0, 0.0, 0.0), (0.6, 0.7), True),
    "duck": ("duck_vhacd.urdf", (math.pi / 2, 0.0, 0.0), (0.75, 0.85), False),
    "lego": ("lego/lego.urdf", (0.0, 0.0, 0.0), (1.3, 1.5), True),
    "teddy": ("teddy_vhacd.urdf", (0.0, 0.0, 0.0), (0.7, 0.8), False),  # lying: it tips when sat up
}
NATURAL_COLOURS = {"duck": "yellow", "teddy": "brown"}
# Procedural sizes per size word: box (x, y, z), can (radius, height), ball (radius,).
SIZES = {
    ("box", ""): ((0.045, 0.055), (0.04, 0.05), (0.04, 0.06)),
    ("box", "large"): ((0.055, 0.062), (0.05, 0.06), (0.08, 0.09)),
    ("can", ""): ((0.024, 0.028), (0.07, 0.09)),
    ("can", "small"): ((0.02, 0.022), (0.05, 0.06)),
    ("can", "tall"): ((0.026, 0.029), (0.14, 0.15)),
    ("ball", ""): ((0.025, 0.03),),
    ("bin", ""): ((0.17, 0.19), (0.15, 0.17), (0.05, 0.06)),
}


@dataclasses.dataclass(frozen=True)
class ObjectRole:
    """One object of a task: what it is and where it goes, in camera-aligned table coordinates.

    ``slot`` = (right, forward) metres from the table centre along the camera's ground axes (right in
    the image, away from the camera); each seed adds up to ``jitter`` metres of noise per axis.
    """

    role: str
    category: str
    colour: str = ""
    size: str = ""
    slot: tuple[float, float] = (0.0, 0.0)
    jitter: float = 0.015


@dataclasses.dataclass(frozen=True)
class PlaceGoal:
    """Where the picked object must end: ``relation`` in/front/next_to/left of the ``references``."""

    relation: str
    references: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class RobotTask:
    """One of the 20 tasks: its instruction, the paper's wording, the objects and the goal."""

    task_id: str
    category: str
    instruction: str
    paper_instruction: str
    objects: tuple[ObjectRole, ...]
    target: str
    place: PlaceGoal | None = None
    #: (category, colour) pairs a seed may add as distractors (must not match the instruction).
    distractors: tuple[tuple[str, str], ...] = ()
    note: str = ""

    @property
    def points(self) -> int:
        """Points available: 1 for a pick, 2 (pick + place) for a pick and place."""
        return 2 if self.place is not None else 1


def _r(role, category, colour="", size="", slot=(0.0, 0.0), jitter=0.015) -> ObjectRole:
    return ObjectRole(role, category, colour, size, slot, jitter)


_PLAIN = (("box", "red"), ("box", "green"), ("ball", "orange"), ("mug", "white"), ("can", "green"),
          ("ball", "yellow"), ("box", "yellow"))

TASKS: dict[str, RobotTask] = {task.task_id: task for task in [
    # ------------------------------------------------------------------ pick
    RobotTask("pick_dark_blue_object", "pick", "Pick up the dark blue object.", "Pick up the dark blue object",
              (_r("target", "box", "blue", slot=(0.0, -0.02)), _r("d1", "can", "red", slot=(-0.13, 0.04)),
               _r("d2", "ball", "yellow", slot=(0.13, 0.05))),
              "target", distractors=(("box", "red"), ("mug", "white"), ("can", "green"))),
    RobotTask("pick_soft_toy", "pick", "Pick up the soft toy.", "Pick up the soft toy",
              (_r("target", "teddy", slot=(0.08, 0.0)), _r("d1", "lego", "red", slot=(-0.08, 0.02))),
              "target", distractors=(("box", "green"), ("can", "white")),
              note="teddy (soft) beside a lego brick (solid); our pointers never saw a teddy, as the "
                   "paper's pointer could not tell soft from rigid toys"),
    RobotTask("pick_solid_toy", "pick", "Pick up the solid toy.", "Pick up the solid toy",
              (_r("target", "lego", "red", slot=(-0.08, 0.0)), _r("d1", "teddy", slot=(0.08, 0.03))),
              "target", distractors=(("box", "green"), ("can", "white"))),
    RobotTask("pick_tall_cylinder", "pick", "Pick up the tall cylindrical container.",
              "Pick up the tall cylindrical tennis ball container",
              (_r("target", "can", "yellow", "tall", slot=(0.0, 0.02)), _r("d1", "box", "green", slot=(-0.13, 0.0)),
               _r("d2", "box", "red", slot=(0.13, -0.02))),
              "target", distractors=(("ball", "orange"), ("mug", "white"))),
    RobotTask("pick_white_can", "pick", "Pick up the white can.", "Pick up the coconut water",
              (_r("target", "can", "white", slot=(0.05, 0.0)), _r("d1", "box", "yellow", slot=(-0.1, 0.03))),
              "target", distractors=(("ball", "red"), ("box", "green"), ("mug", "purple")),
              note="coconut water -> a white can"),
    RobotTask("pick_red_mug", "pick", "Pick up the red mug.", "Pick up the plastic bottle",
              (_r("target", "mug", "red", slot=(0.0, 0.0)), _r("d1", "can", "blue", slot=(-0.13, 0.03))),
              "target", distractors=(("box", "yellow"), ("ball", "green")),
              note="plastic bottle -> a red mug (our catalogue has no bottle; another drink vessel)"),
    RobotTask("pick_red_box", "pick", "Pick up the red box.", "Pick up the red box",
              (_r("target", "box", "red", slot=(0.0, 0.0)), _r("d1", "can", "yellow", slot=(0.12, 0.04))),
              "target", distractors=(("ball", "blue"), ("mug", "white"), ("box", "green"))),
    # ------------------------------------------------------------------ relational pick
    RobotTask("rel_far_white_can", "relational_pick", "Pick up the far white can.", "Pick up the far coconut water",
              (_r("target", "can", "white", slot=(0.02, 0.11)), _r("twin", "can", "white", slot=(-0.02, -0.09))),
              "target", distractors=(("box", "red"), ("ball", "yellow"))),
    RobotTask("rel_near_white_can", "relational_pick", "Pick up the white can that is closer to the camera.",
              "Pick up the coconut water that is closer to the camera",
              (_r("target", "can", "white", slot=(0.03, -0.09)), _r("twin", "can", "white", slot=(-0.03, 0.11))),
              "target", distractors=(("box", "green"), ("mug", "red"))),
    RobotTask("rel_left_yellow_can", "relational_pick", "Pick up the left yellow can.",
              "Pick up the left pineapple juice can",
              (_r("target", "can", "yellow", slot=(-0.1, 0.0)), _r("twin", "can", "yellow", slot=(0.1, 0.02))),
              "target", distractors=(("box", "red"), ("ball", "blue")), note="pineapple juice can -> a yellow can"),
    RobotTask("rel_right_yellow_can", "relational_pick", "Pick up the right yellow can.",
              "Pick up the right pineapple juice can",
              (_r("target", "can", "yellow", slot=(0.1, 0.0)), _r("twin", "can", "yellow", slot=(-0.1, -0.02))),
              "target", distractors=(("box", "green"), ("mug", "white"))),
    RobotTask("rel_further_purple_can", "relational_pick", "Pick up the further purple can.",
              "Pick up the further purple drink",
              (_r("target", "can", "purple", slot=(-0.02, 0.1)), _r("twin", "can", "purple", slot=(0.02, -0.1))),
              "target", distractors=(("box", "yellow"), ("ball", "red")), note="purple drink -> a purple can"),
    RobotTask("rel_near_purple_mug", "relational_pick", "Pick up the near purple mug.", "Pick up the near purple bottle",
              (_r("target", "mug", "purple", slot=(0.03, -0.1)), _r("twin", "mug", "purple", slot=(-0.03, 0.1))),
              "target", distractors=(("box", "green"), ("can", "red")), note="purple bottle -> a purple mug"),
    # ------------------------------------------------------------------ pick and place
    RobotTask("pp_red_ball_black_bin", "pick_and_place", "Pick up the red ball and place it in the black bin.",
              "Pick up the hot dog and place it in the black bin",
              (_r("target", "ball", "red", slot=(-0.1, -0.03)), _r("bin", "bin", "black", slot=(0.09, 0.04), jitter=0.01)),
              "target", PlaceGoal("in", ("bin",)), distractors=(("box", "green"), ("can", "yellow")),
              note="hot dog -> a red ball"),
    RobotTask("pp_tall_can_white_bin", "pick_and_place",
              "Pick up the tall cylindrical container and place it in the white bin.",
              "Pick up the tall cylindrical container and place it in the transparent bin",
              (_r("target", "can", "blue", "tall", slot=(-0.1, 0.0)), _r("bin", "bin", "white", slot=(0.09, 0.03), jitter=0.01)),
              "target", PlaceGoal("in", ("bin",)), distractors=(("box", "red"), ("ball", "yellow")),
              note="transparent bin -> a white bin (the renderer has no transparency)"),
    RobotTask("pp_leftmost_can_white_bin", "pick_and_place",
              "Pick up the leftmost can and place it in the white bin.",
              "Pick up the leftmost condiment and place it in the transparent bin",
              (_r("target", "can", "red", "small", slot=(-0.14, -0.02)), _r("other", "can", "green", "small", slot=(-0.04, -0.06)),
               _r("bin", "bin", "white", slot=(0.1, 0.05), jitter=0.01)),
              "target", PlaceGoal("in", ("bin",)), distractors=(("box", "yellow"),),
              note="condiments -> small cans"),
    RobotTask("pp_small_can_front_of_white_box", "pick_and_place",
              "Pick up the small red can and place it in front of the white box.",
              "Pick up the cinnamon and place it in front of the rice box",
              (_r("target", "can", "red", "small", slot=(-0.12, -0.03)), _r("ref", "box", "white", "large", slot=(0.06, 0.08))),
              "target", PlaceGoal("front", ("ref",)), distractors=(("ball", "blue"),),
              note="cinnamon -> a small red can; rice box -> a large white box"),
    RobotTask("pp_white_box_next_to_red_can", "pick_and_place",
              "Pick up the white box and place it next to the red can.",
              "Pick up the rice box and place it next to the hot sauce",
              (_r("target", "box", "white", slot=(-0.1, 0.04)), _r("ref", "can", "red", slot=(0.08, -0.02))),
              "target", PlaceGoal("next_to", ("ref",)), distractors=(("ball", "yellow"),),
              note="rice box -> a white box; hot sauce -> a red can"),
    RobotTask("pp_duck_left_of_white_can", "pick_and_place",
              "Pick up the duck and place it left of the white can.",
              "Pick up the plushie and place it left of the coconut water",
              (_r("target", "duck", slot=(0.12, -0.04)), _r("ref", "can", "white", slot=(0.02, 0.06))),
              "target", PlaceGoal("left", ("ref",)), distractors=(("box", "red"),),
              note="plushie -> the rubber duck; coconut water -> a white can"),
    RobotTask("pp_lego_left_of_two_ducks", "pick_and_place",
              "Pick up the lego and place it left of the two ducks.",
              "Pick up the pony and place it left of the two plushies",
              (_r("target", "lego", "green", slot=(0.14, -0.09)), _r("ref1", "duck", slot=(-0.04, 0.07)),
               _r("ref2", "duck", slot=(0.1, 0.07))),
              "target", PlaceGoal("left", ("ref1", "ref2")), distractors=(),
              note="pony -> a lego brick; two plushies -> two ducks"),
]}

PAPER_MAPPING: list[dict] = [
    {"task_id": t.task_id, "category": t.category, "paper": t.paper_instruction, "ours": t.instruction,
     "note": t.note} for t in TASKS.values()]
"""One row per task: the paper's wording, ours and why they differ (for docs and the tasks table)."""


def task_ids(categories: Iterable[str] | None = None) -> list[str]:
    """Task ids in the paper's order, optionally of some categories only.

    >>> len(task_ids()), len(task_ids(["pick"])), len(task_ids(["relational_pick"])), len(task_ids(["pick_and_place"]))
    (20, 7, 6, 7)
    """
    wanted = set(categories or CATEGORIES)
    unknown = wanted - set(CATEGORIES)
    if unknown:
        raise ValueError(f"unknown task categories {sorted(unknown)}; expected {CATEGORIES}")
    return [t.task_id for t in TASKS.values() if t.category in wanted]


@dataclasses.dataclass
class Episode:
    """One seeded instance of a task: the settled scene, its first camera view and the judge's indices.

    ``judge`` maps roles to object indices (``target``, ``references``) and carries the place goal;
    it is for the simulator-side judge only.
    """

    episode_id: str
    task: RobotTask
    seed: int
    scene: Scene
    observation: Observation
    judge: dict

    @property
    def instruction(self) -> str:
        return self.task.instruction

    def rollout_task(self, system_prompt: str | None = None):
        """The :class:`~spacetools.agent.RolloutTask` a policy gets: the instruction and the camera image."""
        from PIL import Image

        from spacetools.agent.prompts import build_messages
        from spacetools.agent.rollout import RolloutTask

        image = Image.fromarray(self.observation.rgb)
        return RolloutTask(messages=build_messages(self.instruction, [image], system_prompt), id=self.episode_id,
                           images=[image],
                           metadata={"robot_task": self.task.task_id, "category": self.task.category,
                                     "seed": self.seed, "scene_id": self.scene.scene_id,
                                     "paper_instruction": self.task.paper_instruction})


# ----------------------------------------------------------------------------------- building
def _camera(rng: np.random.Generator, image_size: int) -> CameraSpec:
    """A fixed-mount RGB-D camera in front of the table (like the paper's ZED 2), jittered per seed."""
    distance = float(rng.uniform(0.72, 0.82))
    elevation = math.radians(float(rng.uniform(48.0, 60.0)))
    azimuth = math.radians(float(rng.uniform(-20.0, 20.0)))
    target = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), 0.02])
    eye = target + distance * np.array([-math.cos(elevation) * math.cos(azimuth),
                                        math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
    return CameraSpec(eye=tuple(float(v) for v in eye), target=tuple(float(v) for v in target),
                      width=image_size, height=image_size, fov_deg=55.0)


def _ground_axes(camera: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
    forward = np.asarray(camera.target) - np.asarray(camera.eye)
    forward[2] = 0.0
    forward /= np.linalg.norm(forward)
    right = np.array([forward[1], -forward[0], 0.0])
    return right, forward


def _spec(rng: np.random.Generator, name: str, category: str, colour: str, size: str) -> ObjectSpec:
    if category in MESHES:
        urdf, euler, scale_range, tintable = MESHES[category]
        scale = float(rng.uniform(*scale_range))
        upright = pybullet.getQuaternionFromEuler(euler)
        half, offset = mesh_box(urdf, scale, upright)
        colour = colour if tintable and colour else NATURAL_COLOURS.get(category, colour or "white")
        rgba = COLOURS.get(colour, (0.5, 0.35, 0.2, 1.0))
        return ObjectSpec(name=name, category=category, shape="mesh", colour=colour, rgba=rgba, size=(scale,),
                          half_extents=half, upright=tuple(upright), box_offset=offset, urdf=urdf,
                          tint=tintable and colour in COLOURS, mass=0.15, size_label=size)
    ranges = SIZES[(category, size)]
    dims = tuple(float(rng.uniform(lo, hi)) for lo, hi in ranges)
    if category == "bin":
        return ObjectSpec(name=name, category="bin", shape="bin", colour=colour, rgba=COLOURS[colour], size=dims,
                          half_extents=tuple(d / 2.0 for d in dims), fixed=True, mass=0.0)
    shape = {"box": "box", "can": "cylinder", "ball": "sphere"}[category]
    half = (tuple(d / 2.0 for d in dims) if shape == "box" else (dims[0], dims[0], dims[1] / 2.0)
            if shape == "cylinder" else (dims[0],) * 3)
    return ObjectSpec(name=name, category=category, shape=shape, colour=colour, rgba=COLOURS[colour], size=dims,
                      half_extents=half, mass=0.2, size_label=size)


def _footprint(spec: ObjectSpec, x: float, y: float, yaw: float) -> Polygon:
    hx, hy, _ = spec.half_extents
    if spec.shape in ("sphere", "cylinder"):
        return Point(x, y).buffer(hx, 16)
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    c, s = math.cos(yaw), math.sin(yaw)
    return Polygon(corners @ np.array([[c, s], [-s, c]]) + [x, y])


# Free slots (right, forward) where distractors may go, tried in a seeded order.
_DISTRACTOR_SLOTS = ((-0.15, 0.12), (0.15, 0.12), (-0.16, -0.1), (0.16, -0.1), (0.0, 0.16), (0.0, -0.14))
CLEARANCE_M = 0.035  # free table between footprints, room for the fingers


def _layout(task: RobotTask, rng: np.random.Generator, image_size: int) -> tuple[Scene, dict]:
    camera = _camera(rng, image_size)
    right, forward = _ground_axes(camera)
    roles = list(task.objects)
    extra = int(rng.integers(0, min(2, len(task.distractors)) + 1)) if task.distractors else 0
    for k, choice in enumerate(rng.permutation(len(task.distractors))[:extra]):
        category, colour = task.distractors[int(choice)]
        roles.append(ObjectRole(f"distractor{k}", category, colour, slot=(math.nan, math.nan)))
    free_slots = [_DISTRACTOR_SLOTS[int(i)] for i in rng.permutation(len(_DISTRACTOR_SLOTS))]
    objects, footprints, index_of = [], [], {}
    for role in roles:
        spec = _spec(rng, f"{role.colour or role.category}_{role.category}_{len(objects)}".replace(" ", "_"),
                     role.category, role.colour, role.size)
        candidates = [role.slot] if not math.isnan(role.slot[0]) else list(free_slots)
        placed = False
        for slot in candidates:
            for _ in range(8):
                offset = rng.uniform(-role.jitter, role.jitter, 2)
                xy = (slot[0] + offset[0]) * right[:2] + (slot[1] + offset[1]) * forward[:2]
                yaw = float(rng.uniform(0, 2 * math.pi)) if spec.shape not in ("sphere", "bin") else \
                    (math.atan2(forward[1], forward[0]) if spec.shape == "bin" else 0.0)
                footprint = _footprint(spec, float(xy[0]), float(xy[1]), yaw)
                if any(footprint.buffer(CLEARANCE_M).intersects(other) for other in footprints):
                    continue
                spec.set_box_pose(make_pose(quat_to_matrix(yaw_quat(yaw)), (xy[0], xy[1], spec.half_extents[2] + 5e-4)))
                footprints.append(footprint)
                placed = True
                break
            if placed:
                if math.isnan(role.slot[0]):
                    free_slots.remove(slot)
                break
        if not placed:
            if not math.isnan(role.slot[0]):
                raise RuntimeError(f"task {task.task_id}: could not place {role.role} without overlap")
            continue  # a distractor that does not fit is left out
        index_of[role.role] = len(objects)
        objects.append(spec)
    scene = Scene(scene_id="", seed=0, objects=objects, camera=camera)
    return scene, index_of


def build_episode(task_id: str, seed: int, image_size: int = 128, generator=None) -> Episode:
    """Build, settle and render one seeded instance of a task (deterministic in ``task_id`` and ``seed``).

    ``generator`` (a :class:`~spacetools.scenes.generator.SceneGenerator`) reuses its pybullet client.
    """
    from spacetools.scenes.generator import SceneConfig, SceneGenerator
    from spacetools.scenes.world import render

    if task_id not in TASKS:
        raise KeyError(f"unknown robot task {task_id!r}; expected one of {sorted(TASKS)}")
    task = TASKS[task_id]
    own = generator is None
    generator = generator or SceneGenerator(SceneConfig(image_size=image_size, settle_steps=240))
    try:
        for attempt in range(6):
            rng = np.random.default_rng([seed, attempt, sum(map(ord, task_id))])
            scene, index_of = _layout(task, rng, image_size)
            scene.scene_id = f"robot-{task_id}-s{seed}"
            scene.seed = seed
            scene.split = "robot"
            count = len(scene.objects)
            scene, bodies = generator.settle(scene)
            if len(scene.objects) == count:  # nothing toppled: the layout stands
                break
        else:
            raise RuntimeError(f"task {task_id} seed {seed}: objects kept toppling while settling")
        observation = render(generator.client, scene.camera, bodies, shadows=True)
    finally:
        if own:
            generator.close()
    references = [index_of[r] for r in task.place.references] if task.place else []
    judge = {"target": index_of[task.target], "target_name": scene.objects[index_of[task.target]].name,
             "relation": task.place.relation if task.place else None, "references": references,
             "reference_names": [scene.objects[i].name for i in references], "points": task.points}
    return Episode(episode_id=f"{task_id}-s{seed}", task=task, seed=seed, scene=scene, observation=observation,
                   judge=judge)


def iter_episodes(task_list: Iterable[str], seeds: Iterable[int], image_size: int = 128) -> Iterator[Episode]:
    """Episodes of every task for every seed (task-major), sharing one pybullet client."""
    from spacetools.scenes.generator import SceneConfig, SceneGenerator

    seeds = list(seeds)
    with SceneGenerator(SceneConfig(image_size=image_size, settle_steps=240)) as generator:
        for task_id in task_list:
            for seed in seeds:
                yield build_episode(task_id, seed, image_size, generator)
