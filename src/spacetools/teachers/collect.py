"""Trace collection: roll a teacher out over training records, keep what reaches a correct answer, mix and export.

Every attempt is appended to ``<out>/attempts/trajectories.jsonl`` as soon as it ends (``TrajectoryWriter``), so
a killed run resumes where it stopped and nothing is attempted twice; the kept set is a pure function of the
attempts (reward threshold, de-duplication, yes/no balance), rewritten atomically to ``<out>/trajectories.jsonl``.
The teaching set mixes the teachers' kept traces at ``mix_ratio`` and is written for TRL and LLaMA-Factory.

Teaching-set files (``{R}/traces/teaching_set/``):

* ``trl.jsonl`` — one conversation per line, TRL's conversational format (``datasets.load_dataset("json",
  data_files=...)``): ``messages`` (list of ``{role, content, name, tool_call_id}``; ``role`` is system / user /
  assistant / tool; ``content`` is always a list of ``{"type": "text", "text": ...}`` or ``{"type": "image"}``
  parts; ``name`` / ``tool_call_id`` are set on tool messages only), ``images`` (absolute PNG paths, one per
  image part, in order: the question's image first, then the images tools returned), and ``id``, ``teacher``
  (``irl_teacher`` / ``universal`` / ``mock_robot``), ``qa_type``, ``task_type``, ``reward``, ``num_turns``.
  Assistant texts are the raw turns (``<think>``, ``<tool_call>`` JSON, ``<answer>``); the system prompt holds
  the ``<tools>`` block, so no ``tools`` column is needed. Train on assistant tokens only.
* ``sharegpt.json`` + ``dataset_info.json`` — the same conversations in LLaMA-Factory's ShareGPT format
  (``conversations`` of human / gpt / observation turns, one ``<image>`` tag per entry of ``images``, ``system``).
* ``data_card.json`` / ``data_card.md`` / ``data_card.png`` — counts per task and teacher, the mix (requested and
  achieved ratio, whether it was kept, each teacher's shortfall), each teacher's success rate, tool usage, turns
  per trace.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import random
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from spacetools.io import (
    fingerprint_changes,
    run_fingerprint,
    stale_path,
    write_json_atomic,
    write_text_atomic,
)
from spacetools.rewards.choice import normalize_choice

__all__ = [
    "TEACHERS", "answer_class", "balance", "collect", "dedupe", "export_teaching_set", "keep",
    "mix", "plot_card", "read_kept", "run_fingerprint", "schedule", "shares", "to_sharegpt", "to_trl", "unsolved",
]

logger = logging.getLogger(__name__)

TEACHERS = ("irl_teacher", "universal", "mock_robot")
ATTEMPTS = "attempts"


# ----------------------------------------------------------------------------------------- filters
def answer_class(trajectory: Any) -> str:
    """The answer class that balancing equalises: yes / no, the choice letter, or ``""`` for other tasks.

    An answer that writes a choice's text instead of its letter is in that choice's class, as the reward reads it.

    >>> from types import SimpleNamespace
    >>> answer_class(SimpleNamespace(task_type="yes_no", final_answer="Yes."))
    'yes'
    >>> answer_class(SimpleNamespace(task_type="multiple_choice", final_answer="(B)"))
    'B'
    >>> answer_class(SimpleNamespace(task_type="multiple_choice", final_answer="left",
    ...                              ground_truth={"answer": "B", "choices": ["right", "left"]}))
    'B'
    """
    answer = (getattr(trajectory, "final_answer", None) or "").strip()
    if trajectory.task_type == "yes_no":
        lowered = answer.lower()
        return "yes" if lowered.startswith("yes") else "no" if lowered.startswith("no") else ""
    if trajectory.task_type == "multiple_choice":
        choices = (getattr(trajectory, "ground_truth", None) or {}).get("choices")
        return normalize_choice(answer, choices) or ""
    return ""


def threshold_for(task_type: str | None, config: Any) -> float:
    return float((config.reward_thresholds or {}).get(task_type or "", config.reward_threshold))


def keep(trajectory: Any, config: Any, success: Callable[[Any], bool] | None = None) -> bool:
    """Whether an attempt counts as a correct demonstration: answered, reward at the task's threshold and, unless
    ``config.keep_failed_tool_use``, not one whose every tool call failed."""
    if trajectory.stop_reason != "answer":
        return False
    calls = [call for turn in trajectory.turns for call in turn.calls]
    if calls and all(call.error for call in calls) and not getattr(config, "keep_failed_tool_use", False):
        return False
    if success is not None:
        return bool(success(trajectory))
    return trajectory.reward is not None and trajectory.reward >= threshold_for(trajectory.task_type, config) - 1e-9


def _signature(trajectory: Any) -> tuple:
    return (trajectory.question, tuple(trajectory.image_paths[:1]), tuple(t.text for t in trajectory.turns))


def dedupe(trajectories: Iterable[Any]) -> list[Any]:
    """Drop repeated records (same id) and identical conversations (same question, image and turns)."""
    seen_ids, seen = set(), set()
    kept = []
    for trajectory in trajectories:
        key = _signature(trajectory)
        record = trajectory.task_id or trajectory.id
        if record in seen_ids or key in seen:
            continue
        seen_ids.add(record)
        seen.add(key)
        kept.append(trajectory)
    return kept


def balance(trajectories: Sequence[Any], per_task: int | dict[str, int] | None = None, balance_answers: bool = True,
            seed: int = 0) -> list[Any]:
    """Per task, at most ``per_task`` traces (one count for all, or a count per task: a task it lacks has no limit)
    with equally many of each answer class (yes/no, A/B)."""
    rng = random.Random(seed)
    by_task: dict[str, list] = collections.defaultdict(list)
    for trajectory in trajectories:
        by_task[trajectory.metadata.get("qa_type", trajectory.task_type or "")].append(trajectory)
    chosen = []
    for task in sorted(by_task):
        items = list(by_task[task])
        rng.shuffle(items)
        classes: dict[str, list] = collections.defaultdict(list)
        for trajectory in items:
            classes[answer_class(trajectory)].append(trajectory)
        if balance_answers and len(classes) > 1 and "" not in classes:
            size = min(len(v) for v in classes.values())
            pools = [classes[k][:size] for k in sorted(classes)]
            items = [t for group in zip(*pools) for t in group]
        elif balance_answers and len(classes) == 1 and "" not in classes and _is_choice_task(items[0]):
            items = []  # one answer class only: keeping it would teach a constant answer
        limit = per_task.get(task) if isinstance(per_task, dict) else per_task
        chosen += items[:limit] if limit is not None else items
    return chosen


def _is_choice_task(trajectory: Any) -> bool:
    return trajectory.task_type in ("yes_no", "multiple_choice")


# ----------------------------------------------------------------------------------------- scheduling
def schedule(records: Sequence[Any], attempted: set[str], wanted: dict[str, int], seed: int = 0) -> list[Any]:
    """The next records to attempt: per task ``wanted[task]`` not yet attempted, alternating answer classes."""
    rng = random.Random(seed)
    pools: dict[str, dict[str, list]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for record in records:
        if record.id in attempted or wanted.get(record.qa_type, 0) <= 0:
            continue
        label = record.answer.strip().lower() if record.task_type in ("yes_no", "multiple_choice") else ""
        pools[record.qa_type][label].append(record)
    chosen = []
    for task in sorted(pools):
        groups = [pools[task][label] for label in sorted(pools[task])]
        for group in groups:
            rng.shuffle(group)
        picked = 0
        for position in range(max(len(g) for g in groups)):
            for group in groups:
                if position < len(group) and picked < wanted[task]:
                    chosen.append(group[position])
                    picked += 1
    rng.shuffle(chosen)
    return chosen


# ----------------------------------------------------------------------------------------- collection
def _relocate(trajectory: Any, prefix: str) -> Any:
    """Image paths of an attempt (relative to ``attempts/``) made relative to the teacher's folder."""
    trajectory.image_paths = [p if os.path.isabs(p) else f"{prefix}/{p}" for p in trajectory.image_paths]
    for turn in trajectory.turns:
        for call in turn.calls:
            call.image_paths = [p if os.path.isabs(p) else f"{prefix}/{p}" for p in call.image_paths]
    return trajectory


