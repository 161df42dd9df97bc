"""Trajectory records: one JSONL line per rollout plus PNG files for every image, and an HTML browser.

A :class:`Trajectory` holds the prompt, every turn (model text, parsed calls, tool outputs with image paths
and error flags, timings), the final answer and its reward; SFT, RL, evaluation and the demo all read this one
format (``to_messages`` rebuilds the chat). Files are written atomically (images, whole files); the JSONL is
appended line by line and a torn last line is dropped on resume, so an interrupted run continues where it was.
"""

from __future__ import annotations

import dataclasses
import html
import io
import json
import os
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from spacetools.io import atomic_path, write_text_atomic

__all__ = [
    "SCHEMA_VERSION",
    "ToolCallRecord",
    "Trajectory",
    "TrajectoryWriter",
    "Turn",
    "export_html",
    "read_trajectories",
    "write_trajectories",
]

SCHEMA_VERSION = 1


def _json_safe(value: Any) -> Any:
    """``value`` with numpy scalars/arrays, tuples and paths made JSON-friendly; other objects as ``repr``."""
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist") and getattr(value, "size", 2) <= 4096:
        return _json_safe(value.tolist())
    if hasattr(value, "item") and getattr(value, "size", 2) == 1:
        return value.item()
    return repr(value)[:200]


@dataclasses.dataclass
class ToolCallRecord:
    """One executed (or rejected) tool call and what came back."""

    name: str
    arguments: dict
    id: str | None = None
    output_text: str = ""
    error: bool = False
    error_kind: str | None = None
    image_paths: list[str] = dataclasses.field(default_factory=list)
    image_indices: list[int] = dataclasses.field(default_factory=list)
    variables: dict = dataclasses.field(default_factory=dict)
    latency_s: float = 0.0
    truncated: bool = False
    metadata: dict = dataclasses.field(default_factory=dict)
    #: PIL images returned by the tool (in memory only; saved to ``image_paths`` by the writer).
    images: list = dataclasses.field(default_factory=list, repr=False, compare=False)

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        data.pop("images")
        return _json_safe(data)


@dataclasses.dataclass
class Turn:
    """One model response and the tool calls it made."""

    index: int
    text: str
    think: list[str] = dataclasses.field(default_factory=list)
    answer: str | None = None
    calls: list[ToolCallRecord] = dataclasses.field(default_factory=list)
    num_tokens: int | None = None
    finished: bool = True
    generation_s: float = 0.0
    tool_wait_s: float = 0.0
    feedback: str | None = None  # a message the loop added after the turn (no call and no answer)

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        data["calls"] = [call.to_dict() for call in self.calls]
        return data


@dataclasses.dataclass
class Trajectory:
    """One rollout from prompt to answer (or to the turn limit)."""

    id: str
    question: str
    system_prompt: str | None = None
    image_paths: list[str] = dataclasses.field(default_factory=list)
    task_id: str | None = None
    task_type: str | None = None
    ground_truth: Any = None
    turns: list[Turn] = dataclasses.field(default_factory=list)
    final_answer: str | None = None
    final_text: str | None = None
    reward: float | None = None
    reward_reason: str | None = None
    stop_reason: str = "running"  # answer | max_turns | no_action | context_limit | error
    policy: str | None = None
    timing: dict = dataclasses.field(default_factory=dict)
    metadata: dict = dataclasses.field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION
    #: Input images in memory (saved to ``image_paths`` by the writer when they have no path).
    images: list = dataclasses.field(default_factory=list, repr=False, compare=False)

    @property
    def num_tool_calls(self) -> int:
        return sum(len(turn.calls) for turn in self.turns)

    @property
    def num_tool_errors(self) -> int:
        return sum(call.error for turn in self.turns for call in turn.calls)

    def to_dict(self) -> dict:
        data = {field.name: getattr(self, field.name) for field in dataclasses.fields(self) if field.name != "images"}
        data["turns"] = [turn.to_dict() for turn in self.turns]
        return _json_safe(data)

    @classmethod
    def from_dict(cls, data: dict) -> Trajectory:
        data = dict(data)
        turns = []
        for turn in data.pop("turns", []):
            turn = dict(turn)
            turn["calls"] = [ToolCallRecord(**call) for call in turn.get("calls", [])]
            turns.append(Turn(**turn))
        known = {field.name for field in dataclasses.fields(cls)}
        extra = {k: data.pop(k) for k in list(data) if k not in known}
        trajectory = cls(**data, turns=turns)
        trajectory.metadata.update(extra)
        return trajectory

    def to_messages(self, root: str | os.PathLike | None = None, images: bool = True) -> list[dict]:
        """The conversation in the policy's chat format (images as paths under ``root``), for SFT and replay.

        Tool messages follow the assistant turn that made the calls, one per call, in order.
        """
        base = Path(root) if root is not None else None

        def image_item(path: str) -> dict:
            resolved = str(base / path) if base is not None and not os.path.isabs(path) else path
            return {"type": "image", "image": resolved}

        messages: list[dict] = []
        if self.system_prompt:
            messages.append({"role": "system", "content": self.system_prompt})
        content = [image_item(p) for p in self.image_paths] if images else []
        content.append({"type": "text", "text": self.question})
        messages.append({"role": "user", "content": content})
        for turn in self.turns:
            messages.append({"role": "assistant", "content": turn.text})
            for call in turn.calls:
                items = [{"type": "text", "text": call.output_text}]
                if images:
                    items += [image_item(p) for p in call.image_paths]
                messages.append({"role": "tool", "name": call.name, "tool_call_id": call.id, "content": items})
            if turn.feedback:
                messages.append({"role": "user", "content": [{"type": "text", "text": turn.feedback}]})
        return messages


