"""The scripted universal teacher: an expert that solves every benchmark task with the real tools.

It is a stateless policy for :class:`~spacetools.agent.RolloutEngine`: each task is a *solver*, a generator
that yields one turn (reasoning + tool calls, or the answer) and receives the parsed tool responses. To write
turn k, the teacher replays the solver over the conversation's own earlier tool responses, with a random
generator seeded by (seed, question, image): the same conversation always gets the same strategy, and a
resumed or re-batched rollout continues exactly. It reads only the question, the tools' outputs and, for
marks drawn on an image (BLINK's circled points), the question image itself, as a VLM teacher would; it
never reads ground truth. Strategies per task are chosen at random; failed calls are retried (the other
pointer, the right variable) and a small fraction of traces make, then fix, a realistic calling mistake.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import random
import re
from collections.abc import Callable, Generator, Sequence
from typing import Any

import numpy as np

from spacetools.agent.prompts import format_tool_call
from spacetools.tools.pointing import variable_name

__all__ = ["Call", "Observation", "Question", "ScriptedTeacher", "Step", "find_marks", "parse_question"]

logger = logging.getLogger(__name__)

POINTERS = ("point1", "point2")
#: Fraction of traces that make (then fix) one calling mistake, so the student sees errors and recoveries.
SLIP_RATE = 0.1
#: Detections segmented per turn by the grounding solver (each costs two calls; long turns get cut by the cap).
GROUNDING_PER_TURN = 2
#: A pointer answer below this confidence is double-checked with the other pointer (in some traces).
LOW_CONFIDENCE = 0.2
#: Share of vacant-space and placement traces that ask a pointer for the free space itself, in the question's own
#: words (as RoboRefer is asked in the paper); the others segment the object and step off its edge.
POINT_AT_FREE_SPACE = 0.35
RELATIONS = {"to the left of": "left", "to the right of": "right", "in front of": "front", "behind": "behind",
             "on top of": "on", "inside": "in"}


# ----------------------------------------------------------------------------------------- turns
@dataclasses.dataclass
class Call:
    """One tool call the teacher writes."""

    name: str
    arguments: dict

    def render(self) -> str:
        return format_tool_call(self.name, self.arguments)


@dataclasses.dataclass
class Step:
    """One teacher turn: reasoning, then either calls or the final answer."""

    think: str
    calls: list[Call] = dataclasses.field(default_factory=list)
    answer: str | None = None

    def render(self) -> str:
        text = f"<think>{self.think}</think>"
        if self.answer is not None:
            return text + f"\n<answer>{self.answer}</answer>"
        return text + "\n" + "\n".join(call.render() for call in self.calls)


_FLOAT = r"-?\d+(?:\.\d+)?(?:e-?\d+)?"


@dataclasses.dataclass
class Observation:
    """One tool response as the teacher reads it (its text, whether it failed, and parsed values)."""

    text: str
    error: bool = False

    @property
    def variables(self) -> list[str]:
        line = next((l for l in self.text.splitlines() if l.startswith("Stored variables:")), "")
        return re.findall(r"\$(\w+)", line)

    def point(self) -> tuple[float, float] | None:
        """The point of a detection (``Detected 'x' at (0.1, 0.2)``)."""
        found = re.search(rf"at \(({_FLOAT}), ({_FLOAT})\)", self.text)
        return (float(found.group(1)), float(found.group(2))) if found and not self.error else None

    def points(self) -> list[tuple[float, float]]:
        """Every point of a detect-all answer."""
        if self.error or "Could not find" in self.text:
            return []
        head = self.text.split(":", 1)[-1].split("Stored variables")[0]
        return [(float(a), float(b)) for a, b in re.findall(rf"\(({_FLOAT}), ({_FLOAT})\)", head)]

    def confidence(self) -> float:
        found = re.search(rf"confidence ({_FLOAT})", self.text)
        return float(found.group(1)) if found else 0.0

    def number_after(self, label: str) -> float | None:
        found = re.search(re.escape(label) + rf"\s*({_FLOAT})", self.text)
        return float(found.group(1)) if found and not self.error else None

    def result(self) -> Any:
        """The ``Result:`` of a code-executor call, as a Python value where it parses."""
        found = re.search(r"^Result: (.*)$", self.text, re.MULTILINE)
        if not found or self.error:
            return None
        raw = found.group(1).strip()
        if raw in ("True", "False"):
            return raw == "True"
        try:
            return json.loads(raw.replace("(", "[").replace(")", "]"))
        except json.JSONDecodeError:
            try:
                return float(raw)
            except ValueError:
                return raw

    def matrix(self, label: str) -> list[list[float]] | None:
        """A ``label: [[a, b], ...]`` list of rows."""
        found = re.search(re.escape(label) + r"\s*(\[\[.*?\]\])", self.text)
        return json.loads(found.group(1)) if found and not self.error else None

    def vector(self, label: str) -> list[float] | None:
        found = re.search(re.escape(label) + r"\s*\[([^\]]*)\]", self.text)
        if not found or self.error:
            return None
        return [float(v) for v in re.findall(_FLOAT, found.group(1))]


Solver = Generator[Step, list[Observation], None]


# ----------------------------------------------------------------------------------------- questions
@dataclasses.dataclass
class Question:
    """What the teacher reads off a question: its task, the objects it names, relation and choices."""

    task: str
    objects: list[str] = dataclasses.field(default_factory=list)
    relation: str = ""
    choices: list[str] = dataclasses.field(default_factory=list)


def _object(phrase: str) -> str:
    """An object phrase as a pointer query (the article dropped).

    >>> _object("the small red lego")
    'small red lego'
    """
    phrase = phrase.strip()
    return phrase[4:] if phrase.lower().startswith("the ") else phrase


_REL = "|".join(re.escape(r) for r in RELATIONS)
_PATTERNS: list[tuple[str, re.Pattern]] = [
    ("robospatial_configuration", re.compile(rf"^Is (.+?) ({_REL}) (.+?) in the image\? Answer yes or no", re.S)),
    ("robospatial_compatibility", re.compile(r"^Can (.+?) fit (on top of|inside) (.+?)\? Answer yes or no", re.S)),
    ("robospatial_compatibility", re.compile(rf"^Can (.+?) be placed ({_REL}) (.+?)\? Answer yes or no", re.S)),
    ("robospatial_vacant", re.compile(rf"vacant space situated ({_REL}) (.+?)\. Your answer", re.S)),
    ("blink_depth", re.compile(r"^Two points are circled on the image, labeled by A and B", re.S)),
    ("cvbench_2d_relation", re.compile(r"where is (.+?) located with respect to (.+?)\?", re.S)),
    ("cvbench_3d_depth", re.compile(r"^Which object is closer to the camera taking this photo, (.+?) \(highlighted "
                                    r"by a red box\) or (.+?) \(highlighted by a blue box\)\?", re.S)),
    ("refspatial_placement", re.compile(r"^Please point to a free area on the table between (.+?) and (.+?)\. "
                                        r"Your answer", re.S)),
    ("refspatial_placement", re.compile(rf"^Please point to a free area on the table ({_REL}) (.+?)\. Your answer",
                                        re.S)),
    ("refspatial_location", re.compile(r"^Please point to (.+?)\. Your answer", re.S)),
    ("bopask_pose", re.compile(r"^Estimate the 3D pose of (.+?): output the 8 corners", re.S)),
    ("bopask_grasp", re.compile(r"^Predict a grasp for (.+?) with a parallel gripper", re.S)),
    ("grounding", re.compile(r"^Locate every (.+?) in the image and output the 2D bounding box", re.S)),
    ("pick_and_place", re.compile(r"^Pick up (.+?) and place it (" + _REL + r") (.+?)\.", re.S)),
    ("pick", re.compile(r"^Pick up (.+?)\.", re.S)),
]


def parse_question(text: str) -> Question | None:
    """The task and its arguments from a question's wording (the templates of ``benchmarks/tasks.py``).

    >>> q = parse_question("Is the mug to the right of the small red lego in the image? Answer yes or no.")
    >>> q.task, q.objects, q.relation
    ('robospatial_configuration', ['mug', 'small red lego'], 'right')
    >>> parse_question("Please point to a free area on the table between the mug and the ball. Your answer ...").objects
    ['mug', 'ball']
    >>> parse_question("What is the weather?") is None
    True
    """
    text = text.strip()
    choices = re.findall(r"^\([A-Z]\) (.+)$", text, re.MULTILINE)
    for task, pattern in _PATTERNS:
        found = pattern.search(text)
        if not found:
            continue
        groups = [g for g in found.groups()]
        if task in ("robospatial_configuration", "robospatial_compatibility"):
            return Question(task, [_object(groups[0]), _object(groups[2])], RELATIONS.get(groups[1], groups[1]))
        if task == "robospatial_vacant":
            return Question(task, [_object(groups[1])], RELATIONS[groups[0]])
        if task == "refspatial_placement":
            if groups[0] in RELATIONS:
                return Question(task, [_object(groups[1])], RELATIONS[groups[0]])
            return Question(task, [_object(groups[0]), _object(groups[1])], "between")
        if task == "pick_and_place":
            return Question(task, [_object(groups[0]), _object(groups[2])], RELATIONS[groups[1]])
        return Question(task, [_object(g) for g in groups], "", choices)
    return None


# ----------------------------------------------------------------------------------------- perception of marks
def _letter_templates(size: int = 11) -> dict[str, np.ndarray]:
    from PIL import Image, ImageDraw

    templates = {}
    for letter in "AB":
        canvas = Image.new("L", (size * 2, size * 2), 0)
        ImageDraw.Draw(canvas).text((2, 0), letter, fill=255)
        array = np.asarray(canvas) > 0
        ys, xs = np.nonzero(array)
        templates[letter] = array[ys.min(): ys.max() + 1, xs.min(): xs.max() + 1]
    return templates


def find_marks(image: Any) -> dict[str, tuple[float, float]]:
    """Where the circled, lettered points of a BLINK-style image are: ``{"A": (x, y), "B": (x, y)}``.

    The teacher's own look at the question image (pure-red rings with a letter beside each), as a VLM
    reads the marks; empty when it cannot tell them apart.
    """
    import cv2

    rgb = np.asarray(image.convert("RGB") if hasattr(image, "convert") else image).astype(np.int16)
    red = (rgb[..., 0] >= 245) & (rgb[..., 1] <= 20) & (rgb[..., 2] <= 20)
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(red.astype(np.uint8), connectivity=8)
    if count < 3:
        return {}
    order = sorted(range(1, count), key=lambda k: -stats[k, cv2.CC_STAT_AREA])
    rings = []
    for k in order:
        w, h = stats[k, cv2.CC_STAT_WIDTH], stats[k, cv2.CC_STAT_HEIGHT]
        if abs(w - h) <= 2 and w >= 5 and len(rings) < 2:  # a ring is as wide as it is tall
            rings.append(k)
    if len(rings) < 2:
        return {}
    height, width = red.shape
    templates = _letter_templates()
    scores = []
    for k in rings:
        x, y, w, h = stats[k, :4]
        radius = w / 2
        window = red[max(0, int(y - 3 * radius - 2)): int(y + radius + 2),
                     int(x + w - 1): min(width, int(x + w + 3 * radius + 12))].copy()
        window &= labels[max(0, int(y - 3 * radius - 2)): int(y + radius + 2),
                         int(x + w - 1): min(width, int(x + w + 3 * radius + 12))] != k
        best = {}
        for letter, template in templates.items():
            th, tw = template.shape
            value = 0.0
            for dy in range(0, max(1, window.shape[0] - th + 1)):
                for dx in range(0, max(1, window.shape[1] - tw + 1)):
                    patch = window[dy: dy + th, dx: dx + tw]
                    if patch.shape != template.shape:
                        continue
                    union = (patch | template).sum()
                    value = max(value, (patch & template).sum() / union if union else 0.0)
            best[letter] = value
        scores.append(best)
    a_first = scores[0]["A"] + scores[1]["B"] >= scores[0]["B"] + scores[1]["A"]
    first, second = (rings[0], rings[1]) if a_first else (rings[1], rings[0])
    return {"A": (round(float(centroids[first][0] + 0.5) / width, 3), round(float(centroids[first][1] + 0.5) / height, 3)),
            "B": (round(float(centroids[second][0] + 0.5) / width, 3),
                  round(float(centroids[second][1] + 0.5) / height, 3))}


# ----------------------------------------------------------------------------------------- helpers
def _fmt(point: Sequence[float]) -> str:
    return f"({round(float(point[0]), 4)}, {round(float(point[1]), 4)})"


def _det_var(name: str) -> str:
    return "$" + variable_name(name, "detection")


class _Context:
    """Per-conversation helpers shared by the solvers: the random strategy draws and recovery logic."""

    def __init__(self, question: Question, rng: random.Random, image: Any = None, slip: bool = False):
        self.q, self.rng, self.image = question, rng, image
        self.pointer = rng.choice(POINTERS)
        self.slip = slip

    def other(self, pointer: str) -> str:
        return POINTERS[1 - POINTERS.index(pointer)]

    def detect(self, name: str, pointer: str | None = None) -> Call:
        return Call(f"{pointer or self.pointer}.detect_one", {"image": 0, "obj_name": name})

    def run(self, think: str, calls: list[Call]) -> Generator[Step, list[Observation], list[Observation]]:
        """One turn of ``calls``; on a failed call, one recovery turn re-issues it and every call after it.

        Detections that fail or find nothing are retried with the other pointer; a ``slip`` (the first
        turn of some traces) sends a call with a wrong variable name and then fixes it from the error.
        """
        sent = list(calls)
        slipped = None
        if self.slip:
            self.slip = False
            for position, call in enumerate(sent):
                refs = [k for k, v in call.arguments.items() if isinstance(v, str) and v.startswith("$")]
                if refs:
                    key = refs[0]
                    wrong = {"$segmentation_mask": "$mask", "$point_cloud": "$pointcloud",
                             "$focal_length_px": "$focal_length", "$depth_map": "$depth"}.get(
                        call.arguments[key], "$detection")
                    sent[position] = Call(call.name, {**call.arguments, key: wrong})
                    slipped = position
                    break
        observations = yield Step(think, sent)
        failed = [k for k, o in enumerate(observations) if o.error or "Could not find" in o.text]
        if not failed:
            return observations
        first = failed[0]
        retry = []
        for call in calls[first:]:
            if call.name.endswith(".detect_one") or call.name.endswith(".detect_all"):
                tool, method = call.name.split(".")
                retry.append(Call(f"{self.other(tool)}.{method}", call.arguments))
            else:
                retry.append(call)
        bad = observations[first]
        if slipped is not None and first == slipped:
            key = next(k for k, v in sent[first].arguments.items() if v != calls[first].arguments.get(k))
            reason = (f"The {calls[first].name} call failed: I passed {sent[first].arguments[key]}, which is not a "
                      f"stored variable. The right name is {calls[first].arguments[key]}; I will call it again"
                      + (" and redo the calls after it." if len(retry) > 1 else "."))
        elif calls[first].name.endswith(("detect_one", "detect_all")):
            name = calls[first].arguments.get("obj_name")
            reason = (f"{calls[first].name.split('.')[0]} did not find the {name}. I will ask "
                      f"{retry[0].name.split('.')[0]} instead" + (" and redo the later calls." if len(retry) > 1
                                                                  else "."))
        else:
            message = bad.text.split("\n")[0].removeprefix("Error: ")[:160]
            reason = f"{calls[first].name} failed ({message}). I will try it once more."
        again = yield Step(reason, retry)
        return observations[:first] + list(again)


# ----------------------------------------------------------------------------------------- solvers
def _yes_no(value: bool) -> str:
    return "yes" if value else "no"


def _letter(choices: list[str], wanted: str) -> str:
    for position, choice in enumerate(choices):
        if choice.strip().lower() == wanted.strip().lower():
            return f"({chr(65 + position)})"
    return "(A)"


def solve_configuration(ctx: _Context) -> Solver:
    q = ctx.q
    a, b = q.objects
    relation = q.relation
    var_a, var_b = _det_var(a), _det_var(b)
    if relation in ("left", "right"):
        expression = "a[0] < b[0]" if relation == "left" else "a[0] > b[0]"
        side = "smaller" if relation == "left" else "larger"
        compare = Call("code_executor.eval", {"expression": expression, "variables": {"a": var_a, "b": var_b}})
        think = (f"Left and right are image x. I point at the {a} and the {b} and check whether the {a} has the "
                 f"{side} x.")
        if ctx.rng.random() < 0.5:
            obs = yield from ctx.run(think, [ctx.detect(a), ctx.detect(b), compare])
            result = obs[-1].result()
        else:
            yield from ctx.run(f"I need where the {a} and the {b} are. I will point at both.",
                               [ctx.detect(a), ctx.detect(b)])
            obs = yield from ctx.run(f"Both are found. {relation.capitalize()} of means a {side} x, so I compare "
                                     "their x coordinates.", [compare])
            result = obs[-1].result()
        if not isinstance(result, bool):
            yield Step(f"I could not compare the two positions, so I answer from my own look at the image.",
                       answer=_yes_no(ctx.rng.random() < 0.5))
            return
        verdict = "so it is" if result else "so it is not"
        yield Step(f"The comparison is {result}: the {a} has {'the' if result else 'not the'} {side} x, {verdict} "
                   f"{relation_phrase(relation)} the {b}.", answer=_yes_no(result))
        return
    if relation in ("front", "behind"):
        obs = yield from ctx.run(f"In front of means closer to the camera. I point at the {a} and the {b} and "
                                 "estimate depth.", [ctx.detect(a), ctx.detect(b),
                                                     Call("depth_estimator.estimate_depth", {"image": 0})])
        pa, pb = obs[0].point(), obs[1].point()
        if pa is None or pb is None or obs[2].error:
            yield Step("The tools did not give both positions, so I answer from my own estimate.",
                       answer=_yes_no(ctx.rng.random() < 0.5))
            return
        reads = [Call("image_ops.point_crop", {"data": "$depth_map", "x": p[0], "y": p[1]}) for p in (pa, pb)]
        obs = yield from ctx.run(f"I read the depth at the {a} and at the {b}.", reads)
        da, db = obs[0].number_after("):"), obs[1].number_after("):")
        if da is None or db is None:
            yield Step("I could not read both depths, so I answer from my own estimate.",
                       answer=_yes_no(ctx.rng.random() < 0.5))
            return
        closer = da < db
        holds = closer if relation == "front" else not closer
        yield Step(f"The {a} is {'closer to' if closer else 'farther from'} the camera than the {b}, so it is "
                   f"{'' if holds else 'not '}{relation_phrase(relation)} it.", answer=_yes_no(holds))
        return
    # on top of / inside: the subject sits within (or just above) the anchor's image region
    segment = Call("sam2.segment_from_points", {"image": 0, "points": var_b})
    check = _helper("within(a, m)", m="$segmentation_mask", a=var_a)
    obs = yield from ctx.run(f"To be {relation_phrase(relation)} the {b}, the {a} must lie on the {b}'s region in "
                             f"the image. I point at both, segment the {b} and check.",
                             [ctx.detect(a), ctx.detect(b), segment, check])
    result = obs[-1].result()
    if not isinstance(result, bool):
        yield Step("The check did not run, so I answer from my own estimate.", answer=_yes_no(False))
        return
    yield Step(f"The {a} is {'within' if result else 'outside'} the {b}'s region, so it is "
               f"{'' if result else 'not '}{relation_phrase(relation)} it.", answer=_yes_no(result))


def relation_phrase(relation: str) -> str:
    return {value: key for key, value in RELATIONS.items()}.get(relation, relation)


def _box_calls(name: str, ctx: _Context, with_depth: bool) -> list[Call]:
    calls = [Call("sam2.segment_from_points", {"image": 0, "points": _det_var(name)})]
    if with_depth:
        calls.append(Call("depth_estimator.estimate_depth_with_pointcloud", {"image": 0}))
    calls.append(Call("bbox3d.compute_bbox", {"point_cloud": "$point_cloud", "mask": "$segmentation_mask",
                                              "focal_length_px": "$focal_length_px", "table_aligned": True}))
    return calls


def solve_compatibility(ctx: _Context) -> Solver:
    q = ctx.q
    a, b = q.objects
    if q.relation in ("on", "in"):
        yield from ctx.run(f"Whether the {a} fits {relation_phrase(q.relation)} the {b} depends on their sizes. I "
                           "point at both first.", [ctx.detect(a), ctx.detect(b)])
        obs = yield from ctx.run(f"Now I segment the {a}, lift the image to 3D and fit its upright 3D box.",
                                 _box_calls(a, ctx, True))
        obs += yield from ctx.run(f"Then the {b}'s box, to compare the {a}'s footprint with it.",
                                  _box_calls(b, ctx, False))
        boxes = [o.vector("Extent (m):") for o in obs if "3D box" in o.text]
        if len(boxes) < 2 or any(e is None for e in boxes):
            yield Step("I could not measure both objects, so I answer from my own estimate.", answer=_yes_no(False))
            return
        ea, eb = boxes
        outer = float(np.hypot(ea[0] / 2, ea[1] / 2))
        room = min(eb[0], eb[1]) / 2 - (0.008 if q.relation == "in" else 0.0)
        fits = room > outer * 0.85
        if q.relation == "in" and ea[2] > 2.5 * eb[2]:
            fits = False
        yield Step(f"The {a}'s footprint is {'smaller' if fits else 'larger'} than the room "
                   f"{'on top of' if q.relation == 'on' else 'inside'} the {b}, so it "
                   f"{'fits' if fits else 'does not fit'}.", answer=_yes_no(fits))
        return
    # placed beside: is the table free next to the anchor, a footprint away?
    gap = 0.09 if q.relation in ("left", "right") else 0.07
    obs = yield from ctx.run(f"The {a} can go {relation_phrase(q.relation)} the {b} if the table there is free. I "
                             f"find the {b}, segment it and compute a spot a footprint away on that side.",
                             [ctx.detect(b), Call("sam2.segment_from_points", {"image": 0, "points": _det_var(b)}),
                              _beside(q.relation, gap)])
    spot = obs[-1].result()
    if not (isinstance(spot, list) and len(spot) == 2):
        yield Step("I could not compute the spot, so I answer from my own estimate.", answer=_yes_no(True))
        return
    if not (0.02 <= spot[0] <= 0.98 and 0.02 <= spot[1] <= 0.98):
        yield Step(f"That spot is outside the image: there is no table there, so the {a} cannot be placed "
                   f"{relation_phrase(q.relation)} the {b}.", answer="no")
        return
    obs = yield from ctx.run("I segment what is at that spot: the table gives a large region, an object a small one.",
                             [Call("sam2.segment_from_point", {"image": 0, "x": spot[0], "y": spot[1]})])
    share = obs[0].number_after("pixels (")
    if share is None:
        yield Step("The segmentation failed, so I answer from my own estimate.", answer=_yes_no(True))
        return
    free = share >= 20.0
    yield Step(f"The region there is {'large: open table' if free else 'small: another object is there'}, so the "
               f"{a} {'can' if free else 'cannot'} be placed there.", answer=_yes_no(free))


def _helper(expression: str, **variables: str) -> Call:
    """A code-executor call of one geometry helper (``tools.sandbox_helpers``) over stored variables."""
    return Call("code_executor.eval", {"expression": expression, "variables": variables})


def _beside(relation: str, gap: float) -> Call:
    """The spot ``gap`` beyond the segmented object's box on ``relation``'s side."""
    return _helper(f"beside(m, '{relation}', {gap})", m="$segmentation_mask")


def _reach(relation: str, reach: float) -> float:
    """A step away from an object's edge: depth (front/behind) is foreshortened in the image, so 0.7 x."""
    return reach if relation in ("left", "right") else round(reach * 0.7, 3)


