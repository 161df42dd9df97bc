"""`point1` / `point2`: text-conditioned pointing (RoboRefer and Molmo in the paper) to normalised points.

One ``Pointer`` class is served twice with different backends. Backends share
``points(rgb, name, every) -> [(x, y, score)]``, strongest first. ``learned`` loads a heatmap network
trained by the workflow (``spacetools.tools.training.pointing``: FiLM/MiniLM for point1, cross-attention
over a word GRU for point2). ``vlm`` prompts a Qwen2.5-VL-class checkpoint (RoboRefer is a Qwen2.5-VL /
NVILA fine-tune) through the policy's loader and parses RoboRefer, Molmo or Qwen point formats.
"""

from __future__ import annotations

import re
import time
from typing import Any, Protocol

import numpy as np
from PIL import Image

from spacetools.tools.inputs import ToolInputError, as_rgb_array, guarded, to_pil
from spacetools.tools.overlays import draw_points
from spacetools.toolshed.decorator import tool_method
from spacetools.toolshed.outputs import ErrorKind, ToolOutput

__all__ = ["BACKENDS", "LearnedPointer", "Pointer", "PointingBackend", "VLMPointer", "parse_points", "variable_name"]

MAX_NAME_CHARS = 200


class PointingBackend(Protocol):
    def points(self, rgb: np.ndarray, name: str, every: bool) -> list[tuple[float, float, float]]:
        """Normalised (x, y, score) of the named object (``every``: all its instances), best first."""


def variable_name(obj_name: str, suffix: str) -> str:
    """A Python identifier for a session variable named after an object.

    >>> variable_name("The red box (left)", "detection")
    'red_box_left_detection'
    >>> variable_name("3 mugs", "detections")
    'obj_3_mugs_detections'
    """
    words = re.findall(r"[a-z0-9]+", obj_name.lower())
    if words and words[0] in ("the", "a", "an") and len(words) > 1:
        words = words[1:]
    stem = "_".join(words)[:60].strip("_") or "object"
    if stem[0].isdigit():
        stem = f"obj_{stem}"
    return f"{stem}_{suffix}"


def detection_text(name: str, point: Any | None, confidence: float) -> str:
    """What ``detect_one`` says of ``name`` found at ``point`` (None: not found).

    >>> detection_text("red mug", (0.31, 0.62), 0.9)
    "Detected 'red mug' at (0.310, 0.620) (confidence 0.90)."
    """
    if point is None:
        return f"Could not find '{name}' in the image."
    return f"Detected '{name}' at ({point[0]:.3f}, {point[1]:.3f}) (confidence {confidence:.2f})."


def detection_response(name: str, point: Any | None, confidence: float = 0.9, image_index: int = 1) -> str:
    """The whole response a policy reads for a ``detect_one`` call served by Toolshed: the tool's text, the variable
    it stored and the index its overlay image took. Phase 1's in-prompt examples and the base corpus's stand-in
    calls show this, so the text a tiny policy learns to read is the text the tool returns.

    >>> print(detection_response("red mug", (0.31, 0.62), image_index=1))
    Detected 'red mug' at (0.310, 0.620) (confidence 0.90).
    Stored variables: $red_mug_detection ((0.31, 0.62)).
    Returned image index: 1.
    """
    from spacetools.toolshed.payload import summarize

    value = [] if point is None else [float(point[0]), float(point[1])]
    output = ToolOutput(text=detection_text(name, point, confidence),
                        variables={variable_name(name, "detection"): summarize(value)},
                        image_indices=[image_index], metadata={"stored": True})
    return output.render_text()


class LearnedPointer:
    """A pointer trained by the workflow, loaded from ``model.safetensors`` + ``config.json``.

    Args:
        model: directory written by ``spacetools tools train-pointer``.
        relative_threshold: detect-all keeps peaks with at least this fraction of the strongest peak's mass.
        max_points: most points detect-all returns.
    """

    def __init__(self, model: str = "results/tools/models/point1", relative_threshold: float = 0.2,
                 max_points: int = 10):
        from spacetools.tools.training.pointing import PointerPredictor

        self.predictor = PointerPredictor.load(model)
        self.predictor.encode_texts(["object"])  # load the text encoder now, not on the first call
        self.relative_threshold = float(relative_threshold)
        self.max_points = int(max_points)

    def points(self, rgb: np.ndarray, name: str, every: bool) -> list[tuple[float, float, float]]:
        from spacetools.tools.training.pointing import heatmap_peaks

        probabilities = self.predictor.heatmaps(rgb, [name])[0]
        if every:
            return heatmap_peaks(probabilities, self.relative_threshold, self.max_points)
        return heatmap_peaks(probabilities, max_points=1)


