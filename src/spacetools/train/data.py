"""Training data of every variant, from the agreed files: records, teacher trajectories, the teaching set.

* SFT conversations: the teaching set (``traces/teaching_set/trl.jsonl``, TRL conversational rows), kept teacher
  trajectories (``Trajectory.to_messages``), or direct-answer QA pairs (tool-free SFT). Images are paths, opened
  when a batch is built.
* RL prompts: :class:`PromptSet` of :class:`~spacetools.agent.RolloutTask` built lazily from records, or Tool
  NIRL per-turn examples (a trace's history up to turn ``i``; the teacher's turn ``i`` is the reference).
"""

from __future__ import annotations

import copy
import json
import logging
import os
import random
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "PromptSet", "compose_records", "direct_answer_conversations", "load_records", "nirl_prompts",
    "read_teaching_set", "record_prompts", "trajectory_conversations",
]

logger = logging.getLogger(__name__)


def load_records(path: str | os.PathLike, qa_types: Sequence[str] = (), limit: int = 0, seed: int = 0) -> list:
    """Records of a split, kept to ``qa_types`` (empty: all), shuffled by ``seed`` and capped at ``limit``."""
    from spacetools.benchmarks import read_records

    records = read_records(path)
    if qa_types:
        wanted = set(qa_types)
        unknown = wanted - {r.qa_type for r in records} - {r.task_type for r in records}
        if unknown:
            logger.warning("no records of qa_type %s in %s", sorted(unknown), path)
        records = [r for r in records if r.qa_type in wanted or r.task_type in wanted]
    random.Random(seed).shuffle(records)
    return records[:limit] if limit > 0 else records


