"""The trace browser's index: every ``trajectories*.jsonl`` under the results roots, summarised line by line.

Only a small summary of each trajectory (task, model, reward, tools, sizes) stays in memory, with the byte
offset of its line; a trajectory is re-read from disk when opened. A file is re-indexed when its size or
modification time changes, and a torn or foreign line is skipped, so the browser follows runs that are still
writing. ``correct`` means reward >= ``correct_threshold`` (exact for the binary tasks).
"""

from __future__ import annotations

import dataclasses
import json
import os
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

__all__ = ["PRUNED_DIRS", "TraceIndex", "TraceSummary", "model_label"]

#: Folders never searched for trajectory files (image, mask and shard folders hold thousands of files).
PRUNED_DIRS = frozenset({"images", "masks", "shards", "depth", "checkpoint", "checkpoints", "__pycache__",
                         ".snakemake", "uploads"})


def model_label(policy: str | None) -> str:
    """A short model name: a checkpoint path keeps its last two parts.

    >>> model_label("results/train/sft/final"), model_label("scripted_teacher"), model_label(None)
    ('sft/final', 'scripted_teacher', 'unknown')
    """
    if not policy:
        return "unknown"
    parts = Path(policy).parts
    return "/".join(parts[-2:]) if len(parts) > 2 else policy


@dataclasses.dataclass
class TraceSummary:
    """What the browser lists and filters on, for one trajectory line."""

    key: str
    source: str
    offset: int
    id: str
    task_type: str
    model: str
    reward: float | None
    correct: bool | None
    tools: list[str]
    num_turns: int
    num_calls: int
    num_errors: int
    stop_reason: str
    question: str
    final_answer: str | None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _summarise(data: dict, source: str, offset: int, threshold: float) -> TraceSummary | None:
    if not isinstance(data, dict) or "id" not in data or not isinstance(data.get("turns"), list):
        return None
    calls = [call for turn in data["turns"] if isinstance(turn, dict) for call in turn.get("calls") or []
             if isinstance(call, dict)]
    tools = sorted({str(call.get("name") or "").split(".")[0] for call in calls if call.get("name")})
    reward = data.get("reward")
    reward = float(reward) if isinstance(reward, (int, float)) else None
    return TraceSummary(
        key=f"{source}#{offset}", source=source, offset=offset, id=str(data["id"]),
        task_type=str(data.get("task_type") or "none"), model=model_label(data.get("policy")), reward=reward,
        correct=None if reward is None else reward >= threshold, tools=tools, num_turns=len(data["turns"]),
        num_calls=len(calls), num_errors=sum(bool(call.get("error")) for call in calls),
        stop_reason=str(data.get("stop_reason") or ""), question=str(data.get("question") or "")[:300],
        final_answer=None if data.get("final_answer") is None else str(data["final_answer"])[:200])


def find_trajectory_files(root: str | os.PathLike) -> Iterator[Path]:
    """``trajectories*.jsonl`` files under ``root``, skipping image and data folders (sorted per folder)."""
    for folder, subfolders, files in os.walk(root):
        subfolders[:] = sorted(d for d in subfolders if d not in PRUNED_DIRS and not d.startswith("."))
        for name in sorted(files):
            if name.startswith("trajectories") and name.endswith(".jsonl"):
                yield Path(folder) / name


