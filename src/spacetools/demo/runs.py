"""Demo runs: one rollout per question on a worker thread, its turns published as events as they happen.

A run is the project's one rollout loop (:class:`RolloutEngine`) with an ``on_turn`` callback that saves the
turn's tool images and appends an event; the page reads the events as a server-sent stream (and can resume it).
Every failure — Toolshed not up, a policy that cannot load, a policy or tool that raises — becomes an
``error`` event with its message, and every run ends with a ``done`` event. Finished runs are appended to
``<runs_dir>/trajectories.jsonl``, so the trace browser lists them too.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import logging
import os
import threading
import time
import uuid
from collections import OrderedDict
from pathlib import Path
from typing import Any

from spacetools.agent.trajectory import TrajectoryWriter, save_images
from spacetools.demo.images import DEFAULT_MAX_BYTES, DEFAULT_MAX_SIDE, normalize_image, to_png_bytes
from spacetools.io import atomic_path

__all__ = ["FileRoots", "RunManager", "RunRequest", "RunState", "ToolshedHandle", "UploadStore",
           "present_trajectory", "summarize_status"]

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".webp", ".gif", ".bmp"})


# ---------------------------------------------------------------------------------------------- files

class FileRoots:
    """The folders whose images the page may load, each served under ``/files/<index>/<relative path>``."""

    def __init__(self, roots: list[str | os.PathLike]):
        self.roots: list[Path] = []
        for root in roots:
            resolved = Path(root).resolve()
            if resolved not in self.roots:
                self.roots.append(resolved)

    def add(self, root: str | os.PathLike) -> None:
        resolved = Path(root).resolve()
        if resolved not in self.roots:
            self.roots.append(resolved)

    def url(self, path: str | os.PathLike, base: str | os.PathLike | None = None) -> str | None:
        """The URL of image ``path`` (relative to ``base`` unless absolute), or None outside every root."""
        candidate = Path(path)
        if not candidate.is_absolute() and base is not None:
            candidate = Path(base) / candidate
        resolved = candidate.resolve()
        for index, root in enumerate(self.roots):
            if resolved.is_relative_to(root):
                return f"/files/{index}/{resolved.relative_to(root).as_posix()}"
        return None

    def resolve(self, index: int, relative: str) -> Path | None:
        """The file behind a ``/files`` URL, if it is an image inside its root."""
        if not 0 <= index < len(self.roots):
            return None
        root = self.roots[index]
        path = (root / relative).resolve()
        if not path.is_relative_to(root) or path.suffix.lower() not in IMAGE_SUFFIXES or not path.is_file():
            return None
        return path


class UploadStore:
    """Uploaded images, normalised (RGB, bounded size) and stored as PNG under a content-hash id."""

    def __init__(self, directory: str | os.PathLike, max_side: int = DEFAULT_MAX_SIDE,
                 max_bytes: int = DEFAULT_MAX_BYTES):
        self.directory = Path(directory)
        self.max_side, self.max_bytes = max_side, max_bytes

    def put(self, data: bytes) -> dict:
        """Normalise ``data`` and store it; raises :class:`~spacetools.demo.images.UploadError`."""
        from PIL import Image

        image = normalize_image(data, self.max_side, self.max_bytes)
        png = to_png_bytes(image)
        upload_id = hashlib.sha256(png).hexdigest()[:20]
        path = self.path(upload_id)
        if not path.exists():
            self.directory.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as temporary:
                temporary.write_bytes(png)
        try:
            with Image.open(io.BytesIO(data)) as original:
                source = {"format": original.format, "mode": original.mode, "size": list(original.size)}
        except Exception:  # noqa: BLE001 (already decoded once above; this is only a description)
            source = {}
        return {"id": upload_id, "width": image.size[0], "height": image.size[1], "bytes": len(data),
                "source": source}

    def path(self, upload_id: str) -> Path:
        if not upload_id or not all(c in "0123456789abcdef" for c in upload_id):
            raise KeyError(f"bad upload id {upload_id!r}")
        return self.directory / f"{upload_id}.png"


# ---------------------------------------------------------------------------------------------- Toolshed

def summarize_status(raw: dict) -> dict:
    """The side panel's view of ``Toolshed.status()``: per tool actors, busy, queue, calls, errors, latency."""
    tools = {}
    for name, pool in sorted((raw.get("tools") or {}).items()):
        actors = pool.get("actors") or []
        tools[name] = {"actors": pool.get("num_actors", len(actors)), "busy": sum(a.get("busy", 0) for a in actors),
                       "starting": pool.get("starting", 0), "queued": pool.get("queued", 0),
                       "calls": pool.get("calls", 0), "errors": pool.get("errors", 0),
                       "cache_hits": pool.get("cache_hits", 0), "crashes": pool.get("crashes", 0),
                       "p50_ms": pool.get("p50_ms"), "p95_ms": pool.get("p95_ms"),
                       "methods": pool.get("methods", [])}
    cache = raw.get("cache") or {}
    lookups = (cache.get("hits") or 0) + (cache.get("misses") or 0)
    return {"name": raw.get("name"), "ready": raw.get("ready"), "uptime_s": raw.get("uptime_s"),
            "sessions": (raw.get("sessions") or {}).get("count", 0), "tools": tools,
            "cache": {"entries": cache.get("entries", 0), "hit_rate": (cache.get("hits", 0) / lookups) if lookups else None}}