_MOLMO_POINT = re.compile(r'<point\s+x="([\d.]+)"\s+y="([\d.]+)"')
_MOLMO_POINTS = re.compile(r'x(\d+)="([\d.]+)"\s+y\1="([\d.]+)"')
_TUPLE = re.compile(r"[\(\[]\s*(-?[\d.]+)\s*,\s*(-?[\d.]+)\s*[\)\]]")


def parse_points(text: str, width: int, height: int) -> list[tuple[float, float]]:
    """Normalised points from a VLM's answer, in any of the formats pointing models use.

    Molmo: ``<point x="61.5" y="40.2">`` / ``<points x1=".." y1=".." ...>`` in percent; RoboRefer:
    ``[(0.42, 0.63)]`` normalised; Qwen2.5-VL: ``{"point_2d": [x, y]}`` in pixels. Tuples with a value
    above 1 are read as pixels. Points outside the image are dropped.

    >>> parse_points('<point x="50" y="25" alt="mug">mug</point>', 100, 100)
    [(0.5, 0.25)]
    >>> parse_points("[(0.2, 0.4), (0.6, 0.8)]", 64, 64)
    [(0.2, 0.4), (0.6, 0.8)]
    >>> parse_points('[{"point_2d": [32, 16], "label": "box"}]', 64, 64)
    [(0.5, 0.25)]
    """
    found: list[tuple[float, float]] = []
    if "<point" in text:
        found += [(float(x) / 100, float(y) / 100) for x, y in _MOLMO_POINT.findall(text)]
        found += [(float(x) / 100, float(y) / 100) for _, x, y in _MOLMO_POINTS.findall(text)]
    elif "point_2d" in text:
        for match in re.finditer(r'"point_2d"\s*:\s*\[\s*(-?[\d.]+)\s*,\s*(-?[\d.]+)\s*\]', text):
            found.append((float(match.group(1)) / width, float(match.group(2)) / height))
    else:
        for x, y in _TUPLE.findall(text):
            try:
                fx, fy = float(x), float(y)
            except ValueError:
                continue
            if fx > 1 or fy > 1:
                fx, fy = fx / width, fy / height
            found.append((fx, fy))
    return [(x, y) for x, y in found if 0.0 <= x <= 1.0 and 0.0 <= y <= 1.0]


PROMPTS = {
    "roborefer": (
        "Point to {target} in the image. Answer with a list of tuples [(x, y), ...], where x and y are "
        "normalised to [0, 1] (x = column / width, y = row / height)."
    ),
    "molmo": "Point to {target}.",
}


class VLMPointer:
    """Pointing by prompting a Qwen2.5-VL-class checkpoint and parsing the points it writes.

    Molmo (``molmo2`` in transformers) has its own processor and is not driven here; its answer format
    is parsed, so a Molmo backend needs only its own ``generate`` call. RoboRefer's public weights are
    an NVILA fine-tune that transformers does not load; a Qwen2.5-VL RoboRefer-style fine-tune is.

    Args:
        model: checkpoint directory or hub id loaded with ``spacetools.policy.load_policy``.
        policy: an already built ``(model, processor)`` pair (tests); replaces ``model``.
        prompt_style: ``"roborefer"`` or ``"molmo"``.
        max_new_tokens: generation budget of one answer.
        device: torch device.
    """

    def __init__(self, model: str | None = None, policy: tuple | None = None, prompt_style: str = "roborefer",
                 max_new_tokens: int = 64, device: str | None = None):
        if prompt_style not in PROMPTS:
            raise ValueError(f"prompt_style must be one of {sorted(PROMPTS)}, got {prompt_style!r}")
        if policy is not None:
            self.model, self.processor = policy
        elif model:
            from spacetools.policy import load_policy

            self.model, self.processor = load_policy(model, device=device)
        else:
            raise ValueError("VLMPointer needs a checkpoint (model=...) or a built policy (policy=(model, processor))")
        self.prompt_style, self.max_new_tokens = prompt_style, int(max_new_tokens)
        self.last_answer = ""

    def points(self, rgb: np.ndarray, name: str, every: bool) -> list[tuple[float, float, float]]:
        from spacetools.policy import generate

        target = f"every {name}" if every else f"the {name}" if not name.lower().startswith(("the ", "a ")) else name
        content = [{"type": "image", "image": Image.fromarray(rgb)},
                   {"type": "text", "text": PROMPTS[self.prompt_style].format(target=target)}]
        answer = generate(self.model, self.processor, [[{"role": "user", "content": content}]],
                          max_new_tokens=self.max_new_tokens)[0].text
        self.last_answer = answer
        parsed = parse_points(answer, rgb.shape[1], rgb.shape[0])
        return [(x, y, 1.0) for x, y in (parsed if every else parsed[:1])]