def _free_space_phrase(q: Question) -> str:
    """The free space a vacant or placement question asks for, in its own words (what a pointer is asked).

    >>> _free_space_phrase(Question("robospatial_vacant", ["red box"], "left"))
    'vacant space situated to the left of the red box'
    >>> _free_space_phrase(Question("refspatial_placement", ["mug", "ball"], "between"))
    'free area on the table between the mug and the ball'
    """
    where = (f"between the {q.objects[0]} and the {q.objects[1]}" if q.relation == "between"
             else f"{relation_phrase(q.relation)} the {q.objects[0]}")
    return f"vacant space situated {where}" if q.task == "robospatial_vacant" else f"free area on the table {where}"


def solve_free_space_by_pointing(ctx: _Context) -> Solver:
    """Ask a pointer for the free space itself; its point is the answer (the other pointer if it finds none)."""
    phrase = _free_space_phrase(ctx.q)
    obs = yield from ctx.run(f"I ask {ctx.pointer} for the {phrase} directly.", [ctx.detect(phrase)])
    point = obs[0].point()
    if point is None:
        yield Step("The pointer found no free space, so I estimate it near the middle of the table.",
                   answer="[(0.5, 0.55)]")
        return
    yield Step(f"The pointer puts the {phrase} at {_fmt(point)}.", answer=f"[{_fmt(point)}]")


