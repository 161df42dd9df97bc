"""Scenes to pick from: the benchmark splits (``records.parquet``) found under the results roots.

A split is named by its folder relative to the root it was found in (``data_default/test``); its records are
read once and re-read when the parquet changes. Image references resolve against the parquet's folder, as
everywhere else in the project.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["SplitCatalog"]

_PRUNED = frozenset({"images", "masks", "shards", "depth", "models", "scenes", "policy", "demo", "logs",
                     "notebooks", "tables", "checkpoint", "final"})


def find_splits(root: str | os.PathLike, max_depth: int = 4) -> list[Path]:
    """``records.parquet`` files under ``root`` (at most ``max_depth`` folders down, data folders only)."""
    root = Path(root)
    found = []
    for folder, subfolders, files in os.walk(root):
        depth = len(Path(folder).relative_to(root).parts)
        subfolders[:] = sorted(d for d in subfolders if d not in _PRUNED and not d.startswith(".")
                               and depth < max_depth)
        if "records.parquet" in files:
            found.append(Path(folder) / "records.parquet")
    return sorted(found)


class SplitCatalog:
    """Named splits from ``roots`` (folders searched) and ``files`` (parquet paths or their folders)."""

    def __init__(self, roots: Iterable[str | os.PathLike] = (), files: Iterable[str | os.PathLike] = ()):
        self.roots = [Path(root) for root in roots]
        self.files = [Path(f) / "records.parquet" if Path(f).is_dir() else Path(f) for f in files]
        self._records: dict[str, tuple[float, list, dict]] = {}
        self._lock = threading.Lock()

    def splits(self) -> dict[str, Path]:
        """``{name: parquet path}`` of every split found now (a clashing name gets ``~2``, ``~3``, ...)."""
        named: dict[str, Path] = {}
        seen: set[Path] = set()

        def add(name: str, path: Path) -> None:
            resolved = path.resolve()
            if resolved in seen:
                return
            seen.add(resolved)
            unique, number = name, 2
            while unique in named:
                unique, number = f"{name}~{number}", number + 1
            named[unique] = path

        for path in self.files:
            if path.exists():
                add(path.parent.name, path)
        for root in self.roots:
            if root.is_dir():
                for path in find_splits(root):
                    add(str(path.parent.relative_to(root)) if path.parent != root else root.name, path)
        return named

    def records(self, split: str) -> tuple[list, dict, Path]:
        """(records, {id: record}, parquet path) of ``split``; raises KeyError naming the known splits."""
        splits = self.splits()
        if split not in splits:
            raise KeyError(f"unknown split {split!r}; known: {sorted(splits)}")
        path = splits[split]
        stamp = path.stat().st_mtime
        with self._lock:
            cached = self._records.get(split)
            if cached is None or cached[0] != stamp:
                from spacetools.benchmarks import read_records

                records = read_records(path)
                self._records[split] = (stamp, records, {record.id: record for record in records})
            _, records, by_id = self._records[split]
        return records, by_id, path

    def record(self, split: str, record_id: str) -> tuple[Any, Path]:
        """The record ``record_id`` of ``split`` and the folder its images are relative to."""
        _, by_id, path = self.records(split)
        if record_id not in by_id:
            raise KeyError(f"no record {record_id!r} in split {split!r}")
        return by_id[record_id], path.parent

    def query(self, split: str, task: str | None = None, text: str | None = None, offset: int = 0,
              limit: int = 100) -> dict:
        """One page of a split's records (id, task, question, image references), filtered by task and text."""
        records, _, path = self.records(split)
        needle = (text or "").strip().lower()
        matching = [r for r in records if (not task or r.task_type == task)
                    and (not needle or needle in r.question.lower() or needle in r.id.lower())]
        offset, limit = max(0, int(offset)), max(1, min(500, int(limit)))
        return {
            "split": split,
            "total": len(matching),
            "offset": offset,
            "tasks": sorted({r.task_type for r in records}),
            "root": str(path.parent),
            "items": [{"id": r.id, "task_type": r.task_type, "qa_type": r.qa_type, "question": r.question,
                       "answer": r.answer, "images": list(r.images)} for r in matching[offset: offset + limit]],
        }