BACKENDS = {"learned": LearnedPointer, "vlm": VLMPointer}


def _object_name(obj_name: Any) -> str:
    if not isinstance(obj_name, str):
        raise ToolInputError(f"obj_name must be a text naming the object, got {type(obj_name).__name__}",
                             ErrorKind.BAD_ARGUMENTS)
    name = re.sub(r"\s+", " ", obj_name).strip()
    if not re.search(r"[A-Za-z]", name):
        raise ToolInputError(f"obj_name {obj_name!r:.40} names no object; pass e.g. 'red mug'")
    if len(name) > MAX_NAME_CHARS:
        raise ToolInputError(f"obj_name has {len(name)} characters; at most {MAX_NAME_CHARS} are accepted")
    return name


class Pointer:
    """Point at named objects (served as ``point1`` and ``point2``).

    Args:
        backend: ``"learned"`` (default) or ``"vlm"``.
        backend_options: keyword arguments of the backend, e.g. ``{"model": "results/tools/models/point1"}``.
        max_image_pixels: largest image accepted.
    """

    def __init__(self, backend: str = "learned", backend_options: dict | None = None,
                 max_image_pixels: int = 4096 * 4096):
        if backend not in BACKENDS:
            raise ValueError(f"unknown pointer backend {backend!r}; expected one of {sorted(BACKENDS)}")
        self.backend_name = backend
        self.backend: PointingBackend = BACKENDS[backend](**(backend_options or {}))
        self.max_image_pixels = int(max_image_pixels)

    def _detect(self, image: Any, obj_name: Any, every: bool):
        name = _object_name(obj_name)
        rgb = as_rgb_array(image, max_pixels=self.max_image_pixels, min_side=2)
        started = time.perf_counter()
        found = self.backend.points(rgb, name, every)
        elapsed = time.perf_counter() - started
        points = np.asarray([[x, y] for x, y, _ in found], dtype=np.float64).reshape(-1, 2)
        scores = [float(s) for _, _, s in found]
        height, width = rgb.shape[:2]
        overlay = to_pil(draw_points(rgb, points * np.array([width, height])))
        return name, points, scores, overlay, {"backend": self.backend_name, "backend_s": elapsed}

    @tool_method(deterministic=True)
    @guarded
    def detect_one(self, image: Image.Image, obj_name: str) -> ToolOutput:
        """Point at one object described in words, or at free table space beside objects; returns its normalised (x, y).

        Args:
            image: the image to look in.
            obj_name: the object, e.g. "red mug" or "the box left of the bowl", or free space, e.g. "vacant space
                to the left of the bowl".
        """
        name, points, scores, overlay, metadata = self._detect(image, obj_name, every=False)
        variable = variable_name(name, "detection")
        if not len(points):
            return ToolOutput(value=[], text=detection_text(name, None, 0.0), images=[overlay],
                              variables={variable: []}, metadata=metadata)
        x, y = points[0]
        return ToolOutput(
            value=[float(x), float(y)],
            text=detection_text(name, (x, y), scores[0]),
            images=[overlay],
            variables={variable: [float(x), float(y)]},
            metadata=metadata,
        )

    @tool_method(deterministic=True)
    @guarded
    def detect_all(self, image: Image.Image, obj_name: str) -> ToolOutput:
        """Point at every instance of an object class; returns a list of normalised (x, y).

        Args:
            image: the image to look in.
            obj_name: the object class, e.g. "mug" or "red box".
        """
        name, points, _, overlay, metadata = self._detect(image, obj_name, every=True)
        listed = [[float(x), float(y)] for x, y in points]
        text = (f"Detected {len(listed)} instance(s) of '{name}': "
                + ", ".join(f"({x:.3f}, {y:.3f})" for x, y in listed) + "." if listed
                else f"Could not find any '{name}' in the image.")
        return ToolOutput(value=listed, text=text, images=[overlay],
                          variables={variable_name(name, "detections"): listed}, metadata=metadata)