def _save_png(image: Any, path: Path) -> None:
    from PIL import Image

    if not isinstance(image, Image.Image):
        import numpy as np

        image = Image.fromarray(np.asarray(image))
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    with atomic_path(path) as temporary:
        temporary.write_bytes(buffer.getvalue())


def _safe_id(identifier: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in identifier)[:120]


def save_images(trajectory: Trajectory, root: str | os.PathLike, images_dir: str = "images") -> Trajectory:
    """Write the trajectory's in-memory images as PNGs under ``root/images/<id>/`` and record relative paths."""
    root = Path(root)
    folder = Path(images_dir) / _safe_id(trajectory.id)
    if trajectory.images and not trajectory.image_paths:
        for position, image in enumerate(trajectory.images):
            relative = folder / f"input_{position}.png"
            _save_png(image, root / relative)
            trajectory.image_paths.append(str(relative))
    for turn in trajectory.turns:
        for number, call in enumerate(turn.calls):
            if call.images and not call.image_paths:
                for position, image in enumerate(call.images):
                    relative = folder / f"turn{turn.index}_call{number}_{position}.png"
                    _save_png(image, root / relative)
                    call.image_paths.append(str(relative))
    return trajectory


def _read_lines(path: Path) -> Iterator[dict]:
    with open(path, encoding="utf-8") as handle:
        for line in handle:
            line = line.strip()
            if not line:
                continue
            try:
                yield json.loads(line)
            except json.JSONDecodeError:
                continue  # a line torn by an interrupted append


def read_trajectories(path: str | os.PathLike) -> list[Trajectory]:
    """Every complete trajectory of a JSONL file (or of ``<dir>/trajectories.jsonl``)."""
    path = Path(path)
    if path.is_dir():
        path = path / TrajectoryWriter.FILENAME
    if not path.exists():
        return []
    return [Trajectory.from_dict(data) for data in _read_lines(path)]


def write_trajectories(trajectories: Iterable[Trajectory], directory: str | os.PathLike) -> Path:
    """Write trajectories (and their images) to ``directory`` in one atomic replace of the JSONL file."""
    directory = Path(directory)
    lines = []
    for trajectory in trajectories:
        save_images(trajectory, directory)
        lines.append(json.dumps(trajectory.to_dict(), ensure_ascii=False))
    return write_text_atomic(directory / TrajectoryWriter.FILENAME, "".join(line + "\n" for line in lines))


class TrajectoryWriter:
    """Appends trajectories to ``<directory>/trajectories.jsonl``; resumable.

    On open, a torn last line (an interrupted write) is cut off, and :attr:`done_ids` lists the trajectories
    already written, so a restarted job can skip them.
    """

    FILENAME = "trajectories.jsonl"

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / self.FILENAME
        self.done_ids: set[str] = set()
        if self.path.exists():
            self._repair()

    def _repair(self) -> None:
        data = self.path.read_bytes()
        complete = data if data.endswith(b"\n") or not data else data[: data.rfind(b"\n") + 1]
        kept = []
        for line in complete.decode("utf-8").splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            kept.append(line)
            self.done_ids.add(record["id"])
        if len(complete) != len(data) or len(kept) != len([l for l in complete.splitlines() if l.strip()]):
            write_text_atomic(self.path, "".join(line + "\n" for line in kept))

    def write(self, trajectory: Trajectory) -> None:
        save_images(trajectory, self.directory)
        line = json.dumps(trajectory.to_dict(), ensure_ascii=False) + "\n"
        with open(self.path, "a", encoding="utf-8") as handle:
            handle.write(line)
            handle.flush()
            os.fsync(handle.fileno())
        self.done_ids.add(trajectory.id)

    def write_many(self, trajectories: Iterable[Trajectory]) -> None:
        for trajectory in trajectories:
            self.write(trajectory)

    def __contains__(self, trajectory_id: str) -> bool:
        return trajectory_id in self.done_ids