def solve_vacant(ctx: _Context, reach: float | None = None) -> Solver:
    q = ctx.q
    if reach is None and ctx.rng.random() < POINT_AT_FREE_SPACE:
        yield from solve_free_space_by_pointing(ctx)
        return
    anchor = q.objects[0]
    reach = reach if reach is not None else ctx.rng.choice((0.05, 0.06, 0.07))
    obs = yield from ctx.run(f"I find the {anchor}, segment it, and step {relation_phrase(q.relation)} its edge "
                             "to open table.", [ctx.detect(anchor),
                                                Call("sam2.segment_from_points", {"image": 0, "points": _det_var(anchor)}),
                                                _beside(q.relation, _reach(q.relation, reach))])
    spot = obs[-1].result()
    if not (isinstance(spot, list) and len(spot) == 2):
        point = obs[0].point() or (0.5, 0.6)
        dx = {"left": -0.12, "right": 0.12}.get(q.relation, 0.0)
        dy = {"front": 0.1, "behind": -0.1}.get(q.relation, 0.0)
        spot = [min(max(point[0] + dx, 0.01), 0.99), min(max(point[1] + dy, 0.01), 0.99)]
        yield Step(f"The geometry failed, so I estimate the spot from the {anchor}'s position.",
                   answer=f"[{_fmt(spot)}]")
        return
    if ctx.rng.random() < 0.4:
        obs = yield from ctx.run("I check that the spot is open table by segmenting it.",
                                 [Call("sam2.segment_from_point", {"image": 0, "x": spot[0], "y": spot[1]})])
        share = obs[0].number_after("pixels (")
        if share is not None and share < 20.0:
            obs = yield from ctx.run("That is a small region, an object: I step further out.",
                                     [Call("sam2.segment_from_points", {"image": 0, "points": _det_var(anchor)}),
                                      _beside(q.relation, _reach(q.relation, reach + 0.05))])
            further = obs[-1].result()
            if isinstance(further, list) and len(further) == 2:
                spot = further
    yield Step(f"The point {_fmt(spot)} is vacant table {relation_phrase(q.relation)} the {anchor}.",
               answer=f"[{_fmt(spot)}]")