def read_kept(directory: str | os.PathLike) -> list[Any]:
    """A teacher's kept traces (``<dir>/trajectories.jsonl``), image paths made absolute."""
    from spacetools.agent.trajectory import read_trajectories

    directory = Path(directory).resolve()
    trajectories = read_trajectories(directory / "trajectories.jsonl")
    for trajectory in trajectories:
        trajectory.image_paths = [p if os.path.isabs(p) else str(directory / p) for p in trajectory.image_paths]
        for turn in trajectory.turns:
            for call in turn.calls:
                call.image_paths = [p if os.path.isabs(p) else str(directory / p) for p in call.image_paths]
    return trajectories


def _task_of(task: Any) -> str:
    return task.metadata.get("qa_type") or task.task_type or ""


FINGERPRINT = "fingerprint.json"


def _start_or_resume(out_dir: Path, fingerprint: dict | None) -> None:
    """Resume only attempts made under the same fingerprint; stale ones are moved aside (never deleted)."""
    attempts = out_dir / ATTEMPTS
    stored = attempts / FINGERPRINT
    if fingerprint is None:
        return
    if attempts.is_dir() and any(attempts.iterdir()):
        previous = json.loads(stored.read_text()) if stored.exists() else None
        if previous == fingerprint:
            return
        changed = fingerprint_changes(previous, fingerprint)
        aside = stale_path(out_dir, f"{ATTEMPTS}.stale")
        logger.warning("attempts in %s were made under another setup (%s differ): moved to %s, starting afresh",
                       attempts, ", ".join(changed) if previous else "no fingerprint", aside)
        os.replace(attempts, aside)
    attempts.mkdir(parents=True, exist_ok=True)
    write_json_atomic(stored, fingerprint)


