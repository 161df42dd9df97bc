"""Evaluate any policy on any split through the one rollout loop, then score every sample.

A policy spec names what answers (``checkpoint:<dir>``, ``scripted_teacher``, ``api:<provider>:<model>``,
``oracle``, ``chance``); the mode picks the prompt (``tools``: the profile's stage-2 prompt with Toolshed,
``direct`` / ``cot``: the tool-free prompts of the paper's Table 11, no tools). Trajectories are appended as
they finish (a rerun resumes), and the samples are scored afterwards from the trajectory file, so the
scores always describe exactly what is on disk. Reference answerers need no model and no loop.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import zlib
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

__all__ = ["MODES", "EvalSettings", "PolicySkipped", "parse_policy_spec", "resolve_policy", "run_evaluation",
           "stratified_subsample"]

MODES = ("tools", "direct", "cot")
REFERENCE_SPECS = ("oracle", "chance")


class PolicySkipped(RuntimeError):
    """The policy cannot run here (no API key, no endpoint); the message says what to set."""


@dataclasses.dataclass
class EvalSettings:
    """Decoding and loop limits of one evaluation (defaults: the profile's ``eval`` section)."""

    max_samples_per_task: int = 0
    max_turns: int = 8
    max_new_tokens: int = 256
    batch_size: int = 16
    temperature: float = 0.0
    seed: int = 0
    tool_timeout_s: float = 60.0
    #: a checkpoint's next turn continues from its last turn's keys and values (spacetools.policy.turn_cache)
    reuse_turns: bool = True
    #: the rollout loop's gathering window before a batched generation (None: RolloutConfig's default)
    batch_window_s: float | None = None

    @classmethod
    def from_profile(cls, profile: Any, **overrides: Any) -> EvalSettings:
        """From ``profile.eval`` (and the profile seed / tool timeout); ``None`` overrides are ignored."""
        section = profile.eval
        values = {"max_samples_per_task": section.max_samples_per_task, "max_turns": section.max_turns,
                  "max_new_tokens": section.max_new_tokens, "batch_size": section.batch_size,
                  "temperature": section.temperature, "seed": profile.seed,
                  "tool_timeout_s": profile.tools.call_timeout_s}
        values.update({key: value for key, value in overrides.items() if value is not None})
        return cls(**values)


def stratified_subsample(records: Sequence[Any], per_task: int, seed: int = 0) -> list[Any]:
    """At most ``per_task`` records of each ``qa_type``, drawn with a fixed seed; input order is kept.

    The draw for one task does not depend on the other tasks (its generator is seeded by the task name), so
    adding a task to a split leaves the others' samples unchanged. ``per_task`` <= 0 keeps everything.

    >>> from types import SimpleNamespace as R
    >>> records = [R(id=i, qa_type="a" if i % 3 else "b") for i in range(9)]
    >>> [r.id for r in stratified_subsample(records, 2, seed=0)] == [r.id for r in stratified_subsample(records, 2)]
    True
    >>> sorted(sum(1 for r in stratified_subsample(records, 2) if r.qa_type == t) for t in "ab")
    [2, 2]
    """
    if per_task <= 0:
        return list(records)
    import numpy as np

    positions: dict[str, list[int]] = defaultdict(list)
    for position, record in enumerate(records):
        positions[record.qa_type].append(position)
    kept: set[int] = set()
    for qa_type, indices in positions.items():
        if len(indices) <= per_task:
            kept.update(indices)
            continue
        rng = np.random.default_rng([seed, zlib.crc32(qa_type.encode())])
        kept.update(int(i) for i in rng.choice(indices, size=per_task, replace=False))
    return [record for position, record in enumerate(records) if position in kept]


def parse_policy_spec(spec: str) -> tuple[str, str]:
    """``(kind, argument)`` of an evaluation policy spec: the shared forms of
    :mod:`spacetools.agent.policy_specs` plus the reference answerers (``oracle``, ``chance``).

    >>> parse_policy_spec("checkpoint:results/train/dirl/final")
    ('checkpoint', 'results/train/dirl/final')
    >>> parse_policy_spec("api:anthropic:claude-sonnet-4-5")
    ('api', 'anthropic:claude-sonnet-4-5')
    >>> parse_policy_spec("scripted_teacher")
    ('scripted_teacher', '')
    >>> parse_policy_spec("oracle")
    ('oracle', '')
    """
    from spacetools.agent.policy_specs import FORMS
    from spacetools.agent.policy_specs import parse_policy_spec as parse_shared

    if spec in REFERENCE_SPECS:
        return spec, ""
    try:
        parsed = parse_shared(spec)
    except ValueError:
        raise ValueError(f"policy spec {spec!r}: expected {FORMS}, oracle or chance") from None
    return (parsed.argument, "") if parsed.kind == "named" else (parsed.kind, parsed.argument)


def resolve_policy(spec: str, *, profile: Any, toolshed: Any, mode: str, settings: EvalSettings,
                   tools: Sequence[str] | None = None, cache_dir: str | None = None) -> tuple[Any, bool]:
    """The policy object of ``spec`` and whether it takes tools natively (API models) instead of in the prompt.

    Raises :class:`PolicySkipped` for API models without a key and for a named policy whose module is missing.
    """
    from spacetools.agent.policy_specs import make_policy

    kind, _ = parse_policy_spec(spec)
    if kind in REFERENCE_SPECS:
        raise ValueError(f"{spec} is a reference answerer: it needs no policy object")
    options = {"slip_rate": 0.0} if kind == "scripted_teacher" else None  # evaluation: no deliberate slips
    try:
        policy = make_policy(spec, toolshed=toolshed, tools=tools, native_tools=mode == "tools",
                             max_new_tokens=settings.max_new_tokens, batch_size=settings.batch_size,
                             temperature=settings.temperature, seed=profile.seed, options=options,
                             reuse_turns=settings.reuse_turns, **({"cache_dir": cache_dir} if kind == "api" else {}))
    except ImportError as error:
        raise PolicySkipped(f"{spec} is not available: {error}") from None
    except Exception as error:
        from spacetools.agent.api_models import APIModelNotConfigured

        if isinstance(error, APIModelNotConfigured):
            raise PolicySkipped(f"{spec}: {error}") from None
        raise
    return policy, kind == "api"


def _trained_prompt(policy: Any) -> dict | None:
    """The ``spacetools_prompt.json`` a GRPO stage leaves in its checkpoint (system prompt and tools), if any."""
    if not isinstance(policy, str):
        return None
    kind, argument = parse_policy_spec(policy)
    if kind != "checkpoint":
        return None
    from spacetools.train.runner import PROMPT_FILE

    path = Path(argument) / PROMPT_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _reference_samples(records: Sequence[Any], kind: str) -> list[dict]:
    from .evaluate import score_outputs
    from .reference_policies import REFERENCE_POLICIES

    answer = REFERENCE_POLICIES[kind]
    return score_outputs(records, lambda r: answer(r.task_type, r.ground_truth, r.id, r.answer))


def _reference_trajectories(records: Sequence[Any], samples: Sequence[dict], kind: str) -> list[Any]:
    """One-turn trajectories for a reference answerer, so every evaluation folder has the same files."""
    from spacetools.agent.trajectory import Trajectory, Turn

    trajectories = []
    for record, sample in zip(records, samples):
        text = sample["output"]
        trajectories.append(Trajectory(
            id=record.id, question=record.question, image_paths=[str(i) for i in record.images
                                                                 if not str(i).startswith("data:")],
            task_id=record.id, task_type=record.task_type, ground_truth=record.ground_truth,
            turns=[Turn(index=0, text=text)], final_text=text, final_answer=text, reward=float(sample["value"]),
            reward_reason=sample["reason"], stop_reason="answer", policy=kind,
            metadata={"qa_type": record.qa_type, "split": record.split, "data_source": record.data_source}))
    return trajectories


#: The argument through which a tool names an object of the question (pointers, SAM2): its value should be copied
#: from the question, and how often it is says whether a policy grounds its calls (``name_argument_grounding``).
NAME_ARGUMENT = "obj_name"


def _name_arguments(trajectory: Any) -> tuple[int, int]:
    """(object-name arguments, those found in the question): case-insensitive, a leading article dropped."""
    question = " ".join(str(trajectory.question or "").lower().split())
    total = found = 0
    for turn in trajectory.turns:
        for call in turn.calls:
            value = (call.arguments or {}).get(NAME_ARGUMENT) if isinstance(call.arguments, dict) else None
            if not isinstance(value, str):
                continue
            total += 1
            name = " ".join(value.lower().split())
            name = name[4:] if name.startswith("the ") else name
            found += bool(name) and name in question
    return total, found


def _trajectory_fields(trajectory: Any) -> dict:
    """Per-sample loop facts kept beside the score (for failure analysis and tool-use statistics)."""
    if trajectory is None:
        return {"stop_reason": "missing", "turns": 0, "tool_calls": 0, "tool_errors": 0, "tools_used": [],
                "name_arguments": 0, "name_arguments_in_question": 0}
    names, grounded = _name_arguments(trajectory)
    return {"stop_reason": trajectory.stop_reason, "turns": len(trajectory.turns),
            "tool_calls": trajectory.num_tool_calls, "tool_errors": trajectory.num_tool_errors,
            "tools_used": sorted({call.name.split(".")[0] for turn in trajectory.turns for call in turn.calls
                                  if call.name}),
            "name_arguments": names, "name_arguments_in_question": grounded}


def _open_toolshed(profile: Any, toolshed: Any, tools: Sequence[str] | None = None) -> tuple[Any, bool]:
    """(client, started here): an existing client, one attached by name, or the profile's tools served here
    (only ``tools`` when given: a pointing-only checkpoint does not wait for the other tools' actors)."""
    if toolshed is not None and not isinstance(toolshed, str):
        return toolshed, False
    from spacetools.toolshed import connect, job_toolshed

    if isinstance(toolshed, str) and toolshed:
        return connect(toolshed, address=profile.tools.address or "auto"), False
    os.environ.setdefault("SPACETOOLS_RESULTS", profile.results_dir)
    logger.info("tool profile %s for this evaluation (tools: %s)", profile.tools.config,
                ", ".join(tools) if tools else "all")
    return job_toolshed(profile.tools.config, address=profile.tools.address or None, tools=tools,
                        embedded=True), True


def run_evaluation(records: Sequence[Any], out_dir: str | Path, *, profile: Any, policy: str | Any,
                   mode: str = "tools", model_name: str = "", split: str = "test", group: str = "",
                   tools: Sequence[str] | None = None, toolshed: Any = None, settings: EvalSettings | None = None,
                   records_root: str | None = None, cache_dir: str | None = None, progress: bool = True) -> dict:
    """Evaluate ``policy`` (a spec string or a policy object) on ``records``; writes and returns ``scores.json``.

    ``out_dir`` receives ``samples.jsonl``, ``scores.json`` and ``trajectories.jsonl`` (+ ``images/``).
    ``toolshed`` is a client, the name of a running Toolshed, or ``None`` (serve ``profile.tools.config`` in
    this process); tool-free modes use none. Records are subsampled per task (``max_samples_per_task``).
    """
    from spacetools.agent.trajectory import TrajectoryWriter, read_trajectories, write_trajectories

    from .evaluate import score_output, write_evaluation

    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: expected one of {MODES}")
    settings = settings or EvalSettings.from_profile(profile)
    out_dir = Path(out_dir)
    spec = policy if isinstance(policy, str) else f"object:{getattr(policy, 'name', type(policy).__name__)}"
    model_name = model_name or (spec if isinstance(policy, str) else getattr(policy, "name", "policy"))
    selected = stratified_subsample(records, settings.max_samples_per_task, settings.seed)
    logger.info("evaluating %s (%s, mode %s) on %d of %d records of %s", model_name, spec, mode, len(selected),
                len(records), split)
    extra = {"policy": spec, "mode": mode, "settings": dataclasses.asdict(settings),
             "tools": list(tools) if tools else None}

    if isinstance(policy, str) and policy in REFERENCE_SPECS:
        samples = _reference_samples(selected, policy)
        write_trajectories(_reference_trajectories(selected, samples, policy), out_dir)
        for sample in samples:
            sample.update(_trajectory_fields(None), stop_reason="answer", turns=1)
        return write_evaluation(samples, out_dir, model=model_name, split=split, group=group or "reference",
                                extra=extra)

    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.agent.rollout import RolloutConfig, RolloutEngine

    client, started_here = (None, False)
    trained = _trained_prompt(policy) if mode == "tools" else None  # (checkpoint specs only, never API models)
    if trained is not None:
        tools = tools or trained.get("tools")
    if mode == "tools":
        client, started_here = _open_toolshed(profile, toolshed, tools)
    try:
        if isinstance(policy, str):
            policy_object, native = resolve_policy(policy, profile=profile, toolshed=client, mode=mode,
                                                   settings=settings, tools=tools, cache_dir=cache_dir)
        else:
            policy_object, native = policy, bool(getattr(policy, "concurrent", False))
        if trained is not None:  # evaluate a checkpoint with the prompt and tools it trained with
            system, tools = trained["system_prompt"], tools or trained.get("tools")
            logger.info("using the checkpoint's training prompt (tools: %s)", tools or "all")
        else:
            system = profile_system_prompt(profile, None if (native or client is None) else client,
                                           phase="stage2_irl", mode=mode)
        writer = TrajectoryWriter(out_dir)
        config = RolloutConfig(max_turns=settings.max_turns if mode == "tools" else 1,
                               max_new_tokens=settings.max_new_tokens, max_batch_size=settings.batch_size,
                               tool_timeout_s=settings.tool_timeout_s, feedback_without_action=mode == "tools",
                               **({} if settings.batch_window_s is None else {"batch_window_s": settings.batch_window_s}))
        engine = RolloutEngine(policy_object, client, config, tools=list(tools) if tools else None, writer=writer)
        pending = [record for record in selected if record.id not in writer.done_ids]
        if len(pending) < len(selected):
            logger.info("resuming: %d of %d samples already have a trajectory", len(selected) - len(pending),
                        len(selected))
        _run_chunks(engine, pending, system, records_root, settings.batch_size, progress, model_name)
        reuse = getattr(getattr(policy_object, "turn_cache", None), "stats", None)
        if reuse and reuse["calls"]:
            total = reuse["reused_tokens"] + reuse["computed_tokens"]
            logger.info("cross-turn KV reuse: %d of %d generation calls continued stored rows; %.0f%% of %d prompt "
                        "tokens reused", reuse["reused_calls"], reuse["calls"], 100 * reuse["reused_tokens"] / total,
                        total)
    finally:
        if started_here and client is not None:
            client.close()

    by_id = {trajectory.id: trajectory for trajectory in read_trajectories(out_dir)}
    samples = []
    for record in selected:
        trajectory = by_id.get(record.id)
        sample = score_output(record, (trajectory.final_text or "") if trajectory is not None else "")
        if trajectory is None:
            sample["reason"] = "no trajectory was written for this sample"
        elif trajectory.stop_reason == "error":
            sample["reason"] = f"rollout failed: {trajectory.metadata.get('error', 'unknown error')}"
        sample.update(_trajectory_fields(trajectory))
        samples.append(sample)
    scores = write_evaluation(samples, out_dir, model=model_name, split=split, group=group, extra=extra)
    return scores


def _run_chunks(engine: Any, records: Sequence[Any], system: str, root: str | None, batch_size: int,
                progress: bool, label: str) -> None:
    """Roll out ``records`` a few batches at a time (bounded memory, a progress bar, frequent checkpoints)."""
    from tqdm.auto import tqdm

    from spacetools.agent.rollout import RolloutTask

    chunk = max(1, 4 * batch_size)
    with tqdm(total=len(records), desc=f"eval {label}", unit="sample", disable=not progress) as bar:
        for start in range(0, len(records), chunk):
            tasks = []
            for record in records[start:start + chunk]:
                try:
                    tasks.append(RolloutTask.from_record(record, system, root=root))
                except Exception as error:  # noqa: BLE001 - an unreadable image loses one sample, not the run
                    logger.warning("sample %s cannot be opened (%s: %s); it scores 0", record.id,
                                   type(error).__name__, error)
            engine.run(tasks)
            bar.update(len(records[start:start + chunk]))