def solve_placement(ctx: _Context) -> Solver:
    q = ctx.q
    if ctx.rng.random() < POINT_AT_FREE_SPACE:
        yield from solve_free_space_by_pointing(ctx)
        return
    if q.relation != "between":
        yield from solve_vacant(ctx, reach=ctx.rng.choice((0.04, 0.05)))
        return
    a, b = q.objects
    middle = _helper("midpoint(a, b)", a=_det_var(a), b=_det_var(b))
    obs = yield from ctx.run(f"The free area between the {a} and the {b} is around their midpoint. I point at both "
                             "and take the middle.", [ctx.detect(a), ctx.detect(b), middle])
    spot = obs[-1].result()
    if not (isinstance(spot, list) and len(spot) == 2):
        yield Step("I could not compute the midpoint, so I estimate it.", answer="[(0.5, 0.55)]")
        return
    yield Step(f"The midpoint {_fmt(spot)} lies between them on the table.", answer=f"[{_fmt(spot)}]")


def solve_blink(ctx: _Context) -> Solver:
    marks = find_marks(ctx.image) if ctx.image is not None else {}
    if len(marks) < 2:
        yield Step("I cannot tell the two marks apart, so I guess.", answer=ctx.rng.choice(("(A)", "(B)")))
        return
    a, b = marks["A"], marks["B"]
    seen = f"Point A is circled at {_fmt(a)} and point B at {_fmt(b)}."
    if ctx.rng.random() < 0.5:
        reads = [Call("depth_estimator.estimate_depth", {"image": 0})]
        reads += [Call("image_ops.point_crop", {"data": "$depth_map", "x": p[0], "y": p[1]}) for p in (a, b)]
        obs = yield from ctx.run(f"{seen} I estimate depth and read it at both points.", reads)
        depths = [obs[1].number_after("):"), obs[2].number_after("):")]
    else:
        reads = [Call("depth_estimator.estimate_depth_with_pointcloud", {"image": 0})]
        reads += [Call("image_ops.point_to_3d", {"x": p[0], "y": p[1], "depth_map": "$depth_map",
                                                 "focal_length_px": "$focal_length_px"}) for p in (a, b)]
        obs = yield from ctx.run(f"{seen} I estimate depth and lift both points to 3D.", reads)
        depths = [obs[1].number_after("at depth"), obs[2].number_after("at depth")]
    if None in depths:
        yield Step("I could not read both depths, so I guess.", answer=ctx.rng.choice(("(A)", "(B)")))
        return
    closer = "A" if depths[0] < depths[1] else "B"
    yield Step(f"Point {closer} has the smaller depth, so it is closer to the camera.", answer=f"({closer})")


