"""Rewards of the training phases: the task reward of a rollout's final answer, and the Tool NIRL reward.

Rollout rewards route by the task's type through :func:`spacetools.rewards.score` (pointing uses the profile's
metric and binary clip) and add the optional format score, ``R = R_acc + lambda * R_format`` (lambda = the
profile's ``rewards.format_weight``). ``point_normalise=False`` (Table 13's "w/o Norm." rows) replaces a pointing
reward by its raw geometric quantity (:func:`unnormalised_point_reward`). NIRL (the paper's appendix): a tool-call
turn earns 1 only when its format is right and the tool name and arguments match the reference call exactly; a
final-answer turn earns the task reward.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from typing import Any

from spacetools.rewards import (
    binary_point_reward,
    format_score,
    region_centroid,
    score,
    signed_distance_to_hull,
)

__all__ = ["RewardConfig", "RewardResult", "calls_match", "nirl_reward", "task_image_size", "task_reward",
           "trajectory_reward", "unnormalised_point_reward"]


@dataclasses.dataclass
class RewardConfig:
    """The profile's reward choices (``rewards:`` section)."""

    point_metric: str = "nndc"
    point_clip: bool = True
    format_weight: float = 0.0
    require_tool_call: bool = False
    #: False: pointing rewards are the raw (unbounded) quantities of :func:`unnormalised_point_reward`.
    point_normalise: bool = True
    #: Rollout rewards lose this times the share of their tool calls that failed (0: the paper's reward).
    tool_error_penalty: float = 0.0
    #: Rollout rewards gain this times the share of their tool calls that ran (0: the paper's reward).
    tool_success_bonus: float = 0.0
    #: What the final answer needs for the bonus: ``run``, nothing; ``answer``, the task's form (a yes/no, a choice,
    #: a point); ``correct``, to be right (the bonus is scaled by the accuracy). See ``RewardsConfig``.
    tool_success_bonus_needs: str = "run"

    @classmethod
    def from_profile(cls, profile: Any, **overrides: Any) -> RewardConfig:
        """The profile's ``rewards:`` section, with ``overrides`` (a stage's reward variant) on top.

        >>> RewardConfig.from_profile(None, point_metric="nsdh", point_clip=False).point_metric
        'nsdh'
        >>> RewardConfig.from_profile(None, point_metrc="nsdh")
        Traceback (most recent call last):
        ...
        TypeError: unknown reward override(s) ['point_metrc']; known: format_weight, point_clip, point_metric, point_normalise, require_tool_call, tool_error_penalty, tool_success_bonus, tool_success_bonus_needs
        """
        section = getattr(profile, "rewards", None)
        known = {field.name for field in dataclasses.fields(cls)}
        # The profile's section has the same field names: every one it sets is taken over (none is listed twice).
        config = cls(**{name: getattr(section, name) for name in known if hasattr(section, name)})
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise TypeError(f"unknown reward override(s) {unknown}; known: {', '.join(sorted(known))}")
        return dataclasses.replace(config, **overrides)


@dataclasses.dataclass
class RewardResult:
    """A reward, its accuracy and format parts, and why."""

    value: float
    accuracy: float
    format: float = 0.0
    reason: str = "ok"
    #: the final answer parsed in the task's form (right or wrong)
    answered: bool = True


def unnormalised_point_reward(point: Sequence[float], region: Any, metric: str = "nndc", clip: bool = True,
                              pixels: float = 1.0) -> float:
    """A pointing reward without its normalisation to [0, 1] (Table 13's "w/o Norm." rows), larger is better.

    The raw quantity each normalised reward is built from: NNDC -> ``-d``, minus the distance to the region's
    centroid; NSDH -> ``-s``, minus the signed distance to the hull (positive inside); NAC -> ``-dA / A0``, minus the
    hull's relative growth. Distances are in pixels (``pixels``: the image's side, sqrt(W H); 1: normalised
    units). ``clip`` is the binary clip of the normalised rewards, ``max(R, R_B)`` for a point inside the region;
a miss keeps its raw (negative) value: ``max(R, 0)`` there would turn every clipped variant into the binary
reward. On rewards in [0, 1] this is exactly ``max(R, R_B)``. ``binary`` is itself.

    >>> square = [[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]]
    >>> round(unnormalised_point_reward((0.8, 0.5), square, "nndc", pixels=128), 2)
    -38.4
    >>> unnormalised_point_reward((0.55, 0.5), square, "nndc", pixels=128)
    1.0
    >>> round(unnormalised_point_reward((0.55, 0.5), square, "nsdh", pixels=128), 2)
    6.4
    >>> round(unnormalised_point_reward((0.8, 0.5), square, "nac", clip=False), 2)  # the hull grows by half
    -0.5
    """
    if metric == "binary":
        return binary_point_reward(point, region)
    x, y = float(point[0]), float(point[1])
    if metric == "nndc":
        cx, cy = region_centroid(region)
        value = -math.hypot(x - cx, y - cy) * pixels
    elif metric == "nsdh":
        value = -signed_distance_to_hull(region, (x, y)) * pixels
    elif metric == "nac":
        from shapely.geometry import MultiPoint, Point

        from spacetools.rewards.geometry import region_hull

        hull = region_hull(region)
        if hull.area <= 0:  # a degenerate region: minus the distance to it
            value = -hull.distance(Point(x, y)) * pixels
        else:
            grown = MultiPoint(list(hull.exterior.coords) + [(x, y)]).convex_hull.area
            value = -max(0.0, grown - hull.area) / hull.area
    else:
        raise ValueError(f"unknown pointing metric {metric!r}")
    hit = binary_point_reward(point, region)
    return max(value, hit) if clip and hit else value