def shares(tasks: Sequence[str], target: int, given_up: Sequence[str] = (),
           filled: dict[str, int] | None = None) -> dict[str, int]:
    """Each task's share of ``target`` kept traces: equal over the tasks not given up (those get 0). ``filled``
    holds tasks whose share is fixed at what they kept (their attempts spent): the rest of the target is split
    over the others.

    >>> shares(["a", "b", "c"], 250)
    {'a': 84, 'b': 84, 'c': 84}
    >>> shares(["a", "b", "c"], 250, given_up=["c"])
    {'a': 125, 'b': 125, 'c': 0}
    >>> shares(["a", "b", "c"], 250, given_up=["c"], filled={"b": 10})
    {'a': 240, 'b': 10, 'c': 0}
    """
    if target <= 0:
        return {}
    alive = [task for task in tasks if task not in set(given_up)] or list(tasks)
    fixed = {task: count for task, count in (filled or {}).items() if task in alive}
    open_ = [task for task in alive if task not in fixed]
    if not open_:  # every task spent its attempts: each keeps what it has
        return {task: fixed.get(task, 0) for task in tasks}
    rest = max(target - sum(fixed.values()), 0)
    return {task: fixed[task] if task in fixed else math.ceil(rest / len(open_)) if task in open_ else 0
            for task in tasks}


def settle_shares(tasks: Sequence[str], target: int, given_up: Sequence[str], kept: dict[str, int],
                  tried: dict[str, int], factor: float, reassign: bool = True) -> dict[str, int]:
    """The shares of :func:`shares`, where (with ``reassign``) a task whose attempts reached its budget (``factor``
    times its share) short of its share keeps what it has, and the rest of its share goes to the others; repeated
    until no task's share changes (a grown share grows its budget, so a task on its way is not cut short).

    >>> settle_shares("abc", 90, [], kept={"a": 2, "b": 30, "c": 5}, tried={"a": 120, "b": 60, "c": 30}, factor=4)
    {'a': 2, 'b': 44, 'c': 44}
    >>> settle_shares("abc", 90, [], kept={"a": 2}, tried={"a": 120}, factor=4, reassign=False)
    {'a': 30, 'b': 30, 'c': 30}
    """
    filled: dict[str, int] = {}
    share = shares(tasks, target, given_up)
    while reassign:
        spent = {task: kept.get(task, 0) for task in tasks if task not in filled and share[task]
                 and kept.get(task, 0) < share[task] and tried.get(task, 0) >= math.ceil(share[task] * factor)}
        if not spent:
            break
        filled.update(spent)
        share = shares(tasks, target, given_up, filled)
    return share


def unsolved(attempts: Sequence[Any], correct: Sequence[Any], after: int, tasks: Sequence[str]) -> list[str]:
    """The ``tasks`` with fewer than one ``correct`` attempt (one the collection keeps) in every ``after``, once they
    have had ``after`` attempts, sorted; none when ``after`` is 0 or when that would be every task (none solved yet:
    all go on).

    >>> from types import SimpleNamespace as T
    >>> tries = [T(metadata={"qa_type": task}) for task in "a" * 70 + "b" * 70]
    >>> unsolved(tries, tries[:3] + tries[70:72], 32, "ab"), unsolved(tries, [], 32, "ab"), unsolved(tries, [], 0, "ab")
    (['b'], [], [])
    """
    if after <= 0:
        return []
    tried = collections.Counter(t.metadata.get("qa_type", "") for t in attempts)
    solved = collections.Counter(t.metadata.get("qa_type", "") for t in correct)
    given_up = sorted(task for task in tasks if tried[task] >= after and solved[task] * after < tried[task])
    return given_up if len(given_up) < len(tasks) else []