def solve_relation_2d(ctx: _Context) -> Solver:
    q = ctx.q
    a, b = q.objects
    axis_x = any(c in ("left", "right") for c in q.choices)
    low, high = ("left", "right") if axis_x else ("above", "below")
    index = 0 if axis_x else 1
    compare = Call("code_executor.eval", {"expression": f"a[{index}] < b[{index}]",
                                          "variables": {"a": _det_var(a), "b": _det_var(b)}})
    obs = yield from ctx.run(f"I point at the {a} and the {b} and compare their {'x' if axis_x else 'y'} "
                             f"coordinates ({'x grows to the right' if axis_x else 'y grows downwards'}).",
                             [ctx.detect(a), ctx.detect(b), compare])
    result = obs[-1].result()
    if not isinstance(result, bool):
        yield Step("I could not compare the positions, so I guess.", answer=ctx.rng.choice(("(A)", "(B)")))
        return
    where = low if result else high
    phrase = {"left": "to the left of", "right": "to the right of"}.get(where, where)
    yield Step(f"The comparison is {result}: the {a} is {phrase} the {b}.", answer=_letter(q.choices, where))


def solve_depth_3d(ctx: _Context) -> Solver:
    q = ctx.q
    a, b = q.objects
    obs = yield from ctx.run(f"I point at the {a} and the {b} and estimate depth to see which is closer.",
                             [ctx.detect(a), ctx.detect(b), Call("depth_estimator.estimate_depth", {"image": 0})])
    pa, pb = obs[0].point(), obs[1].point()
    if pa is None or pb is None:
        yield Step("The tools did not give both positions, so I guess.", answer=ctx.rng.choice(("(A)", "(B)")))
        return
    if ctx.rng.random() < 0.5:
        obs = yield from ctx.run(f"I read the depth at the {a} and at the {b}.",
                                 [Call("image_ops.point_crop", {"data": "$depth_map", "x": p[0], "y": p[1]})
                                  for p in (pa, pb)])
        depths = [o.number_after("):") for o in obs]
    else:
        obs = yield from ctx.run(f"I lift the {a} and the {b} to 3D.",
                                 [Call("image_ops.point_to_3d", {"x": p[0], "y": p[1], "depth_map": "$depth_map",
                                                                 "focal_length_px": "$focal_length_px"})
                                  for p in (pa, pb)])
        depths = [o.number_after("at depth") for o in obs]
    if None in depths:
        yield Step("I could not read both depths, so I guess.", answer=ctx.rng.choice(("(A)", "(B)")))
        return
    near = a if depths[0] < depths[1] else b
    yield Step(f"The {near} has the smaller depth, so it is closer.", answer=_letter(q.choices, near))