def _raw_point_score(text: str, truth: dict, config: RewardConfig, image_size: Sequence[int] | None
                     ) -> tuple[float, str]:
    """The un-normalised pointing reward of ``text``; an answer without a point gets 0, as in :func:`score`.

    That 0 is above every miss (misses are negative): the failure mode the paper's "w/o Norm." rows show.
    """
    parsed = score("point", text, {**truth, "metric": "binary"})  # parses the first point as the evaluation does
    if parsed.parsed is None:
        return 0.0, parsed.reason
    pixels = math.sqrt(float(image_size[0]) * float(image_size[1])) if image_size else 1.0
    region = truth["polygon"] if "polygon" in truth else truth["mask"]
    try:
        value = unnormalised_point_reward(parsed.parsed, region, truth.get("metric", config.point_metric),
                                          bool(truth.get("clip", config.point_clip)), pixels)
    except Exception as error:  # noqa: BLE001 - a reward must never crash a rollout
        return 0.0, f"could not score: {type(error).__name__}: {error}"
    return (value, "ok") if math.isfinite(value) else (0.0, "the reward was not finite")


def task_reward(task_type: str | None, text: str, ground_truth: Any, config: RewardConfig | None = None,
                format_text: str | None = None, image_size: Sequence[int] | None = None) -> RewardResult:
    """Score ``text`` for ``task_type`` (``format_text``: the text the format score checks, default ``text``).

    ``image_size`` (width, height) gives un-normalised pointing rewards their pixel units.

    >>> gt = {"polygon": [[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]]}
    >>> task_reward("point", "<think>x</think><answer>(0.5, 0.5)</answer>", gt, RewardConfig(format_weight=0.3)).value
    1.3
    >>> task_reward("yes_no", "<answer>no</answer>", {"answer": "yes"}).value
    0.0
    >>> round(task_reward("point", "<answer>(0.8, 0.5)</answer>", gt, RewardConfig(point_normalise=False),
    ...                   image_size=(128, 128)).value, 2)
    -38.4
    """
    config = config or RewardConfig()
    if task_type is None or not isinstance(ground_truth, dict):
        return RewardResult(0.0, 0.0, reason="the task has no type or ground truth")
    truth = dict(ground_truth)
    if task_type == "point":
        truth.setdefault("metric", config.point_metric)
        truth.setdefault("clip", config.point_clip)
    result = score(task_type, text or "", truth)
    accuracy, reason = float(result.value), result.reason
    if task_type == "point" and not config.point_normalise and truth["metric"] != "binary":
        accuracy, reason = _raw_point_score(text or "", truth, config, image_size)
    form = format_score(format_text if format_text is not None else (text or ""), config.require_tool_call)
    value = accuracy + (config.format_weight * form if config.format_weight else 0.0)
    return RewardResult(value, accuracy, form, reason, answered=result.parsed is not None)


def task_image_size(task: Any) -> tuple[int, int] | None:
    """(width, height) of the first image of a rollout task's messages (PIL image or path), or None."""
    for message in getattr(task, "messages", None) or []:
        content = message.get("content")
        if not isinstance(content, list):
            continue
        for item in content:
            image = item.get("image") if isinstance(item, dict) and item.get("type") == "image" else None
            if hasattr(image, "size"):
                return tuple(image.size)
            if isinstance(image, str) and not image.startswith("data:"):
                try:
                    from PIL import Image

                    with Image.open(image) as handle:
                        return tuple(handle.size)
                except OSError:
                    return None
    return None


def trajectory_reward(trajectory: Any, task: Any, config: RewardConfig | None = None) -> RewardResult:
    """The rollout's reward: its final answer scored for the task; the format score sees every assistant turn.

    With ``config.tool_error_penalty`` the reward loses that times the share of the rollout's tool calls that
    failed, and with ``config.tool_success_bonus`` it gains that times the share that ran (a rollout without calls
    neither loses nor gains; ``tool_success_bonus_needs`` says what its final answer needs for the bonus: nothing,
    the task's form, or to be right). The accuracy stays the task's.
    """
    config = config or RewardConfig()
    texts = [turn.text for turn in trajectory.turns]
    size = task_image_size(task) if task.task_type == "point" and not config.point_normalise else None
    result = task_reward(task.task_type, trajectory.final_text or "", task.ground_truth, config,
                         format_text="".join(texts), image_size=size)
    calls = getattr(trajectory, "num_tool_calls", 0)
    if calls:
        failed = trajectory.num_tool_errors / calls
        if config.tool_error_penalty and failed:
            result = dataclasses.replace(result, value=result.value - config.tool_error_penalty * failed,
                                         reason=f"{result.reason}; {failed:.0%} of tool calls failed")
        bonus = config.tool_success_bonus * (1 - failed) * _bonus_share(result, config.tool_success_bonus_needs)
        if bonus:
            result = dataclasses.replace(result, value=result.value + bonus,
                                         reason=f"{result.reason}; {1 - failed:.0%} of tool calls ran")
    return result


def _bonus_share(result: RewardResult, needs: str) -> float:
    """The share of the tool bonus a rollout's final answer earns under ``needs`` (``run``, ``answer``, ``correct``).

    >>> [_bonus_share(RewardResult(0.0, 0.0, answered=False), n) for n in ("run", "answer", "correct")]
    [1.0, 0.0, 0.0]
    >>> [_bonus_share(RewardResult(0.4, 0.4), n) for n in ("run", "answer", "correct")]
    [1.0, 1.0, 0.4]
    """
    if needs == "run":
        return 1.0
    if needs == "answer":
        return float(result.answered)
    if needs == "correct":
        return min(max(result.accuracy, 0.0), 1.0) if result.answered else 0.0
    raise ValueError(f"rewards.tool_success_bonus_needs must be run, answer or correct, not {needs!r}")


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