class ToolshedHandle:
    """The demo's Toolshed: served from a tool config or attached by name, on a background thread.

    The page is up before the tools are; runs wait for them (``get``), and the status panel says
    ``starting``, ``ready``, ``failed`` (with the error) or ``disabled``.
    """

    def __init__(self, tool_config: Any = None, attach: str | None = None, name: str = "demo",
                 enabled: bool = True, toolshed: Any = None, status_ttl_s: float = 0.5):
        self.tool_config, self.attach, self.name = tool_config, attach, name
        self.state = "disabled" if not enabled else ("ready" if toolshed is not None else "idle")
        self.error: str | None = None
        self.toolshed = toolshed
        self._owned = False
        self._ready = threading.Event()
        if toolshed is not None or not enabled:
            self._ready.set()
        self._status_cache: tuple[float, dict] | None = None
        self.status_ttl_s = status_ttl_s
        self.started = time.time()

    def start(self) -> None:
        """Attach to (or start) Ray on the calling thread, then load the tools on a background thread.

        Ray must start here: its GCS and raylet are killed when the *thread* that spawned them exits (Linux
        ``PR_SET_PDEATHSIG`` is per thread), so a short-lived loader thread must not be the one to start them.
        """
        if self.state != "idle":
            return
        self.state = "starting"
        try:
            from spacetools.toolshed.client import ensure_ray

            ensure_ray("auto" if self.attach else None)
        except Exception as error:
            logger.exception("Ray failed to start")
            self.state, self.error = "failed", f"Ray failed to start: {type(error).__name__}: {error}"
            self._ready.set()
            return
        threading.Thread(target=self._start, name="demo-toolshed", daemon=True).start()

    def _start(self) -> None:
        try:
            from spacetools.toolshed import connect, serve

            if self.attach:
                self.toolshed = connect(self.attach)
            else:
                self.toolshed = serve(self.tool_config, name=self.name, detached=False, replace=True)
                self._owned = True
            self.state = "ready"
            logger.info("Toolshed ready: %s", sorted(self.toolshed.specs()))
        except Exception as error:
            logger.exception("Toolshed failed to start")
            self.state, self.error = "failed", f"{type(error).__name__}: {error}"
        finally:
            self._ready.set()

    @property
    def enabled(self) -> bool:
        return self.state != "disabled"

    def get(self, timeout_s: float = 300.0) -> Any:
        """The ready client (None when tools are disabled); raises RuntimeError when it failed or timed out."""
        if self.state == "disabled":
            return None
        if not self._ready.wait(timeout_s):
            raise RuntimeError(f"Toolshed is still starting after {timeout_s:.0f} s")
        if self.toolshed is None:
            raise RuntimeError(f"Toolshed failed to start: {self.error}")
        return self.toolshed

    def status(self) -> dict:
        """``{"state", "error", ...summarize_status}``; never raises."""
        base = {"state": self.state, "error": self.error, "since_s": round(time.time() - self.started, 1)}
        if self.state != "ready" or self.toolshed is None:
            return base
        now = time.monotonic()
        if self._status_cache and now - self._status_cache[0] < self.status_ttl_s:
            return self._status_cache[1]
        try:
            status = {**base, **summarize_status(self.toolshed.status())}
        except Exception as error:  # noqa: BLE001 (the router may have died)
            status = {**base, "state": "unreachable", "error": f"{type(error).__name__}: {error}"}
        self._status_cache = (now, status)
        return status

    def close(self) -> None:
        if self._owned and self.toolshed is not None:
            try:
                self.toolshed.stop()
            except Exception:
                logger.exception("could not stop the demo's Toolshed")
            self.toolshed, self._owned = None, False


# ---------------------------------------------------------------------------------------------- presenting