def solve_location(ctx: _Context) -> Solver:
    name = ctx.q.objects[0]
    if ctx.rng.random() < 0.6:
        obs = yield from ctx.run(f"I point at the {name}.", [ctx.detect(name)])
        point = obs[0].point()
        if point is not None and obs[0].confidence() < LOW_CONFIDENCE and ctx.rng.random() < 0.5:
            other = ctx.other(ctx.pointer)
            obs2 = yield from ctx.run(f"{ctx.pointer} is unsure; I ask {other} too.", [ctx.detect(name, other)])
            second = obs2[0].point()
            if second is not None and obs2[0].confidence() > obs[0].confidence():
                point = second
        if point is None:
            yield Step(f"No pointer found the {name}; I answer the image centre.", answer="[(0.5, 0.5)]")
            return
        yield Step(f"The {name} is at {_fmt(point)}.", answer=f"[{_fmt(point)}]")
        return
    obs = yield from ctx.run(f"I point at the {name}, segment it and take the mask pixel nearest its centre.",
                             [ctx.detect(name), Call("sam2.segment_from_points", {"image": 0, "points": _det_var(name)}),
                              _helper("centre(m)", m="$segmentation_mask")])
    point = obs[-1].result()
    share = obs[1].number_after("pixels (")
    if not (isinstance(point, list) and len(point) == 2) or (share is not None and share > 20.0):
        point = obs[0].point()
        if point is None:
            yield Step(f"No tool located the {name}; I answer the image centre.", answer="[(0.5, 0.5)]")
            return
        yield Step(f"The mask spilled onto the table, so I keep the pointer's answer {_fmt(point)}.",
                   answer=f"[{_fmt(point)}]")
        return
    yield Step(f"The centre of the {name}'s mask is {_fmt(point)}.", answer=f"[{_fmt(point)}]")