def collect(engine_factory: Callable[[Any], Any], tasks_for: Callable[[Sequence[Any]], list[Any]],
            records: Sequence[Any], out_dir: str | os.PathLike, config: Any, target: int,
            success: Callable[[Any], bool] | None = None, teacher: str = "universal",
            max_rounds: int = 6, progress: bool = True, fingerprint: dict | None = None,
            details: dict | None = None) -> dict:
    """Attempt records until every task has its share of kept traces (or the attempt budget is spent).

    ``engine_factory(writer)`` builds a :class:`~spacetools.agent.RolloutEngine` writing attempts to ``writer``;
    ``tasks_for(records)`` turns records into rollout tasks. Returns the collection's statistics (also written
    to ``<out>/collection.json``). ``fingerprint`` (:func:`run_fingerprint`: teacher, system prompt, records,
    checkpoint) guards the resume: attempts made under another one are moved aside and collection starts afresh.
    ``details`` (e.g. the teacher's decoding) are written into the statistics as they are.
    """
    from spacetools.agent.trajectory import TrajectoryWriter, read_trajectories, write_trajectories

    out_dir = Path(out_dir)
    _start_or_resume(out_dir, fingerprint)
    writer = TrajectoryWriter(out_dir / ATTEMPTS)
    task_names = sorted({record.qa_type for record in records})
    give_up = int(getattr(config, "give_up_after_attempts", 0) or 0)
    reassign = bool(getattr(config, "reassign_unfilled_shares", False))

    def standing(attempts):
        """The correct attempts (de-duplicated), kept traces and attempts per task, the tasks given up (see
        :func:`unsolved`: kept traces count, as a correct "yes" the balance drops is no use) and the shares."""
        good = dedupe([t for t in attempts if keep(t, config, success)])
        kept = balance(good, None, config.balance_answers)
        kept_per_task = collections.Counter(t.metadata.get("qa_type", "") for t in kept)
        tried = collections.Counter(t.metadata.get("qa_type", "") for t in attempts)
        given_up = unsolved(attempts, kept, give_up, task_names)
        share = settle_shares(task_names, target, given_up, kept_per_task, tried, config.max_attempts_factor, reassign)
        return good, kept_per_task, tried, given_up, share

    started = time.perf_counter()
    cpu_started = time.process_time()
    new_attempts = 0
    for round_index in range(max_rounds):
        _, kept_per_task, tried, given_up, share = standing(read_trajectories(out_dir / ATTEMPTS))
        budget = {task: int(math.ceil(share[task] * config.max_attempts_factor)) for task in share}
        wanted = {}
        for task in task_names:
            deficit = share[task] - kept_per_task[task]
            if deficit <= 0 or tried[task] >= budget[task]:
                continue
            rate = (kept_per_task[task] + 3) / (tried[task] + 4)  # optimistic prior: a first round of ~1.3x
            wanted[task] = min(budget[task] - tried[task], max(4, math.ceil(deficit / max(rate, 0.1) * 1.2)))
        if not wanted:
            break
        chunk = schedule(records, writer.done_ids, wanted, seed=config.teacher_seed + round_index)
        if not chunk:
            break
        logger.info("%s round %d: %d attempts (%s)", teacher, round_index + 1, len(chunk),
                    ", ".join(f"{k} {v}" for k, v in sorted(wanted.items())))
        engine = engine_factory(writer)
        batch = max(1, int(config.workers))
        iterator = range(0, len(chunk), batch)
        if progress:
            from tqdm import tqdm

            iterator = tqdm(iterator, desc=f"{teacher} round {round_index + 1}", unit="batch", leave=False)
        for start in iterator:
            engine.run(tasks_for(chunk[start:start + batch]))
            new_attempts += min(batch, len(chunk) - start)
    wall = time.perf_counter() - started
    attempts = read_trajectories(out_dir / ATTEMPTS)
    good, _, _, given_up, share = standing(attempts)
    # a given-up task keeps the few correct traces it has (under one in ``give_up`` attempts)
    limits = {task: count for task, count in share.items() if task not in given_up}
    kept = balance(good, limits, config.balance_answers, seed=config.teacher_seed)
    write_trajectories([_relocate(t, ATTEMPTS) for t in kept], out_dir)
    stats = summarise(attempts, kept, success=success, config=config)
    if given_up:
        logger.info("%s: gave up %s (under one kept trace in %d attempts); their share went to the others",
                    teacher, ", ".join(given_up), give_up)
    stats.update({"teacher": teacher, "target": target, "new_attempts": new_attempts, "wall_s": round(wall, 2),
                  "share": dict(share), "given_up": list(given_up),
                  "driver_cpu_s": round(time.process_time() - cpu_started, 2),
                  "attempts_per_s": round(new_attempts / wall, 2) if wall > 0 and new_attempts else None,
                  **(details or {})})
    write_json_atomic(out_dir / "collection.json", stats)
    return stats