def present_trajectory(data: dict, base: str | os.PathLike, files: FileRoots) -> dict:
    """A trajectory dict for the page: image paths (relative to ``base``) become URLs, ``None`` where unservable."""
    out = dict(data)
    out["image_urls"] = [files.url(p, base) for p in data.get("image_paths") or []]
    out["turns"] = [present_turn(turn, base, files) for turn in data.get("turns") or []]
    return out


def present_turn(turn: dict, base: str | os.PathLike, files: FileRoots) -> dict:
    out = dict(turn)
    out["calls"] = [{**call, "image_urls": [files.url(p, base) for p in call.get("image_paths") or []]}
                    for call in turn.get("calls") or []]
    return out


# ---------------------------------------------------------------------------------------------- runs

@dataclasses.dataclass
class RunRequest:
    """What the page asks for: a question, a policy, and a scene (split + record) or an upload."""

    question: str = ""
    policy: str = "scripted_tools"
    split: str | None = None
    record_id: str | None = None
    upload_id: str | None = None
    max_turns: int = 6
    mode: str = "tools"
    prompt_style: str | None = None


class RunState:
    """The events of one run; readers wait on :meth:`wait` for events after a sequence number."""

    def __init__(self, run_id: str):
        self.id = run_id
        self.events: list[dict] = []
        self.done = False
        self.created = time.time()
        self._condition = threading.Condition()

    def emit(self, kind: str, **payload: Any) -> dict:
        with self._condition:
            event = {"type": kind, "seq": len(self.events), "run_id": self.id, "time": time.time(), **payload}
            self.events.append(event)
            if kind == "done":
                self.done = True
            self._condition.notify_all()
            return event

    def since(self, seq: int) -> list[dict]:
        with self._condition:
            return self.events[seq:]

    def wait(self, seq: int, timeout_s: float) -> list[dict]:
        """Events from ``seq`` on, waiting up to ``timeout_s`` for the first when there are none yet."""
        with self._condition:
            if len(self.events) <= seq and not self.done:
                self._condition.wait(timeout_s)
            return self.events[seq:]


class _LockedWriter(TrajectoryWriter):
    """A :class:`TrajectoryWriter` shared by run threads: one append at a time."""

    def __init__(self, directory: str | os.PathLike):
        super().__init__(directory)
        self._write_lock = threading.Lock()

    def write(self, trajectory: Any) -> None:
        with self._write_lock:
            super().write(trajectory)