def solve_pose(ctx: _Context) -> Solver:
    name = ctx.q.objects[0]
    aligned = ctx.rng.random() < 0.8
    chain = [Call("sam2.segment_from_points", {"image": 0, "points": _det_var(name)}),
             Call("depth_estimator.estimate_depth_with_pointcloud", {"image": 0}),
             Call("bbox3d.compute_bbox", {"point_cloud": "$point_cloud", "mask": "$segmentation_mask",
                                          "focal_length_px": "$focal_length_px", "table_aligned": aligned})]
    if ctx.rng.random() < 0.5:
        obs = yield from ctx.run(f"The pose is the {name}'s 3D box: I point at it, segment it, lift the image to a "
                                 "point cloud and fit the box.", [ctx.detect(name)] + chain)
    else:
        yield from ctx.run(f"I first find the {name}.", [ctx.detect(name)])
        obs = yield from ctx.run(f"Now I segment the {name}, get the point cloud and fit its 3D box.", chain)
    corners = obs[-1].matrix("Corners 2D (normalised):")
    if not corners or len(corners) != 8:
        point = next((o.point() for o in obs if o.point() is not None), None) or (0.5, 0.5)
        guess = [(point[0] + dx, point[1] + dy) for dy in (0.04, -0.04) for dx, dy2 in
                 ((-0.05, 0.0), (0.05, 0.0), (0.05, 0.03), (-0.05, 0.03))]
        yield Step(f"The 3D box could not be fitted; I estimate corners around the {name}.",
                   answer="[" + ", ".join(_fmt(p) for p in guess) + "]")
        return
    yield Step(f"The 3D box of the {name} projects to these 8 corners, bottom face first.",
               answer="[" + ", ".join(_fmt(c) for c in corners) + "]")


_GRASP_NAMES = ("centre", "left finger base", "right finger base", "left finger tip", "right finger tip")


def _grasp_points(observation: Observation) -> list[tuple[float, float]] | None:
    found = []
    for label in _GRASP_NAMES:
        match = re.search(re.escape(label) + rf" \(({_FLOAT}), ({_FLOAT})\)", observation.text)
        if not match:
            return None
        found.append((float(match.group(1)), float(match.group(2))))
    return found


def solve_grasp(ctx: _Context) -> Solver:
    name = ctx.q.objects[0]
    chain = [Call("sam2.segment_from_points", {"image": 0, "points": _det_var(name)}),
             Call("depth_estimator.estimate_depth_with_pointcloud", {"image": 0}),
             Call("grasp_generator.compute_grasp", {"point_cloud": "$point_cloud", "mask": "$segmentation_mask",
                                                    "image": 0, "focal_length_px": "$focal_length_px"})]
    obs = yield from ctx.run(f"I point at the {name}, segment it, get the point cloud and ask the grasp generator "
                             "for a collision-free grasp.", [ctx.detect(name)] + chain)
    points = _grasp_points(obs[-1]) if not obs[-1].error else None
    if points is None:
        centre = next((o.point() for o in obs if o.point() is not None), None) or (0.5, 0.5)
        x, y = centre
        points = [(x, y), (x - 0.03, y - 0.03), (x + 0.03, y - 0.03), (x - 0.03, y), (x + 0.03, y)]
        yield Step(f"No grasp was found; I estimate a top-down grasp across the {name}'s centre.",
                   answer="[" + ", ".join(_fmt(p) for p in points) + "]")
        return
    yield Step("The grasp's five key points are the centre, the finger bases and the finger tips.",
               answer="[" + ", ".join(_fmt(p) for p in points) + "]")