class TraceIndex:
    """Summaries of every trajectory under ``roots`` (each a directory), refreshed on demand."""

    def __init__(self, roots: Iterable[str | os.PathLike], correct_threshold: float = 0.5):
        self.roots = [Path(root) for root in roots]
        self.correct_threshold = correct_threshold
        self._files: dict[str, tuple[tuple[int, float], list[TraceSummary]]] = {}
        self._paths: dict[str, Path] = {}
        self._lock = threading.Lock()

    def _source_name(self, path: Path, root: Path) -> str:
        """``<root name>/<path in root>`` (with the root's position when two roots share a name)."""
        clash = sum(other.name == root.name for other in self.roots) > 1
        prefix = f"{self.roots.index(root)}:{root.name}" if clash else root.name
        return f"{prefix}/{path.relative_to(root).as_posix()}"

    def refresh(self) -> None:
        """Re-read the files that changed, drop those that are gone (a file under two roots counts once)."""
        with self._lock:
            seen: set[str] = set()
            resolved: set[Path] = set()
            for root in self.roots:
                if not root.is_dir():
                    continue
                for path in find_trajectory_files(root):
                    if path.resolve() in resolved:
                        continue
                    resolved.add(path.resolve())
                    source = self._source_name(path, root)
                    seen.add(source)
                    try:
                        stat = path.stat()
                    except OSError:
                        continue
                    stamp = (stat.st_size, stat.st_mtime)
                    cached = self._files.get(source)
                    if cached is None or cached[0] != stamp:
                        self._files[source] = (stamp, self._read(path, source))
                        self._paths[source] = path
            for source in set(self._files) - seen:
                self._files.pop(source, None)
                self._paths.pop(source, None)

    def _read(self, path: Path, source: str) -> list[TraceSummary]:
        summaries = []
        offset = 0
        with open(path, "rb") as handle:
            for line in handle:
                start, offset = offset, offset + len(line)
                if not line.endswith(b"\n") or not line.strip():
                    continue  # a line still being written, or blank
                try:
                    summary = _summarise(json.loads(line), source, start, self.correct_threshold)
                except (json.JSONDecodeError, UnicodeDecodeError, TypeError, ValueError):
                    continue
                if summary is not None:
                    summaries.append(summary)
        return summaries

    def summaries(self) -> list[TraceSummary]:
        with self._lock:
            return [s for source in sorted(self._files) for s in self._files[source][1]]

    def query(self, *, task: str | None = None, model: str | None = None, correct: str | None = None,
              tool: str | None = None, source: str | None = None, text: str | None = None, offset: int = 0,
              limit: int = 50, refresh: bool = True) -> dict:
        """One page of summaries matching every given filter, with the total and the values to filter by.

        ``correct`` is ``"yes"``, ``"no"`` or ``"unscored"``; ``tool`` is a tool name (``point1``) or
        ``"none"`` for tool-free trajectories; ``text`` searches the question and the id.
        """
        if refresh:
            self.refresh()
        everything = self.summaries()
        wanted_correct = {"yes": True, "no": False, "unscored": None}.get(correct or "", "any")
        needle = (text or "").strip().lower()

        def keep(s: TraceSummary) -> bool:
            return ((not task or s.task_type == task) and (not model or s.model == model)
                    and (wanted_correct == "any" or s.correct is wanted_correct)
                    and (not tool or (tool in s.tools if tool != "none" else not s.tools))
                    and (not source or s.source == source)
                    and (not needle or needle in s.question.lower() or needle in s.id.lower()))

        matching = [s for s in everything if keep(s)]
        offset, limit = max(0, int(offset)), max(1, min(500, int(limit)))
        rewards = [s.reward for s in matching if s.reward is not None]
        return {
            "total": len(matching),
            "offset": offset,
            "items": [s.to_dict() for s in matching[offset: offset + limit]],
            "mean_reward": sum(rewards) / len(rewards) if rewards else None,
            "facets": {
                "task": sorted({s.task_type for s in everything}),
                "model": sorted({s.model for s in everything}),
                "tool": sorted({t for s in everything for t in s.tools}) + ["none"],
                "source": sorted({s.source for s in everything}),
            },
        }

    def load(self, key: str) -> tuple[dict, Path]:
        """The full trajectory dict of summary ``key`` and the folder its image paths are relative to."""
        source, _, offset = key.rpartition("#")
        with self._lock:
            path = self._paths.get(source)
        if path is None:
            self.refresh()
            with self._lock:
                path = self._paths.get(source)
        if path is None or not offset.isdigit():
            raise KeyError(f"no trajectory file {source!r}")
        with open(path, "rb") as handle:
            handle.seek(int(offset))
            line = handle.readline()
        try:
            data: Any = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise KeyError(f"no trajectory at {key!r} ({error})") from None
        if not isinstance(data, dict) or "turns" not in data:
            raise KeyError(f"no trajectory at {key!r}")
        return data, path.parent
