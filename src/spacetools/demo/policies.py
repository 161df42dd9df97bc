"""The demo's policy registry: the scripted teacher, a point-and-segment script, local checkpoints, API models.

Policies are named by a spec string, as on the ``spacetools rollout`` command line: ``scripted_teacher``
(``spacetools.teachers.ScriptedTeacher``, imported lazily, listed as unavailable until it exists),
``scripted_tools`` (a fixed script that points with a real pointing tool and segments with SAM2: a
demonstration that always runs, not a teacher), ``checkpoint:<dir>`` (``HFPolicy.from_pretrained``) and
``openai:<model>`` / ``anthropic:<model>`` (listed always, usable once their key or endpoint is set).
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import os
import re
import threading
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from spacetools.agent.policies import assistant_turns, question_of
from spacetools.agent.prompts import format_tool_call

__all__ = [
    "DEFAULT_API_MODELS",
    "PointAndSegmentPolicy",
    "PolicyInfo",
    "PolicyRegistry",
    "PolicyUnavailable",
    "find_checkpoints",
    "object_phrases",
]

logger = logging.getLogger(__name__)

#: API models offered when no ``--api-model`` is given (usable only with their key or endpoint).
DEFAULT_API_MODELS = ("openai:gpt-4o", "anthropic:claude-sonnet-4-5")
#: Where the agreed results layout puts policy checkpoints, relative to a results directory.
CHECKPOINT_PATTERNS = ("base_model", "teacher_irl/final", "train/*/final", "policy/*")
_API_ENV = {"openai": ("OPENAI_API_KEY", "OPENAI_BASE_URL"), "anthropic": ("ANTHROPIC_API_KEY",)}


class PolicyUnavailable(RuntimeError):
    """A policy that cannot be built here; the message says why and what to do."""


@dataclasses.dataclass
class PolicyInfo:
    """One entry of the page's policy menu."""

    spec: str
    label: str
    available: bool
    reason: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def is_checkpoint(path: str | os.PathLike) -> bool:
    """True for an HF policy directory (weights, model config and tokenizer), not a tool model."""
    path = Path(path)
    weights = (path / "model.safetensors").exists() or (path / "model.safetensors.index.json").exists()
    return weights and (path / "config.json").exists() and (path / "tokenizer_config.json").exists()


def find_checkpoints(results_dirs: Iterable[str | os.PathLike], extra: Iterable[str | os.PathLike] = ()) -> list[Path]:
    """Policy checkpoints in the agreed layout under each results dir, plus the ``extra`` dirs that are ones."""
    found: list[Path] = []
    for root in results_dirs:
        for pattern in CHECKPOINT_PATTERNS:
            found += sorted(p for p in Path(root).glob(pattern) if p.is_dir() and is_checkpoint(p))
    found += [Path(p) for p in extra if is_checkpoint(p)]
    unique: dict[str, Path] = {}
    for path in found:
        unique.setdefault(str(path.resolve()), path)
    return list(unique.values())


# ---------------------------------------------------------------------------------------------- scripted_tools

_POINT = re.compile(r"at \(\s*(-?\d+(?:\.\d+)?)\s*,\s*(-?\d+(?:\.\d+)?)\s*\)")
_SIZES = ("small", "large", "big", "tiny")
_FALLBACK_STOP = re.compile(r"\b(in|on|of|to|from|with|within|inside|near|and|or|is|are|that|which)\b")


def _vocabulary() -> tuple[list[str], list[str]]:
    """(colours, categories) of the synthetic scenes, plus the bin."""
    from spacetools.scenes.catalog import CATALOG, COLOURS

    return list(COLOURS), [*CATALOG, "bin"]


def object_phrases(question: str) -> list[str]:
    """Object descriptions in ``question`` ("small purple ball", "bin"), in order of appearance.

    >>> object_phrases("Is the small purple ball to the right of the bin? Answer yes or no.")
    ['small purple ball', 'bin']
    >>> object_phrases("Where are the red mugs? Locate every box.")
    ['red mug', 'box']
    """
    colours, categories = _vocabulary()
    pattern = re.compile(rf"\b((?:(?:{'|'.join(_SIZES)})\s+)?(?:(?:{'|'.join(colours)})\s+)?"
                         rf"(?:{'|'.join(categories)}))(?:es|s)?\b", re.IGNORECASE)
    phrases = []
    for match in pattern.finditer(question):
        phrase = " ".join(match.group(1).lower().split())
        if phrase not in phrases:
            phrases.append(phrase)
    return phrases


def _fallback_phrase(question: str) -> str:
    """The words after the first "the" (up to a preposition), for questions about objects we do not know.

    >>> _fallback_phrase("Where is the coffee machine in this kitchen?")
    'coffee machine'
    """
    match = re.search(r"\bthe\s+([a-z][a-z\s-]*)", question.lower())
    if not match:
        return "object"
    words = _FALLBACK_STOP.split(match.group(1))[0].split()
    return " ".join(words[:4]) or "object"