class RunManager:
    """Starts runs on threads (at most ``max_concurrent`` rolling out at once) and keeps the latest ``keep``."""

    def __init__(self, toolshed: ToolshedHandle, registry: Any, splits: Any, uploads: UploadStore,
                 runs_dir: str | os.PathLike, files: FileRoots, *, max_concurrent: int = 2, keep: int = 100,
                 max_new_tokens: int = 256, max_turns_limit: int = 12, toolshed_timeout_s: float = 300.0):
        self.toolshed, self.registry, self.splits, self.uploads = toolshed, registry, splits, uploads
        self.runs_dir = Path(runs_dir)
        self.files = files
        self.files.add(self.runs_dir)
        self.max_new_tokens, self.max_turns_limit = max_new_tokens, max_turns_limit
        self.toolshed_timeout_s = toolshed_timeout_s
        self._slots = threading.BoundedSemaphore(max_concurrent)
        self._runs: OrderedDict[str, RunState] = OrderedDict()
        self._keep = keep
        self._lock = threading.Lock()
        self._writer: _LockedWriter | None = None

    @property
    def writer(self) -> _LockedWriter:
        if self._writer is None:
            self._writer = _LockedWriter(self.runs_dir)
        return self._writer

    def get(self, run_id: str) -> RunState:
        with self._lock:
            return self._runs[run_id]

    def start(self, request: RunRequest, thread: bool = True) -> RunState:
        """Check ``request`` (ValueError for what the user must fix) and start the run."""
        if not request.question.strip() and not request.record_id:
            raise ValueError("type a question (or pick a scene)")
        if not request.upload_id and not (request.split and request.record_id):
            raise ValueError("pick a scene from a split or upload an image")
        if request.mode not in ("tools", "direct", "cot"):
            raise ValueError(f"mode must be tools, direct or cot, not {request.mode!r}")
        if not 1 <= request.max_turns <= self.max_turns_limit:
            raise ValueError(f"max_turns must be between 1 and {self.max_turns_limit}")
        run = RunState(time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6])
        with self._lock:
            self._runs[run.id] = run
            while len(self._runs) > self._keep:
                self._runs.popitem(last=False)
        if thread:
            threading.Thread(target=self._execute, args=(run, request), name=f"demo-run-{run.id}",
                             daemon=True).start()
        else:
            self._execute(run, request)
        return run

    # -------------------------------------------------------------- the run itself
    def _execute(self, run: RunState, request: RunRequest) -> None:
        try:
            if not self._slots.acquire(blocking=False):
                run.emit("status", message="waiting for another run to finish")
                self._slots.acquire()
            try:
                self._rollout(run, request)
            finally:
                self._slots.release()
        except Exception as error:
            logger.exception("demo run %s failed", run.id)
            run.emit("error", message=f"{type(error).__name__}: {error}")
        finally:
            run.emit("done")

    def _rollout(self, run: RunState, request: RunRequest) -> None:
        from spacetools.agent.prompts import build_system_prompt
        from spacetools.agent.rollout import RolloutConfig, RolloutEngine

        toolshed = None
        if request.mode == "tools":
            if self.toolshed.state == "starting":
                run.emit("status", message="waiting for Toolshed to start")
            toolshed = self.toolshed.get(self.toolshed_timeout_s)
            if toolshed is None:
                raise RuntimeError("the demo runs without tools (--no-tools); choose mode direct or cot")
        run.emit("status", message=f"preparing policy {request.policy}")
        policy, lock, native = self.registry.make(request.policy, toolshed)
        style = {"style": request.prompt_style} if request.prompt_style else {}
        system = build_system_prompt(request.mode, None if (native or toolshed is None) else toolshed, **style)
        task, expected = self._task(run, request, system)
        images = [self.files.url(p) for p in task.image_paths]
        run.emit("start", question=task.question, policy=getattr(policy, "name", request.policy),
                 policy_spec=request.policy, mode=request.mode, task_type=task.task_type, task_id=task.id,
                 image_urls=images, scored=task.ground_truth is not None, expected=expected)

        def on_turn(trajectory: Any, turn: Any) -> None:
            save_images(trajectory, self.runs_dir)
            run.emit("turn", turn=present_turn(turn.to_dict(), self.runs_dir, self.files))

        config = RolloutConfig(max_turns=request.max_turns, max_new_tokens=self.max_new_tokens)
        engine = RolloutEngine(policy, toolshed, config, writer=self.writer, on_turn=on_turn)
        if lock.locked():
            run.emit("status", message="waiting for the policy (another run is using it)")
        with lock:
            run.emit("status", message="rolling out")
            trajectory = engine.run([task])[0]
        error = trajectory.metadata.get("error")
        if error:
            run.emit("error", message=f"the rollout stopped with an error: {error}")
        run.emit("final", answer=trajectory.final_answer, final_text=trajectory.final_text,
                 reward=trajectory.reward, reward_reason=trajectory.reward_reason,
                 stop_reason=trajectory.stop_reason, expected=expected, num_turns=len(trajectory.turns),
                 num_tool_calls=trajectory.num_tool_calls, num_tool_errors=trajectory.num_tool_errors,
                 timing={k: round(v, 3) for k, v in trajectory.timing.items() if isinstance(v, (int, float))},
                 trajectory_id=trajectory.id)

    def _task(self, run: RunState, request: RunRequest, system: str) -> tuple[Any, str | None]:
        """The rollout task of ``request`` and the expected answer (None when there is no ground truth)."""
        from spacetools.agent.rollout import RolloutTask

        question = request.question.strip()
        if request.upload_id:
            path = self.uploads.path(request.upload_id)
            if not path.exists():
                raise ValueError(f"upload {request.upload_id} is gone; upload the image again")
            task = RolloutTask.from_question(question, [str(path)], system, id=f"upload-{run.id}",
                                             metadata={"demo_run": run.id, "upload": request.upload_id})
            return task, None
        record, root = self.splits.record(request.split, request.record_id)
        self.files.add(root)
        if question and question != record.question.strip():  # an edited question has no ground truth
            images = [str(Path(root) / p) if not Path(p).is_absolute() else p for p in record.images]
            task = RolloutTask.from_question(question, images, system, id=f"{record.id}@{run.id}",
                                             metadata={"demo_run": run.id, "split": request.split,
                                                       "record": record.id, "edited_question": True})
            return task, None
        task = RolloutTask.from_record(record, system, root=str(root))
        task = dataclasses.replace(task, id=f"{record.id}@{run.id}",
                                   metadata={**task.metadata, "demo_run": run.id, "record": record.id})
        return task, record.answer

