"""Atomic file writes: a reader (or a killed job's successor) never sees half a file."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "out.txt"
    >>> with atomic_path(target) as tmp:
    ...     _ = tmp.write_text("done")
    >>> target.read_text()
    'done'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(descriptor)
    temporary = Path(name)
    try:
        yield temporary
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()


def write_text_atomic(path: str | Path, text: str) -> Path:
    with atomic_path(path) as temporary:
        temporary.write_text(text)
    return Path(path)


def write_json_atomic(path: str | Path, value: Any, indent: int | None = 2) -> Path:
    return write_text_atomic(path, json.dumps(value, indent=indent, default=_json_default) + "\n")


def _json_default(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot serialise {type(value).__name__} to JSON")


def _path_signature(path: Path) -> dict:
    """A file's size and mtime; a directory's (a checkpoint) from its config and weight files."""
    if path.is_dir():
        files = sorted([*path.glob("*.safetensors"), *path.glob("*.bin"), *path.glob("config.json")])
        return {"path": str(path), "files": {f.name: [f.stat().st_size, f.stat().st_mtime_ns] for f in files}}
    stat = path.stat() if path.exists() else None
    return {"path": str(path), "size": stat.st_size if stat else None, "mtime_ns": stat.st_mtime_ns if stat else None}


def run_fingerprint(**parts: Any) -> dict:
    """What a resumable run depends on, as JSON-able values: a resume is only valid under the same fingerprint.

    ``os.PathLike`` values and strings under keys ending in ``_path`` become their size and mtime (a directory:
    those of its config and weight files, so a retrained checkpoint in the same place differs); long strings
    become their SHA-256; everything else is kept as it is.

    >>> fingerprint = run_fingerprint(teacher="universal", system_prompt="Think in <think>. " * 8)
    >>> fingerprint["teacher"], fingerprint["system_prompt"].startswith("sha256:")
    ('universal', True)
    """
    out = {}
    for key, value in parts.items():
        if isinstance(value, os.PathLike) or (isinstance(value, str) and key.endswith("_path")):
            out[key] = _path_signature(Path(value))
        elif isinstance(value, str) and len(value) > 64:
            out[key] = "sha256:" + hashlib.sha256(value.encode("utf-8")).hexdigest()
        else:
            out[key] = value
    return out


def fingerprint_changes(previous: dict | None, current: dict) -> list[str]:
    """The keys whose values differ between two fingerprints (JSON-compared).

    >>> fingerprint_changes({"a": 1, "b": 2}, {"a": 1, "b": 3, "c": 0})
    ['b', 'c']
    """
    previous = json.loads(json.dumps(previous or {}, default=str))
    current = json.loads(json.dumps(current, default=str))
    return sorted(k for k in set(previous) | set(current) if previous.get(k) != current.get(k))


def stale_path(out_dir: str | Path, prefix: str) -> Path:
    """A fresh ``out_dir/<prefix>-<time>[-n]`` for state set aside (never deleted) when a resume is not valid."""
    stamp, index = time.strftime("%Y%m%d-%H%M%S"), 0
    while (path := Path(out_dir) / f"{prefix}-{stamp}{f'-{index}' if index else ''}").exists():
        index += 1
    return path