def solve_grounding(ctx: _Context) -> Solver:
    category = ctx.q.objects[0]
    obs = yield from ctx.run(f"I find every {category} first.",
                             [Call(f"{ctx.pointer}.detect_all", {"image": 0, "obj_name": category})])
    points = obs[0].points()[:4]
    if not points:
        yield Step(f"No {category} was found.", answer="[]")
        return
    obs = []
    for start in range(0, len(points), GROUNDING_PER_TURN):  # short turns: a few detections each
        calls = []
        for point in points[start:start + GROUNDING_PER_TURN]:
            calls.append(Call("sam2.segment_from_point", {"image": 0, "x": point[0], "y": point[1]}))
            calls.append(_helper("box(m)", m="$segmentation_mask"))
        think = ("I segment each detection and take the box of its mask." if not start else
                 "Next, the other detections.")
        obs += yield from ctx.run(think, calls)
    boxes = []
    for k in range(0, len(obs) - 1, 2):
        share = obs[k].number_after("pixels (")
        box = obs[k + 1].result()
        if share is None or share > 15.0 or not (isinstance(box, list) and len(box) == 4):
            continue  # the table or a failed mask
        if any(max(abs(u - v) for u, v in zip(box, kept)) < 0.03 for kept in boxes):
            continue  # the same object twice
        boxes.append(box)
    if not boxes:
        yield Step(f"No mask looked like a {category}.", answer="[]")
        return
    dropped = len(points) - len(boxes)
    note = f" I dropped {dropped} detection(s) whose mask was the table or a duplicate." if dropped else ""
    yield Step(f"I keep {len(boxes)} box(es).{note}",
               answer="[" + ", ".join("[" + ", ".join(str(round(float(v), 4)) for v in b) + "]" for b in boxes) + "]")


SOLVERS: dict[str, Callable[[_Context], Solver]] = {
    "robospatial_configuration": solve_configuration, "robospatial_compatibility": solve_compatibility,
    "robospatial_vacant": solve_vacant, "blink_depth": solve_blink, "cvbench_2d_relation": solve_relation_2d,
    "cvbench_3d_depth": solve_depth_3d, "refspatial_location": solve_location,
    "refspatial_placement": solve_placement, "bopask_pose": solve_pose, "bopask_grasp": solve_grasp,
    "grounding": solve_grounding,
}
#: Robot instructions go to the robot study's perceive-then-act teacher (one robot policy for traces and study).
ROBOT_TASKS = ("pick", "pick_and_place")


# ----------------------------------------------------------------------------------------- the policy
def _history(conversation: Sequence[dict]) -> tuple[list[str], list[list[Observation]]]:
    """The conversation's assistant texts and, for each, the tool responses that followed it."""
    assistants: list[str] = []
    observations: list[list[Observation]] = []
    for message in conversation:
        role = message.get("role")
        if role == "assistant":
            assistants.append(message.get("content") if isinstance(message.get("content"), str) else "")
            observations.append([])
        elif role == "tool" and observations:
            content = message.get("content")
            text = content if isinstance(content, str) else "\n".join(
                item.get("text", "") for item in content or [] if item.get("type") == "text")
            observations[-1].append(Observation(text, error=text.lstrip().startswith("Error")))
    return assistants, observations


def _first_image(conversation: Sequence[dict]) -> Any:
    for message in conversation:
        if message.get("role") == "user" and isinstance(message.get("content"), list):
            for item in message["content"]:
                if item.get("type") == "image":
                    image = item.get("image")
                    if isinstance(image, str):
                        from PIL import Image

                        try:
                            return Image.open(image).convert("RGB")
                        except OSError:
                            return None
                    return image
    return None


def _image_digest(image: Any) -> str:
    if image is None:
        return ""
    try:
        return hashlib.sha1(np.asarray(image).tobytes()).hexdigest()[:16]
    except Exception:  # noqa: BLE001 - an odd image object only changes the strategy draw
        return ""


class ScriptedTeacher:
    """The universal teacher as a rollout policy (``name = "scripted_teacher"``); stateless, never raises.

    Args:
        seed: draws the strategy of each conversation (with its question and image).
        slip_rate: fraction of conversations whose first turn makes a calling mistake that it then fixes.
        tasks: restrict to these task names (others get a plain "cannot solve" answer).
    """

    concurrent = False

    def __init__(self, seed: int = 0, slip_rate: float = SLIP_RATE, tasks: Sequence[str] | None = None,
                 name: str = "scripted_teacher"):
        self.seed, self.slip_rate, self.name = int(seed), float(slip_rate), name
        self.tasks = set(tasks) if tasks is not None else None

    def plan(self, conversation: Sequence[dict]) -> Step:
        """The next turn of ``conversation`` (replaying the solver over its earlier tool responses)."""
        from spacetools.agent.policies import question_of

        question_text = question_of(conversation)
        question = parse_question(question_text)
        if question is None or question.task not in SOLVERS or (self.tasks and question.task not in self.tasks):
            return Step("I do not recognise this task.", answer="no")
        image = _first_image(conversation)
        key = f"{self.seed}|{question_text}|{_image_digest(image)}"
        rng = random.Random(int(hashlib.sha1(key.encode()).hexdigest()[:12], 16))
        slip = rng.random() < self.slip_rate
        context = _Context(question, rng, image=image, slip=slip)
        solver = SOLVERS[question.task](context)
        assistants, observations = _history(conversation)
        try:
            step = next(solver)
            for turn, responses in zip(assistants, observations):
                if step.answer is not None:
                    break
                step = solver.send(responses)
        except StopIteration:
            return Step("I have what I need.", answer="no")
        return step

    def respond(self, conversation: Sequence[dict]) -> str:
        from spacetools.agent.policies import question_of

        try:
            question = parse_question(question_of(conversation))
            if question is not None and question.task in ROBOT_TASKS and (not self.tasks or question.task in self.tasks):
                from spacetools.teachers.mock_robot import make_teacher

                return make_teacher(self.seed).respond(conversation)
            return self.plan(conversation).render()
        except Exception as error:  # noqa: BLE001 - a bad conversation must not end the batch
            logger.exception("scripted teacher failed on a conversation")
            return f"<think>Something went wrong ({type(error).__name__}); I answer as best I can.</think>\n" \
                   "<answer>no</answer>"

    def generate(self, conversations: list[list[dict]], max_new_tokens: int | None = None) -> list[str]:
        """One next turn per conversation."""
        return [self.respond(conversation) for conversation in conversations]