# ---------------------------------------------------------------------------------------------- HTML export

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;background:#fafafa;color:#222}
.traj{background:#fff;border:1px solid #ddd;border-radius:6px;margin:0 0 1.5em;padding:1em}
.meta{color:#555;font-size:.9em}.ok{color:#1a7f37}.bad{color:#c62828}
.turn{border-left:3px solid #6a8dd6;margin:.8em 0;padding:.2em .8em}
.call{border-left:3px solid #4caf50;margin:.5em 0 .5em 1em;padding:.2em .8em;background:#f4fbf4}
.call.error{border-color:#e53935;background:#fdf1f1}
pre{white-space:pre-wrap;word-break:break-word;margin:.3em 0;font-size:.85em}
img{max-height:220px;margin:.3em .3em 0 0;border:1px solid #ccc}
summary{cursor:pointer;font-weight:600}
"""


def _image_src(path: str, base: Path, out_dir: Path) -> str:
    resolved = Path(path) if os.path.isabs(path) else base / path
    try:
        return html.escape(os.path.relpath(resolved, out_dir))
    except ValueError:
        return html.escape(str(resolved))


def _trajectory_html(trajectory: Trajectory, base: Path, out_dir: Path) -> str:
    escape = html.escape
    reward = "–" if trajectory.reward is None else f"{trajectory.reward:.3f}"
    css = "ok" if (trajectory.reward or 0) > 0.5 else "bad"
    timing = ", ".join(f"{k} {v:.2f}s" for k, v in trajectory.timing.items() if isinstance(v, (int, float)))
    parts = [(f'<div class="traj" id="{escape(trajectory.id)}"><details open><summary>{escape(trajectory.id)} '
              f'<span class="{css}">reward {reward}</span> · {escape(trajectory.stop_reason)} · '
              f"{len(trajectory.turns)} turns · {trajectory.num_tool_calls} calls</summary>"),
             (f'<div class="meta">task {escape(str(trajectory.task_type))} · policy {escape(str(trajectory.policy))}'
              f" · {escape(timing)}</div>"),
             f"<p><b>Question:</b> {escape(trajectory.question)}</p>"]
    parts += [f'<img src="{_image_src(p, base, out_dir)}" alt="input">' for p in trajectory.image_paths]
    if trajectory.system_prompt:
        parts.append(f"<details><summary>System prompt</summary><pre>{escape(trajectory.system_prompt)}</pre></details>")
    for turn in trajectory.turns:
        parts.append(f'<div class="turn"><div class="meta">turn {turn.index} · {turn.num_tokens or "?"} tokens · '
                     f"generation {turn.generation_s:.2f}s · tools {turn.tool_wait_s:.2f}s</div>"
                     f"<pre>{escape(turn.text)}</pre>")
        for call in turn.calls:
            kind = " error" if call.error else ""
            arguments = escape(json.dumps(call.arguments, ensure_ascii=False))
            parts.append(f'<div class="call{kind}"><b>{escape(call.name or "(unparsed)")}</b> {arguments} '
                         f'<span class="meta">{call.latency_s:.2f}s</span><pre>{escape(call.output_text)}</pre>')
            parts += [f'<img src="{_image_src(p, base, out_dir)}" alt="tool output">' for p in call.image_paths]
            parts.append("</div>")
        if turn.feedback:
            parts.append(f'<div class="call error"><pre>{escape(turn.feedback)}</pre></div>')
        parts.append("</div>")
    parts.append(f"<p><b>Answer:</b> {escape(str(trajectory.final_answer))} "
                 f'<span class="meta">{escape(str(trajectory.reward_reason or ""))}</span></p></details></div>')
    return "\n".join(parts)


def export_html(trajectories: Iterable[Trajectory] | str | os.PathLike, path: str | os.PathLike,
                root: str | os.PathLike | None = None, title: str = "SpaceTools trajectories") -> Path:
    """Write one HTML page showing each trajectory's turns, calls, outputs and tool images inline.

    ``trajectories`` is a list or a JSONL path/directory; image paths are resolved against ``root`` (default:
    the JSONL's folder) and linked relative to the page.
    """
    out = Path(path)
    if isinstance(trajectories, (str, os.PathLike)):
        source = Path(trajectories)
        root = root or (source if source.is_dir() else source.parent)
        trajectories = read_trajectories(source)
    trajectories = list(trajectories)
    base = Path(root) if root is not None else out.parent
    for trajectory in trajectories:  # in-memory images get files next to the page
        if trajectory.images or any(c.images for t in trajectory.turns for c in t.calls):
            save_images(trajectory, base)
    rewards = [t.reward for t in trajectories if t.reward is not None]
    summary = (f"{len(trajectories)} trajectories · mean reward "
               f"{(sum(rewards) / len(rewards)) if rewards else float('nan'):.3f} · written "
               f"{time.strftime('%Y-%m-%d %H:%M:%S')}")
    body = "\n".join(_trajectory_html(t, base, out.parent.resolve() if out.parent.exists() else out.parent)
                     for t in trajectories)
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1><p class='meta'>{summary}</p>"
            f"{body}</body></html>\n")
    out.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(out, page)