def compose_records(path: str | os.PathLike, counts: dict[str, int], seed: int = 0, balance_yes_no: bool = True
                    ) -> tuple[list, dict[str, dict[str, int]]]:
    """A training mix: ``counts[qa_type]`` records of each qa_type (Table 14), shuffled together by ``seed``.

    Yes/no types take equal yes and no answers (the paper balances its configuration and compatibility data);
    a type with fewer records than asked gives what it has. Returns the records and a report
    ``{"requested": {...}, "qa_types": {...}}`` (``qa_types``: what was drawn, zero counts kept).
    """
    from spacetools.benchmarks import read_records

    by_type: dict[str, list] = {}
    for record in read_records(path):
        by_type.setdefault(record.qa_type, []).append(record)
    rng = random.Random(seed)
    chosen, drawn = [], {}
    for qa_type, count in counts.items():
        pool = sorted(by_type.get(qa_type, []), key=lambda r: r.id)
        rng.shuffle(pool)
        count = max(0, int(count))
        if balance_yes_no and pool and all(r.task_type == "yes_no" for r in pool):
            answers = {}
            for record in pool:
                answers.setdefault(str(record.answer).strip().lower(), []).append(record)
            per_answer = min(count // max(len(answers), 1), *(len(v) for v in answers.values()))
            picked = [r for group in answers.values() for r in group[:per_answer]]
        else:
            picked = pool[:count]
        if len(picked) < count:
            logger.warning("%s: %d of the %d %s records asked for", path, len(picked), count, qa_type)
        chosen += picked
        drawn[qa_type] = len(picked)
    rng.shuffle(chosen)
    return chosen, {"requested": {k: int(v) for k, v in counts.items()}, "qa_types": drawn}


def _records_root(path: str | os.PathLike) -> str:
    return str(Path(path).parent)


# ----------------------------------------------------------------------------------------------- SFT data

def _resolve(item: Any, root: Path) -> Any:
    if isinstance(item, str) and not item.startswith("data:") and not os.path.isabs(item):
        return str(root / item)
    return item


def normalise_conversation(messages: Sequence[dict], images: Sequence[Any] = (), root: str | os.PathLike = ".") -> list:
    """TRL conversational messages -> our chat format: list contents, images inline (paths under ``root``).

    String contents become text items; ``{"type": "image"}`` placeholders (in user or tool turns) take the row's
    ``images`` in order, and a first user turn given as a string gets the images in front when it has no
    placeholder; assistant ``tool_calls`` stay as they are (the chat template renders them).

    >>> normalise_conversation([{"role": "user", "content": "q"}, {"role": "assistant", "content": "a"}], ["x.png"], "/d")
    [{'role': 'user', 'content': [{'type': 'image', 'image': '/d/x.png'}, {'type': 'text', 'text': 'q'}]}, {'role': 'assistant', 'content': 'a'}]
    """
    root = Path(root)
    pending = [_resolve(image, root) for image in images]
    placeholders = sum(1 for m in messages if isinstance(m.get("content"), list)
                       for item in m["content"] if item.get("type") == "image" and not item.get("image"))
    out = []
    for message in messages:
        message = dict(message)
        content = message.get("content")
        role = message.get("role")
        if role == "assistant":
            if isinstance(content, list):
                message["content"] = "".join(item.get("text", "") for item in content)
            elif content is None:
                message["content"] = ""
            out.append(message)
            continue
        if isinstance(content, str):
            items = [{"type": "text", "text": content}]
            if role == "user" and not placeholders and pending:
                items = [{"type": "image", "image": image} for image in pending] + items
                pending = []
            message["content"] = items if role != "system" else content
        elif isinstance(content, list):
            items = []
            for item in content:
                item = dict(item)
                if item.get("type") == "image":
                    if not item.get("image"):
                        if not pending:
                            raise ValueError("more image placeholders than images in a teaching row")
                        item["image"] = pending.pop(0)
                    else:
                        item["image"] = _resolve(item["image"], root)
                items.append(item)
            message["content"] = items
        out.append(message)
    return out


def read_teaching_set(path: str | os.PathLike, limit: int = 0) -> list[list[dict]]:
    """Conversations of a TRL-format JSONL file (``messages`` + ``images``); bad lines are skipped with a warning."""
    path = Path(path)
    conversations = []
    with open(path, encoding="utf-8") as handle:
        for number, line in enumerate(handle, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                conversations.append(normalise_conversation(row["messages"], row.get("images") or [], path.parent))
            except (json.JSONDecodeError, KeyError, ValueError) as error:
                logger.warning("%s:%d skipped: %s", path, number, error)
            if limit and len(conversations) >= limit:
                break
    return conversations


def trajectory_conversations(path: str | os.PathLike, limit: int = 0, min_reward: float | None = None) -> list:
    """Chat conversations of kept teacher trajectories (images as paths under the trajectories' folder)."""
    from spacetools.agent import read_trajectories

    path = Path(path)
    root = path if path.is_dir() else path.parent
    conversations = []
    for trajectory in read_trajectories(path):
        if min_reward is not None and (trajectory.reward or 0.0) < min_reward:
            continue
        if not trajectory.turns:
            continue
        conversations.append(trajectory.to_messages(root=root))
        if limit and len(conversations) >= limit:
            break
    return conversations


def direct_answer_conversations(records: Sequence[Any], root: str, mode: str = "direct") -> list[list[dict]]:
    """Tool-free SFT conversations: the same QA pairs answered directly (``<answer>…</answer>``)."""
    from spacetools.agent.prompts import build_system_prompt

    system = build_system_prompt(mode)
    conversations = []
    for record in records:
        images = [{"type": "image", "image": _resolve(str(image), Path(root))} for image in record.images]
        conversations.append([
            {"role": "system", "content": system},
            {"role": "user", "content": images + [{"type": "text", "text": record.question}]},
            {"role": "assistant", "content": f"<answer>{record.answer}</answer>"},
        ])
    return conversations


# ----------------------------------------------------------------------------------------------- RL prompts

class PromptSet:
    """Indexable RL prompts: ``task(i)`` builds the :class:`RolloutTask` of prompt ``i`` (images opened then)."""

    def __init__(self, size: int, build: Callable[[int], Any], name: str = "prompts"):
        self._size, self._build, self.name = size, build, name

    def __len__(self) -> int:
        return self._size

    def task(self, index: int) -> Any:
        return self._build(index % self._size)


def record_prompts(records: Sequence[Any], system_prompt: str | None, root: str, name: str = "records") -> PromptSet:
    """Prompts from records: the question with its images, scored by the record's task reward."""
    from spacetools.agent import RolloutTask

    records = list(records)
    return PromptSet(len(records), lambda i: RolloutTask.from_record(records[i], system_prompt, root), name)


def nirl_prompts(trajectories_path: str | os.PathLike, limit: int = 0, min_reward: float | None = None) -> PromptSet:
    """Tool NIRL: each teacher trace of ``T`` turns becomes ``T`` single-turn prompts.

    Prompt ``i`` holds the trace's history before turn ``i`` (teacher turns and real tool outputs as context);
    its ``metadata["reference_calls"]`` are the teacher's calls at turn ``i`` (empty for the answer turn).
    """
    from PIL import Image

    from spacetools.agent import RolloutTask, read_trajectories

    path = Path(trajectories_path)
    root = path if path.is_dir() else path.parent
    examples = []
    for trajectory in read_trajectories(path):
        if min_reward is not None and (trajectory.reward or 0.0) < min_reward:
            continue
        messages = trajectory.to_messages(root=root)
        assistant_positions = [k for k, m in enumerate(messages) if m["role"] == "assistant"]
        for turn, position in zip(trajectory.turns, assistant_positions):
            reference = [{"name": c.name, "arguments": c.arguments} for c in turn.calls]
            examples.append((trajectory, messages[:position], reference, turn.index))
        if limit and len(examples) >= limit:
            break
    if limit:
        examples = examples[:limit]

    def build(index: int):
        trajectory, history, reference, turn_index = examples[index]
        history = copy.deepcopy(history)
        for message in history:  # open image paths now (the policy and tools need pixels)
            if isinstance(message.get("content"), list):
                for item in message["content"]:
                    if item.get("type") == "image" and isinstance(item.get("image"), str):
                        with Image.open(item["image"]) as handle:
                            item["image"] = handle.convert("RGB")
        from spacetools.benchmarks.schema import decode_ground_truth

        truth = trajectory.ground_truth
        try:
            truth = decode_ground_truth(truth) if isinstance(truth, dict) else truth
        except Exception:  # noqa: BLE001 (already decoded)
            pass
        return RolloutTask(messages=history, id=f"{trajectory.id}-t{turn_index}", task_type=trajectory.task_type,
                           ground_truth=truth, metadata={"reference_calls": reference, "turn": turn_index})

    return PromptSet(len(examples), build, "nirl")