def summarise(attempts: Sequence[Any], kept: Sequence[Any], success: Callable[[Any], bool] | None = None,
              config: Any = None) -> dict:
    """Attempts, correct attempts (those :func:`keep` accepts, before de-duplication and balance), success rate and
    kept traces per task; ``recovered``: correct attempts with a failed call."""
    per_task: dict[str, dict] = {}
    for trajectory in attempts:
        task = trajectory.metadata.get("qa_type", trajectory.task_type or "")
        entry = per_task.setdefault(task, {"attempts": 0, "correct": 0, "kept": 0, "errors": 0, "recovered": 0})
        entry["attempts"] += 1
        correct = keep(trajectory, config, success) if config is not None else bool(trajectory.reward)
        entry["correct"] += int(correct)
        if trajectory.num_tool_errors:
            entry["errors"] += 1
            entry["recovered"] += int(correct)
    for trajectory in kept:
        per_task.setdefault(trajectory.metadata.get("qa_type", ""), {"attempts": 0, "correct": 0, "kept": 0,
                                                                      "errors": 0, "recovered": 0})["kept"] += 1
    for entry in per_task.values():
        entry["success_rate"] = round(entry["correct"] / entry["attempts"], 4) if entry["attempts"] else None
    total = sum(e["attempts"] for e in per_task.values())
    return {"attempts": total, "correct": sum(e["correct"] for e in per_task.values()), "kept": len(kept),
            "success_rate": round(sum(e["correct"] for e in per_task.values()) / total, 4) if total else None,
            "per_task": dict(sorted(per_task.items()))}


