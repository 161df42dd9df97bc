"""The scripted robot teacher: a policy that writes the robot study's tool calls turn by turn.

It reads only the conversation (the instruction and the tool outputs' text) - never the simulator's
state - and follows the perceive-then-act recipe of the paper's robot figure: capture the image and
the depth cloud, point at the target (and the place reference), resolve a spatial selector (far /
near / left / right / tall) with 3D points or masks, segment, generate a grasp, execute it (one retry
after re-perceiving), then place through a 2D point (bins) or a 3D point on a table plane fitted from
three probed points (front / left / next to). Each turn is re-derived by replaying a generator over
the conversation so far, so the policy is stateless and batches like any other.

Reuse (e.g. mock-robot traces): ``ScriptedRobotTeacher(robot="mock_robot")`` writes the same calls
for the mock robot; ``parse_instruction`` turns an instruction into pointer queries and a goal.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Generator
from typing import Any

import numpy as np

from spacetools.agent.policies import question_of
from spacetools.agent.prompts import format_tool_call

__all__ = ["ObjectQuery", "ParsedInstruction", "ScriptedRobotTeacher", "parse_instruction"]

# World knowledge a VLM brings: descriptive nouns -> words the pointing tools know.
LEXICON = {
    "soft toy": "teddy bear", "plush toy": "teddy bear", "plushie": "teddy bear",
    "solid toy": "lego", "rigid toy": "lego",
    "cylindrical container": "can", "container": "can",
    "object": "object",
}
SELECTORS = (
    (r"\bthat is closer to the camera\b|\bcloser to the camera\b", "near"),
    (r"\bfurther\b|\bfarther\b|\bfar\b|\bfurthest\b|\bfarthest\b", "far"),
    (r"\bnearest\b|\bnear\b|\bcloser\b|\bclosest\b", "near"),
    (r"\bleftmost\b|\bleft\b", "left"),
    (r"\brightmost\b|\bright\b", "right"),
    (r"\btallest\b|\btall\b", "tall"),
)
RELATIONS = (("in front of", "front"), ("next to", "next_to"), ("left of", "left"), ("right of", "right"),
             ("behind", "behind"), ("in", "in"), ("into", "in"), ("on", "on"))
SWEEP_NOUNS = ("can", "box", "ball", "mug", "lego", "object")
SWEEP_COLOURS = ("red", "green", "blue", "yellow", "orange", "purple", "white", "black")
SWEEP_CONFIDENCE = 0.5
PLACE_DISTANCE_M = 0.11  # centre-to-centre offset from the reference for front / left / next to
_POINT = re.compile(r"\((-?\d+(?:\.\d+)?), (-?\d+(?:\.\d+)?)\)")
_VECTOR = re.compile(r"\[(-?\d+\.\d+), (-?\d+\.\d+), (-?\d+\.\d+)\] m")


@dataclasses.dataclass(frozen=True)
class ObjectQuery:
    """A referring phrase split into what to ask the pointer and how to choose among its answers."""

    phrase: str
    query: str
    selector: str | None = None
    count: int = 1


@dataclasses.dataclass(frozen=True)
class ParsedInstruction:
    target: ObjectQuery
    relation: str | None = None
    reference: ObjectQuery | None = None


def _object_query(phrase: str) -> ObjectQuery:
    """Split "the far white can" into the query "white can" and the selector "far".

    >>> _object_query("the white can that is closer to the camera")
    ObjectQuery(phrase='the white can that is closer to the camera', query='white can', selector='near', count=1)
    >>> _object_query("the dark blue object").query, _object_query("two ducks").count
    ('blue object', 2)
    """
    text = phrase.lower().strip().rstrip(".")
    selector = None
    for pattern, name in SELECTORS:
        if re.search(pattern, text):
            selector = selector or name
            text = re.sub(pattern, " ", text)
    count = 1
    words = [w for w in text.split() if w not in ("the", "a", "an", "dark", "light", "most")]
    if words and words[0] in ("two", "both"):
        count, words = 2, words[1:]
    text = " ".join(words)
    if count > 1 and text.endswith("s"):
        text = text[:-1]
    for phrase_in, query in sorted(LEXICON.items(), key=lambda item: -len(item[0])):
        if text.endswith(phrase_in):
            text = (text[: -len(phrase_in)] + query).strip()
            break
    return ObjectQuery(phrase=phrase.strip(), query=text or "object", selector=selector, count=count)


def parse_instruction(instruction: str) -> ParsedInstruction:
    """The target, relation and reference of "Pick up X [and place it <relation> Y]".

    >>> p = parse_instruction("Pick up the small red can and place it in front of the white box.")
    >>> p.target.query, p.relation, p.reference.query
    ('small red can', 'front', 'white box')
    >>> parse_instruction("Pick up the far white can.").target.selector
    'far'
    """
    text = instruction.strip().rstrip(".")
    match = re.match(r"(?i)\s*pick up (?P<target>.+?)(?: and (?:place|put) it (?P<rest>.+))?$", text)
    if not match:
        return ParsedInstruction(target=_object_query(text))
    target = _object_query(match.group("target"))
    rest = match.group("rest")
    if not rest:
        return ParsedInstruction(target=target)
    for words, relation in RELATIONS:
        if rest.lower().startswith(words + " "):
            return ParsedInstruction(target, relation, _object_query(rest[len(words) + 1:]))
    return ParsedInstruction(target, "in", _object_query(rest))


@dataclasses.dataclass
class _Turn:
    think: str
    calls: list[tuple[str, dict]] = dataclasses.field(default_factory=list)
    answer: str | None = None

    def render(self) -> str:
        parts = [f"<think>{self.think}</think>"]
        parts += [format_tool_call(name, arguments) for name, arguments in self.calls]
        if self.answer is not None:
            parts.append(f"<answer>{self.answer}</answer>")
        return "\n".join(parts)


def _points(text: str) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in _POINT.findall(text)]


def _vector(text: str) -> np.ndarray | None:
    match = _VECTOR.search(text)
    return None if match is None else np.array([float(v) for v in match.groups()])


def _number(pattern: str, text: str, default: float) -> float:
    match = re.search(pattern, text)
    return float(match.group(1)) if match else default


Outputs = list[tuple[str, bool]]  # (text, error) per call of a turn


class ScriptedRobotTeacher:
    """A perceive-then-act expert for pick, relational pick and pick-and-place instructions.

    Args:
        pointer: the pointing tool (``point1`` or ``point2``).
        robot: the robot tool (``robot`` or ``mock_robot``).
        max_grasp_attempts: grasps tried before giving up (each retry re-perceives the scene).
    """

    concurrent = False

    def __init__(self, pointer: str = "point1", robot: str = "robot", max_grasp_attempts: int = 2,
                 name: str = "scripted_teacher"):
        self.pointer, self.robot = pointer, robot
        self.max_grasp_attempts = int(max_grasp_attempts)
        self.name = name

    # ------------------------------------------------------------------ policy interface
    def generate(self, conversations: list[list[dict]], max_new_tokens: int | None = None) -> list[str]:
        return [self.respond(conversation) for conversation in conversations]

    def respond(self, conversation: list[dict]) -> str:
        """The next assistant turn: replay the script over the outputs seen so far."""
        history = _tool_outputs(conversation)
        script = self._script(parse_instruction(question_of(conversation)))
        try:
            turn = next(script)
            for outputs in history:
                turn = script.send(outputs)
        except StopIteration:
            return "<think>The task is finished.</think>\n<answer>done</answer>"
        return turn.render()

    # ------------------------------------------------------------------ the script
    def _script(self, task: ParsedInstruction) -> Generator[_Turn, Outputs, None]:
        robot, pointer = self.robot, self.pointer
        image = "$captured_image"
        what = task.target.phrase
        for attempt in range(self.max_grasp_attempts):
            # 1. Perceive: camera, depth cloud, and the pointer on the target (and the reference).
            detect = "detect_all" if task.target.selector or task.target.count > 1 else "detect_one"
            # A bare category ("can") is searched colour by colour: pointers ground "yellow can" far better.
            sweep = task.target.query in SWEEP_NOUNS and task.target.selector in (None, "tall")
            queries = [f"{colour} {task.target.query}" for colour in SWEEP_COLOURS] if sweep else [task.target.query]
            calls = [(f"{robot}.capture_image", {}), (f"{robot}.get_depth_with_pointcloud", {})]
            calls += [(f"{pointer}.{'detect_one' if sweep else detect}", {"image": image, "obj_name": q}) for q in queries]
            n_target = len(queries)
            if task.reference is not None:
                ref_detect = "detect_all" if task.reference.selector or task.reference.count > 1 else "detect_one"
                calls.append((f"{pointer}.{ref_detect}", {"image": image, "obj_name": task.reference.query}))
            again = " again, since the last grasp failed" if attempt else ""
            outputs = yield _Turn(f"I need to find {what}{again}. I capture the camera image and the depth point "
                                  f"cloud, and point at '{task.target.query}'"
                                  + (f" and at '{task.reference.query}'." if task.reference else "."), calls)
            depth_text = outputs[1][0]
            focal = _number(r"focal length ([\d.]+) px", depth_text, 0.0)
            width = _number(r"Depth map (\d+)x", depth_text, 0.0)
            median_depth = _number(r"median ([\d.]+) m", depth_text, 0.8)
            if sweep:
                found = [(_number(r"confidence ([\d.]+)", text, 0.0), _points(text)[0])
                         for text, error in outputs[2: 2 + n_target] if not error and _points(text)]
                found = [f for f in sorted(found, reverse=True) if f[0] >= SWEEP_CONFIDENCE]
                candidates = []
                for _, point in found:  # one candidate per object: drop points next to a stronger one
                    if all(math.dist(point, other) > 0.05 for other in candidates):
                        candidates.append(point)
            else:
                candidates = [] if outputs[2][1] else _points(outputs[2][0])
            ref_output = outputs[2 + n_target] if task.reference is not None else ("", True)
            references = [] if ref_output[1] else _points(ref_output[0])
            if not candidates:
                return_turn = _Turn(f"The pointer found no '{task.target.query}'. I cannot locate {what}.",
                                    answer=f"failed: could not find {what}")
                yield return_turn
                return
            # 2. Resolve the selector (and measure the place reference) with 3D points or masks.
            target = candidates[0]
            probes: list[tuple[float, float]] = []
            selector = task.target.selector
            needs_3d = selector in ("far", "near") and len(candidates) > 1
            needs_masks = selector == "tall" and len(candidates) > 1
            place_3d = task.relation in ("front", "left", "right", "next_to", "behind") and references
            if selector in ("left", "right") and len(candidates) > 1:
                target = min(candidates, key=lambda p: p[0] if selector == "left" else -p[0])
            anchor = None
            if place_3d:
                anchor = min(references, key=lambda p: p[0]) if task.relation == "left" else (
                    max(references, key=lambda p: p[0]) if task.relation == "right" else references[0])
                probes = _probe_points(anchor, task.relation, target, focal, width, median_depth)
            if needs_3d or needs_masks or place_3d:
                calls = []
                if needs_3d:
                    calls += [("image_ops.point_to_3d", {"x": x, "y": y, "depth_map": "$depth_map",
                                                         "focal_length_px": "$focal_length_px"}) for x, y in candidates]
                if needs_masks:
                    calls += [("sam2.segment_from_point", {"image": image, "x": x, "y": y}) for x, y in candidates]
                if place_3d:
                    calls += [("image_ops.point_to_3d", {"x": x, "y": y, "depth_map": "$depth_map",
                                                         "focal_length_px": "$focal_length_px"})
                              for x, y in [anchor, target, *probes]]
                reason = ("compare the candidates' distances to the camera" if needs_3d else
                          "compare the candidates' sizes" if needs_masks else "")
                if place_3d:
                    reason += (" and " if reason else "") + ("measure the reference and the table around the "
                                                             "place location in 3D")
                outputs = yield _Turn(f"The pointer found {len(candidates)} candidate(s) for {what}. I {reason}.",
                                      calls)
                position = 0
                if needs_3d:
                    depths = [(_vector(text)[2] if _vector(text) is not None and not error else math.nan)
                              for text, error in outputs[: len(candidates)]]
                    position = len(candidates)
                    valid = [k for k, d in enumerate(depths) if math.isfinite(d)]
                    if valid:
                        choose = max if selector == "far" else min
                        target = candidates[choose(valid, key=lambda k: depths[k])]
                if needs_masks:
                    sizes = [_number(r": (\d+) pixels", text, 0.0) if not error else 0.0
                             for text, error in outputs[position: position + len(candidates)]]
                    position += len(candidates)
                    target = candidates[int(np.argmax(sizes))]
                if place_3d:
                    measured = [None if error else _vector(text) for text, error in outputs[position:]]
                    place_point = _place_point_3d(measured, task.relation)
            else:
                place_point = None
            # 3. Segment the chosen target, generate a grasp on the depth cloud and execute it.
            x, y = target
            outputs = yield _Turn(
                f"{what.capitalize()} is at ({x:.3f}, {y:.3f}). I segment it, compute a grasp from the point "
                "cloud and the mask, and execute the grasp.",
                [("sam2.segment_from_point", {"image": image, "x": x, "y": y}),
                 ("grasp_generator.compute_grasp", {"point_cloud": "$point_cloud", "mask": "$segmentation_mask",
                                                    "image": image, "focal_length_px": "$focal_length_px"}),
                 (f"{robot}.execute_grasp", {"grasp_pose": "$grasp_pose"})])
            grasp_text, grasp_error = outputs[-1]
            if grasp_error or "succeeded" not in grasp_text and "successfully" not in grasp_text:
                continue
            if task.relation is None:
                yield _Turn(f"The grasp succeeded: I am holding {what}.", answer=f"Picked up {what}.")
                return
            # 4. Place: a bin through its image point; a relation through a 3D table point.
            if task.relation in ("in", "on") and references:
                bx, by = references[0]
                outputs = yield _Turn(f"I hold {what}. I place it in {task.reference.phrase} at its image point "
                                      f"({bx:.3f}, {by:.3f}).",
                                      [(f"{robot}.place_object_at_2d_location", {"point_2d": [bx, by]})])
            elif place_point is not None:
                px, py, pz = (float(v) for v in place_point)
                outputs = yield _Turn(
                    f"I hold {what}. On the table plane fitted to the probed points, the spot "
                    f"{100 * PLACE_DISTANCE_M:.0f} cm {task.relation.replace('_', ' ')} {task.reference.phrase} is "
                    f"[{px:.3f}, {py:.3f}, {pz:.3f}] m; I place it there.",
                    [(f"{robot}.place_object_at_3d_location", {"point_3d": [round(px, 4), round(py, 4), round(pz, 4)]})])
            else:
                yield _Turn(f"I hold {what} but could not locate {task.reference.phrase if task.reference else 'the goal'}.",
                            answer=f"failed: could not find where to place {what}")
                return
            place_text, place_error = outputs[-1]
            ok = not place_error and "failed" not in place_text
            yield _Turn(f"The placement {'succeeded' if ok else 'failed: ' + place_text}.",
                        answer=("Placed " if ok else "failed to place ") + f"{what}.")
            return
        yield _Turn(f"The grasp of {what} failed {self.max_grasp_attempts} times; I stop.",
                    answer=f"failed: could not grasp {what}")


def _tool_outputs(conversation: list[dict]) -> list[Outputs]:
    """Per assistant turn, the (text, error) of each tool message that answered it."""
    turns: list[Outputs] = []
    for message in conversation:
        role = message.get("role")
        if role == "assistant":
            turns.append([])
        elif role == "tool" and turns:
            content = message.get("content")
            text = content if isinstance(content, str) else " ".join(
                item.get("text", "") for item in content or [] if item.get("type") == "text")
            turns[-1].append((text, text.startswith("Error")))
    # The last assistant turn is the one being answered now only when tools replied to it.
    return turns


def _probe_points(anchor, relation, target, focal, width, depth) -> list[tuple[float, float]]:
    """Three table pixels around the expected place spot (image offsets sized from the depth and focal)."""
    ax, ay = anchor
    scale = (focal * PLACE_DISTANCE_M / max(depth, 0.1) / width) if focal and width else 0.1
    if relation == "next_to":  # the side the target came from is free once it is picked
        dx = -scale if target[0] < ax else scale
        goal = (ax + dx, ay)
    elif relation in ("left", "right"):
        goal = (ax - scale if relation == "left" else ax + scale, ay)
    elif relation == "front":
        goal = (ax, ay + 0.8 * scale)
    else:
        goal = (ax, ay - 0.8 * scale)
    step = 0.35 * scale
    probes = [goal, (goal[0] + step, goal[1] + step * 0.5), (goal[0] - step, goal[1] + step * 0.5),
              (goal[0], goal[1] - step)]
    return [(float(np.clip(x, 0.01, 0.99)), float(np.clip(y, 0.01, 0.99))) for x, y in probes]


def _place_point_3d(measured: list, relation: str) -> np.ndarray | None:
    """The 3D place point: a table plane through the probes, the anchor dropped onto it, then an offset
    of ``PLACE_DISTANCE_M`` along the relation's direction (camera-left, towards the camera, ...)."""
    anchor, target, *probes = measured
    probes = [p for p in probes if p is not None]
    if anchor is None or len(probes) < 3:
        return None
    points = np.array(probes)
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre)
    normal = vt[2] if vt[2] @ centre < 0 else -vt[2]  # the table's normal points towards the camera
    base = anchor - ((anchor - centre) @ normal) * normal  # the anchor's footprint centre on the table

    def along(vector: np.ndarray) -> np.ndarray:
        flat = vector - (vector @ normal) * normal
        return flat / max(np.linalg.norm(flat), 1e-9)

    if relation in ("left", "right"):
        direction = along(np.array([-1.0 if relation == "left" else 1.0, 0.0, 0.0]))
    elif relation in ("front", "behind"):
        direction = along(-base if relation == "front" else base)
    else:  # next to: towards where the target stood
        side = target if target is not None else centre
        direction = along(np.array([side[0] - base[0], 0.0, 0.0]))
    return base + PLACE_DISTANCE_M * direction


def to_json(value: Any) -> str:  # pragma: no cover - debugging helper
    return json.dumps(value, default=float)