def _tool_points(conversation: Sequence[dict]) -> list[tuple[float, float] | None]:
    """The point each pointing-tool message of ``conversation`` reported (None where it found nothing)."""
    points: list[tuple[float, float] | None] = []
    for message in conversation:
        if message.get("role") != "tool" or ".detect" not in str(message.get("name", "")):
            continue
        content = message.get("content")
        text = content if isinstance(content, str) else " ".join(
            item.get("text", "") for item in content or [] if item.get("type") == "text")
        match = _POINT.search(text)
        points.append((float(match.group(1)), float(match.group(2))) if match else None)
    return points


class PointAndSegmentPolicy:
    """``scripted_tools``: point at the objects the question names, segment the first, then answer.

    A fixed three-turn script over real tools, for watching Toolshed work when no learned or scripted
    teacher is available: left/right and above/below yes-no questions are answered from the two points,
    every other question with the first point as ``[(x, y)]``.

    >>> policy = PointAndSegmentPolicy()
    >>> print(policy.generate([[{"role": "user", "content": "Is the red mug left of the bin?"}]])[0])
    <think>I need where the red mug and the bin are. I will point at each of them with point1.detect_one.</think>
    <tool_call>
    {"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "red mug"}}
    </tool_call>
    <tool_call>
    {"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "bin"}}
    </tool_call>
    """

    concurrent = False
    name = "scripted_tools"

    def __init__(self, pointer: str = "point1.detect_one", segmenter: str | None = "sam2.segment_from_point"):
        self.pointer, self.segmenter = pointer, segmenter

    def generate(self, conversations: list[list[dict]], max_new_tokens: int | None = None) -> list[str]:
        return [self.respond(conversation) for conversation in conversations]

    def respond(self, conversation: list[dict]) -> str:
        question = question_of(conversation)
        targets = object_phrases(question)[:2] or [_fallback_phrase(question)]
        turn = assistant_turns(conversation)
        if turn == 0:
            names = " and ".join(f"the {t}" for t in targets)
            plan = "each of them" if len(targets) > 1 else "it"
            calls = "\n".join(format_tool_call(self.pointer, {"image": 0, "obj_name": t}) for t in targets)
            return f"<think>I need where {names} {'are' if len(targets) > 1 else 'is'}. I will point at {plan} " \
                   f"with {self.pointer}.</think>\n{calls}"
        points = _tool_points(conversation)
        first = points[0] if points else None
        if turn == 1 and first is not None and self.segmenter:
            x, y = first
            return (f"<think>The {targets[0]} is at ({x:.3f}, {y:.3f}). I will segment it from that point to "
                    f"check that the point lies on the object.</think>\n"
                    + format_tool_call(self.segmenter, {"image": 0, "x": round(x, 4), "y": round(y, 4)}))
        return self._answer(question, targets, points)

    @staticmethod
    def _answer(question: str, targets: list[str], points: list) -> str:
        lowered = question.lower()
        if len(targets) > 1 and len(points) > 1 and points[0] and points[1] and "yes or no" in lowered:
            (x0, y0), (x1, y1) = points[0], points[1]
            for word, holds, axis in (("left", x0 < x1, "x"), ("right", x0 > x1, "x"),
                                      ("above", y0 < y1, "y"), ("below", y0 > y1, "y")):
                if re.search(rf"\b{word}\b", lowered):
                    first, second = (x0, x1) if axis == "x" else (y0, y1)
                    return (f"<think>The {targets[0]} has {axis} = {first:.3f} and the {targets[1]} {axis} = "
                            f"{second:.3f}, so the {targets[0]} is {'' if holds else 'not '}{word} of the "
                            f"{targets[1]}.</think>\n<answer>{'yes' if holds else 'no'}</answer>")
        if points and points[0]:
            x, y = points[0]
            return (f"<think>The pointing tool put the {targets[0]} at ({x:.3f}, {y:.3f}).</think>\n"
                    f"<answer>[({x:.4f}, {y:.4f})]</answer>")
        return f"<think>The pointing tool could not find the {targets[0]}.</think>\n<answer>unknown</answer>"


# ---------------------------------------------------------------------------------------------- the registry

def _api_configured(provider: str) -> bool:
    return any(os.environ.get(name) for name in _API_ENV.get(provider, ()))