# ----------------------------------------------------------------------------------------- mixing
def mix(sources: dict[str, Sequence[Any]], ratio: Sequence[int], irl_target: int, universal_target: int,
        seed: int = 0, min_universal_fraction: float = 0.5) -> tuple[list[tuple[str, Any]], dict]:
    """Mix kept traces IRL teacher : universal (with mock robot) at ``ratio``; returns (teacher, trace) pairs.

    The universal share takes every mock-robot trace first, then spatial traces round-robin over tasks. When
    one side has too few traces, the other is cut to keep the ratio, unless that would leave the universal
    share under ``min_universal_fraction`` of what it could have: then (a phase-1 checkpoint that answered
    few questions, or none) the universal traces are all used and the ratio is not kept. The returned info
    (the data card's ``mix``) says which happened, what was wanted and what each side fell short by.

    >>> from types import SimpleNamespace as T
    >>> traces = lambda n, p: [T(metadata={"qa_type": "t"}, id=f"{p}{k}") for k in range(n)]
    >>> _, info = mix({"irl_teacher": traces(2, "i"), "universal": traces(30, "u")}, [1, 3], 10, 30)
    >>> info["ratio_achieved"], info["ratio_kept"], info["shortfall"]
    ('2:30', False, {'irl_teacher': 8, 'universal': 0})
    >>> mix({"irl_teacher": traces(8, "i"), "universal": traces(30, "u")}, [1, 3], 10, 30)[1]["ratio_achieved"]
    '8:24'
    """
    rng = random.Random(seed)
    irl = list(sources.get("irl_teacher", []))
    universal = list(sources.get("universal", []))
    robot = list(sources.get("mock_robot", []))
    r_irl, r_univ = int(ratio[0]), int(ratio[1])
    available_univ = len(universal) + len(robot)
    usable_univ = min(available_univ, universal_target)
    requested = f"{r_irl}:{r_univ}"
    shortfall = {"irl_teacher": max(0, irl_target - len(irl)) if r_irl else 0,
                 "universal": max(0, universal_target - available_univ)}
    notes = []
    if irl and r_irl > 0:
        n_irl = min(len(irl), irl_target, available_univ * r_irl // r_univ if r_univ else len(irl))
        n_univ = min(available_univ, n_irl * r_univ // r_irl)
        n_irl = min(n_irl, n_univ * r_irl // r_univ) if r_univ else n_irl
        ratio_kept = n_univ >= math.ceil(min_universal_fraction * usable_univ)
        if not ratio_kept:
            notes.append(f"keeping {requested} would leave {n_univ} of {usable_univ} universal traces, so all "
                         f"{usable_univ} are used and the ratio is not kept")
            n_irl, n_univ = min(len(irl), irl_target), usable_univ
        elif n_irl < min(len(irl), irl_target):
            notes.append(f"IRL-teacher traces cut to {n_irl} to keep {requested}")
        elif n_univ < usable_univ:
            notes.append(f"universal traces cut to {n_univ} to keep {requested}")
    else:
        n_irl, n_univ = 0, usable_univ
        ratio_kept = r_irl == 0
        if r_irl:
            notes.append("no IRL-teacher traces: universal only")
    if shortfall["irl_teacher"]:
        notes.insert(0, f"IRL teacher short by {shortfall['irl_teacher']}: {len(irl)} kept traces of "
                        f"{irl_target} wanted")
    if shortfall["universal"]:
        notes.insert(0, f"universal teacher short by {shortfall['universal']}: {available_univ} kept traces "
                        f"(mock robot included) of {universal_target} wanted")
    rng.shuffle(irl)
    chosen = [("irl_teacher", t) for t in _round_robin(irl, n_irl, rng)]
    robot_part = robot[: n_univ]
    chosen += [("mock_robot", t) for t in robot_part]
    chosen += [("universal", t) for t in _round_robin(universal, n_univ - len(robot_part), rng)]
    rng.shuffle(chosen)
    info = {"ratio_requested": [r_irl, r_univ], "irl_teacher": n_irl, "universal": n_univ - len(robot_part),
            "mock_robot": len(robot_part), "ratio_achieved": f"{n_irl}:{n_univ}", "ratio_kept": ratio_kept,
            "wanted": {"irl_teacher": irl_target, "universal": universal_target},
            "available": {"irl_teacher": len(irl), "universal": len(universal), "mock_robot": len(robot)},
            "shortfall": shortfall, "note": "; ".join(notes)}
    return chosen, info


def _round_robin(items: Sequence[Any], n: int, rng: random.Random) -> list[Any]:
    by_task: dict[str, list] = collections.defaultdict(list)
    for item in items:
        by_task[item.metadata.get("qa_type", "")].append(item)
    for group in by_task.values():
        rng.shuffle(group)
    out: list = []
    queues = [collections.deque(by_task[k]) for k in sorted(by_task)]
    while len(out) < n and any(queues):
        for queue in queues:
            if queue and len(out) < n:
                out.append(queue.popleft())
    return out


# ----------------------------------------------------------------------------------------- exports
def to_trl(trajectory: Any, teacher: str, tool_images: bool = True) -> dict:
    """One TRL conversational row (see the module docstring for the fields)."""
    images: list[str] = []
    messages: list[dict] = []

    def message(role: str, parts: list[dict], name: str | None = None, call_id: str | None = None) -> dict:
        return {"role": role, "content": parts, "name": name, "tool_call_id": call_id}

    if trajectory.system_prompt:
        messages.append(message("system", [{"type": "text", "text": trajectory.system_prompt}]))
    parts = []
    for path in trajectory.image_paths:
        parts.append({"type": "image", "text": None})
        images.append(path)
    parts.append({"type": "text", "text": trajectory.question})
    messages.append(message("user", parts))
    for turn in trajectory.turns:
        messages.append(message("assistant", [{"type": "text", "text": turn.text}]))
        for call in turn.calls:
            parts = [{"type": "text", "text": call.output_text}]
            if tool_images:
                for path in call.image_paths:
                    parts.append({"type": "image", "text": None})
                    images.append(path)
            messages.append(message("tool", parts, call.name, call.id))
        if turn.feedback:
            messages.append(message("user", [{"type": "text", "text": turn.feedback}]))
    return {"id": trajectory.id, "teacher": teacher, "qa_type": trajectory.metadata.get("qa_type", ""),
            "task_type": trajectory.task_type or "", "reward": trajectory.reward, "num_turns": len(trajectory.turns),
            "messages": messages, "images": images}


def to_sharegpt(row: dict) -> dict:
    """A TRL row as LLaMA-Factory ShareGPT: human / gpt / observation turns, ``<image>`` tags, ``system``."""
    conversations: list[dict] = []
    system = ""
    pending: list[str] = []

    def text_of(message: dict) -> str:
        return "".join("<image>" if part["type"] == "image" else (part.get("text") or "")
                       for part in message["content"])

    def flush() -> None:
        if pending:
            conversations.append({"from": "observation", "value": "\n".join(pending)})
            pending.clear()

    for message in row["messages"]:
        role = message["role"]
        if role == "system":
            system = text_of(message)
        elif role == "tool":
            pending.append(f"<tool_response>\n{text_of(message)}\n</tool_response>")
        elif role == "user":
            flush()
            if conversations and conversations[-1]["from"] in ("human", "observation"):
                conversations[-1]["value"] += "\n" + text_of(message)
            else:
                conversations.append({"from": "human", "value": text_of(message)})
        else:
            flush()
            conversations.append({"from": "gpt", "value": text_of(message)})
    flush()
    return {"conversations": conversations, "system": system, "images": list(row["images"]), "id": row["id"],
            "teacher": row["teacher"]}


SHAREGPT_INFO = {
    "spacetools_teaching": {
        "file_name": "sharegpt.json", "formatting": "sharegpt",
        "columns": {"messages": "conversations", "system": "system", "images": "images"},
        "tags": {"role_tag": "from", "content_tag": "value", "user_tag": "human", "assistant_tag": "gpt",
                 "observation_tag": "observation", "function_tag": "function_call", "system_tag": "system"},
    }
}


def _tool_histogram(rows: Sequence[dict]) -> dict[str, int]:
    counts: collections.Counter = collections.Counter()
    for row in rows:
        for message in row["messages"]:
            if message["role"] == "tool":
                counts[message["name"] or "(unparsed)"] += 1
    return dict(counts.most_common())


def export_teaching_set(chosen: Sequence[tuple[str, Any]], out_dir: str | os.PathLike, mix_info: dict,
                        teacher_stats: dict[str, dict], tool_images: bool = True) -> dict:
    """Write ``trl.jsonl``, ``sharegpt.json``, ``dataset_info.json`` and the data card; returns the card."""
    out_dir = Path(out_dir)
    rows = [to_trl(trajectory, teacher, tool_images) for teacher, trajectory in chosen]
    write_text_atomic(out_dir / "trl.jsonl", "".join(json.dumps(row, ensure_ascii=False) + "\n" for row in rows))
    write_text_atomic(out_dir / "sharegpt.json", json.dumps([to_sharegpt(r) for r in rows], ensure_ascii=False,
                                                            indent=1))
    write_json_atomic(out_dir / "dataset_info.json", SHAREGPT_INFO)
    per_task: dict[str, dict] = collections.defaultdict(lambda: collections.Counter())
    answers: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for (teacher, trajectory), row in zip(chosen, rows):
        per_task[row["qa_type"] or "robot"][teacher] += 1
        label = answer_class(trajectory)
        if label:
            answers[row["qa_type"]][label] += 1
    turns = collections.Counter(row["num_turns"] for row in rows)
    with_errors = sum(any(m["role"] == "tool" and (m["content"][0].get("text") or "").startswith("Error")
                          for m in row["messages"]) for row in rows)
    card = {
        "conversations": len(rows), "mix": mix_info,
        "per_task": {task: dict(counts) for task, counts in sorted(per_task.items())},
        "answer_balance": {task: dict(counts) for task, counts in sorted(answers.items())},
        "teachers": {name: {"attempts": s.get("attempts"), "correct": s.get("correct"), "kept": s.get("kept"),
                            "success_rate": s.get("success_rate"),
                            "per_task_success": {t: e.get("success_rate") for t, e in s.get("per_task", {}).items()}}
                     for name, s in teacher_stats.items()},
        "tool_usage": _tool_histogram(rows),
        "turns_per_trace": {str(k): v for k, v in sorted(turns.items())},
        "mean_turns": round(sum(k * v for k, v in turns.items()) / len(rows), 3) if rows else None,
        "traces_with_tool_errors": with_errors,
        "images": sum(len(row["images"]) for row in rows),
    }
    write_json_atomic(out_dir / "data_card.json", card)
    write_text_atomic(out_dir / "data_card.md", render_card(card))
    plot_card(card, out_dir / "data_card.png")
    return card


def plot_card(card: dict, path: str | os.PathLike) -> Path:
    """The data card as one figure: traces per task by teacher, tool calls per tool, turns per trace."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spacetools.io import atomic_path

    tasks = list(card["per_task"])
    tools = list(card["tool_usage"])
    figure, axes = plt.subplots(1, 3, figsize=(15, max(3.2, 0.32 * max(len(tasks), len(tools), 6) + 1.4)),
                                gridspec_kw={"width_ratios": [1.3, 1.2, 0.8]})
    left = [0] * len(tasks)
    colours = {"irl_teacher": "tab:orange", "universal": "tab:blue", "mock_robot": "tab:green"}
    for teacher in TEACHERS:
        counts = [card["per_task"][task].get(teacher, 0) for task in tasks]
        if any(counts):
            axes[0].barh(tasks, counts, left=left, color=colours[teacher], label=teacher)
            left = [a + b for a, b in zip(left, counts)]
    axes[0].invert_yaxis()
    axes[0].set_xlabel("kept traces")
    axes[0].set_title(f"Traces per task ({card['conversations']} total, mix {card['mix']['ratio_achieved']})",
                      fontsize=9)
    if any(left):
        axes[0].legend(fontsize=7, loc="lower right")
    axes[1].barh(tools, [card["tool_usage"][t] for t in tools], color="tab:purple")
    axes[1].invert_yaxis()
    axes[1].set_xlabel("calls in the teaching set")
    axes[1].set_title("Tool usage", fontsize=9)
    turns = sorted(card["turns_per_trace"], key=int)
    axes[2].bar([int(t) for t in turns], [card["turns_per_trace"][t] for t in turns], color="tab:gray")
    axes[2].set_xlabel("assistant turns")
    axes[2].set_ylabel("traces")
    axes[2].set_title(f"Turns per trace (mean {card['mean_turns']})", fontsize=9)
    for axis in axes:
        axis.tick_params(labelsize=7)
        if not axis.has_data():
            axis.text(0.5, 0.5, "no traces", ha="center", va="center", color="gray", transform=axis.transAxes)
    note = card["mix"].get("note")
    if note:
        figure.text(0.01, 0.01, note, fontsize=7, color="firebrick")
    figure.tight_layout(rect=(0, 0.05 if note else 0, 1, 1))
    with atomic_path(Path(path)) as temporary:
        figure.savefig(temporary, dpi=120, format="png")
    plt.close(figure)
    return Path(path)


def _mix_lines(info: dict) -> list[str]:
    if "wanted" not in info:
        return []
    used = {"irl_teacher": info["irl_teacher"], "universal": info["universal"] + info["mock_robot"]}
    available = {"irl_teacher": info["available"]["irl_teacher"],
                 "universal": info["available"]["universal"] + info["available"]["mock_robot"]}
    lines = ["", "## Mix", "", "| teacher | wanted | kept traces | used | short by |", "|---|---|---|---|---|"]
    for name in ("irl_teacher", "universal"):
        lines.append(f"| {name} | {info['wanted'][name]} | {available[name]} | {used[name]} | "
                     f"{info['shortfall'][name]} |")
    return lines


def render_card(card: dict) -> str:
    """The data card as Markdown tables."""
    lines = ["# SpaceTools teaching set", "",
             f"{card['conversations']} conversations; mix IRL teacher : universal = {card['mix']['ratio_achieved']} "
             f"(requested {card['mix']['ratio_requested'][0]}:{card['mix']['ratio_requested'][1]}; "
             f"{card['mix']['mock_robot']} mock-robot traces in the universal share; ratio "
             f"{'kept' if card['mix'].get('ratio_kept', True) else 'NOT kept'}).",
             "", *([f"**Note:** {card['mix']['note']}.", ""] if card["mix"].get("note") else []),
             "![data card](data_card.png)", *_mix_lines(card["mix"]),
             "", "## Traces per task", "", "| task | " + " | ".join(TEACHERS) + " |",
             "|---|" + "---|" * len(TEACHERS)]
    for task, counts in card["per_task"].items():
        lines.append(f"| {task} | " + " | ".join(str(counts.get(t, 0)) for t in TEACHERS) + " |")
    lines += ["", "## Teacher success rate (correct attempts / attempts)", ""]
    tasks = sorted({t for s in card["teachers"].values() for t in s["per_task_success"]})
    names = list(card["teachers"])
    lines += ["| task | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for task in tasks:
        cells = []
        for name in names:
            value = card["teachers"][name]["per_task_success"].get(task)
            cells.append("–" if value is None else f"{100 * value:.1f}%")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    overall = [card["teachers"][n]["success_rate"] for n in names]
    lines.append("| **all** | " + " | ".join("–" if v is None else f"**{100 * v:.1f}%**" for v in overall) + " |")
    lines += ["", "## Tool usage (calls in the teaching set)", "", "| tool | calls |", "|---|---|"]
    lines += [f"| {name} | {count} |" for name, count in card["tool_usage"].items()]
    lines += ["", "## Turns per trace", "", "| turns | traces |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in card["turns_per_trace"].items()]
    lines += ["", f"Mean turns {card['mean_turns']}; traces with a tool error (and its recovery): "
              f"{card['traces_with_tool_errors']}; images {card['images']}.", ""]
    return "\n".join(lines)
