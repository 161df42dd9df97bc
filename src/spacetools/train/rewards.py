"""Rewards of the training phases: the task reward of a rollout's final answer, and the Tool NIRL reward.

Rollout rewards route by the task's type through :func:`spacetools.rewards.score` (pointing uses the profile's
metric and binary clip) and add the optional format score, ``R = R_acc + lambda * R_format`` (lambda = the
profile's ``rewards.format_weight``). NIRL (the paper's appendix): a tool-call turn earns 1 only when its format is
right and the tool name and arguments match the reference call exactly; a final-answer turn earns the task reward.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from typing import Any

from spacetools.rewards import format_score, score

__all__ = ["RewardConfig", "RewardResult", "calls_match", "nirl_reward", "task_reward", "trajectory_reward"]


@dataclasses.dataclass
class RewardConfig:
    """The profile's reward choices (``rewards:`` section)."""

    point_metric: str = "nndc"
    point_clip: bool = True
    format_weight: float = 0.0
    require_tool_call: bool = False

    @classmethod
    def from_profile(cls, profile: Any) -> RewardConfig:
        section = getattr(profile, "rewards", None)
        if section is None:
            return cls()
        return cls(section.point_metric, section.point_clip, section.format_weight, section.require_tool_call)


@dataclasses.dataclass
class RewardResult:
    """A reward, its accuracy and format parts, and why."""

    value: float
    accuracy: float
    format: float = 0.0
    reason: str = "ok"


def task_reward(task_type: str | None, text: str, ground_truth: Any, config: RewardConfig | None = None,
                format_text: str | None = None) -> RewardResult:
    """Score ``text`` for ``task_type`` (``format_text``: the text the format score checks, default ``text``).

    >>> gt = {"polygon": [[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]]}
    >>> task_reward("point", "<think>x</think><answer>(0.5, 0.5)</answer>", gt, RewardConfig(format_weight=0.3)).value
    1.3
    >>> task_reward("yes_no", "<answer>no</answer>", {"answer": "yes"}).value
    0.0
    """
    config = config or RewardConfig()
    if task_type is None or not isinstance(ground_truth, dict):
        return RewardResult(0.0, 0.0, reason="the task has no type or ground truth")
    truth = dict(ground_truth)
    if task_type == "point":
        truth.setdefault("metric", config.point_metric)
        truth.setdefault("clip", config.point_clip)
    result = score(task_type, text or "", truth)
    form = format_score(format_text if format_text is not None else (text or ""), config.require_tool_call)
    value = float(result.value) + (config.format_weight * form if config.format_weight else 0.0)
    return RewardResult(value, float(result.value), form, result.reason)


def trajectory_reward(trajectory: Any, task: Any, config: RewardConfig | None = None) -> RewardResult:
    """The rollout's reward: its final answer scored for the task; the format score sees every assistant turn."""
    texts = [turn.text for turn in trajectory.turns]
    return task_reward(task.task_type, trajectory.final_text or "", task.ground_truth, config,
                       format_text="".join(texts))


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def calls_match(predicted: Sequence[Any], reference: Sequence[dict]) -> bool:
    """Exact match of tool calls: same count, order, names and (JSON-equal) arguments.

    >>> from spacetools.agent.parsing import parse_turn
    >>> calls = parse_turn('<tool_call>{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "mug"}}'
    ...                    '</tool_call>').calls
    >>> calls_match(calls, [{"name": "point1.detect_one", "arguments": {"obj_name": "mug", "image": 0}}])
    True
    >>> calls_match(calls, [{"name": "point1.detect_one", "arguments": {"obj_name": "cup", "image": 0}}])
    False
    """
    if len(predicted) != len(reference) or not reference:
        return False
    for call, expected in zip(predicted, reference):
        if not getattr(call, "ok", True):
            return False
        if call.name != expected.get("name") or _canonical(call.arguments) != _canonical(expected.get("arguments", {})):
            return False
    return True


def nirl_reward(text: str, reference_calls: Sequence[dict] | None, task_type: str | None = None,
                ground_truth: Any = None, config: RewardConfig | None = None) -> RewardResult:
    """Tool NIRL reward of one turn against the teacher's turn.

    A reference with calls: 1 iff the format is right (``<think>`` then ``<tool_call>`` blocks, no answer) and
    the calls match exactly (:func:`calls_match`); else 0. A reference without calls (the final answer): the
    task reward of ``text``.

    >>> ref = [{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "mug"}}]
    >>> good = '<think>find it</think><tool_call>{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "mug"}}</tool_call>'
    >>> nirl_reward(good, ref).value, nirl_reward(good.replace("<think>find it</think>", ""), ref).value
    (1.0, 0.0)
    >>> nirl_reward("<answer>yes</answer>", None, "yes_no", {"answer": "yes"}).value
    1.0
    """
    from spacetools.agent.parsing import parse_turn

    if not reference_calls:
        return task_reward(task_type, text, ground_truth, config)
    parsed = parse_turn(text or "")
    form = float(bool(parsed.think) and bool(parsed.calls) and parsed.answer is None
                 and (text or "").lstrip().startswith("<think>"))
    match = calls_match(parsed.calls, reference_calls)
    value = float(form > 0 and match)
    reason = "ok" if value else ("format" if not form else "tool call differs from the reference")
    return RewardResult(value, value, form, reason)