class PolicyRegistry:
    """Lists the policies the page offers and builds them (checkpoints are loaded once and kept, one at a time).

    ``make`` returns ``(policy, lock, native_tools)``: runs of one policy object hold its lock, since a local
    model is not safe to call from two threads; ``native_tools`` is True for API models, whose system prompt
    carries no ``<tools>`` block.
    """

    def __init__(self, results_dirs: Sequence[str | os.PathLike] = ("results",), checkpoints: Sequence[str] = (),
                 api_models: Sequence[str] = DEFAULT_API_MODELS, max_new_tokens: int = 256):
        self.results_dirs = [Path(p) for p in results_dirs]
        self.checkpoints = list(checkpoints)
        self.api_models = list(api_models)
        self.max_new_tokens = max_new_tokens
        self._loaded: dict[str, tuple[Any, threading.Lock]] = {}
        self._lock = threading.Lock()

    @staticmethod
    def teacher_class() -> type | None:
        """``spacetools.teachers.ScriptedTeacher`` if that module exists, else None."""
        try:
            module = importlib.import_module("spacetools.teachers")
        except ImportError:
            return None
        return getattr(module, "ScriptedTeacher", None)

    def available(self) -> list[PolicyInfo]:
        teacher = self.teacher_class()
        infos = [PolicyInfo("scripted_teacher", "Scripted universal teacher", teacher is not None,
                            "" if teacher else "spacetools.teachers.ScriptedTeacher is not installed yet"),
                 PolicyInfo("scripted_tools", "Point-and-segment script (real tools)", True)]
        for path in find_checkpoints(self.results_dirs, self.checkpoints):
            infos.append(PolicyInfo(f"checkpoint:{path}", f"Checkpoint {path}", True))
        for spec in self.api_models:
            provider = spec.partition(":")[0]
            configured = _api_configured(provider)
            variables = " or ".join(_API_ENV.get(provider, ("an API key",)))
            infos.append(PolicyInfo(spec, f"API model {spec}", configured, "" if configured else f"set {variables}"))
        return infos

    def default_spec(self) -> str:
        """The teacher when it exists, else the point-and-segment script."""
        return "scripted_teacher" if self.teacher_class() is not None else "scripted_tools"

    def make(self, spec: str, toolshed: Any = None) -> tuple[Any, threading.Lock, bool]:
        """Build (or reuse) the policy named ``spec``; raises :class:`PolicyUnavailable` with the reason."""
        if spec == "scripted_tools":  # the demo's own fallback script
            return self._scripted_tools(toolshed), threading.Lock(), False
        from spacetools.agent.policy_specs import FORMS, parse_policy_spec

        try:
            parsed = parse_policy_spec(spec)
        except ValueError:
            raise PolicyUnavailable(f"unknown policy {spec!r}; expected scripted_tools or {FORMS}") from None
        if parsed.kind == "checkpoint":
            return (*self._checkpoint(parsed.argument), False)
        if parsed.kind == "api":
            return self._api(parsed.provider, parsed.model, toolshed), threading.Lock(), True
        if spec == "scripted_teacher" and self.teacher_class() is None:
            raise PolicyUnavailable("the scripted teacher (spacetools.teachers.ScriptedTeacher) is not "
                                    "available; choose scripted_tools")
        from spacetools.agent.policy_specs import make_policy

        try:
            policy = make_policy(parsed, toolshed=toolshed)
        except Exception as error:
            raise PolicyUnavailable(f"{spec} could not be built: {type(error).__name__}: {error}") from error
        return policy, threading.Lock(), False

    @staticmethod
    def _scripted_tools(toolshed: Any) -> PointAndSegmentPolicy:
        if toolshed is None:
            raise PolicyUnavailable("scripted_tools needs tools; start the demo without --no-tools")
        served = set(toolshed.specs())
        pointer = next((name for name in ("point1.detect_one", "point2.detect_one") if name in served), None)
        if pointer is None:
            raise PolicyUnavailable("scripted_tools needs a pointing tool (point1 or point2) in the tool config")
        segmenter = "sam2.segment_from_point" if "sam2.segment_from_point" in served else None
        return PointAndSegmentPolicy(pointer, segmenter)

    def _checkpoint(self, path: str) -> tuple[Any, threading.Lock]:
        if not Path(path).is_dir():
            raise PolicyUnavailable(f"checkpoint {path!r} is not a directory")
        key = str(Path(path).resolve())
        with self._lock:
            if key not in self._loaded:
                from spacetools.agent.policy_specs import PolicySpec, make_policy

                self._loaded.clear()  # one local model in memory at a time
                try:
                    policy = make_policy(PolicySpec("checkpoint", path), max_new_tokens=self.max_new_tokens,
                                         batch_size=1)
                    policy.name = str(path)  # the page shows which checkpoint answered
                except Exception as error:
                    raise PolicyUnavailable(f"could not load checkpoint {path}: {type(error).__name__}: {error}") \
                        from error
                self._loaded[key] = (policy, threading.Lock())
            return self._loaded[key]

    def _api(self, provider: str, model: str, toolshed: Any) -> Any:
        from spacetools.agent.api_models import APIModelNotConfigured
        from spacetools.agent.policy_specs import PolicySpec, make_policy

        try:
            return make_policy(PolicySpec("api", f"{provider}:{model}"), toolshed=toolshed,
                               max_new_tokens=self.max_new_tokens)
        except APIModelNotConfigured as error:
            raise PolicyUnavailable(str(error)) from error
        except ImportError as error:
            raise PolicyUnavailable(f"{provider} client not installed ({error}); pip install 'spacetools[api]'") \
                from error
