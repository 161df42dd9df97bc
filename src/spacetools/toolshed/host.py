"""One Ray cluster, and one Toolshed per tool config, shared by every job of a workflow run.

A workflow job that serves its own Toolshed pays a Ray start (~3 s) and every tool actor's start (~8 s on 2 cores)
before its first call: most of a smoke-profile job. The host is a small daemon (``spacetools toolshed host``) that
holds a Ray cluster for the run; a job finds it through ``$SPACETOOLS_TOOLSHED_HOST`` (the host's state file) and
attaches to a detached Toolshed named after its tool config and model files, serving it first if no job has yet.
Jobs then share the actors and the content cache, and leave the Toolshed running; the host's exit ends it all.
Without a host, :func:`job_toolshed` serves a private Toolshed as before, so every job also runs alone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from spacetools.io import write_json_atomic
from spacetools.processes import alive as _alive
from spacetools.processes import start_daemon, stop_process, wait_until_serving

__all__ = ["HOST_ENV", "close_workflow_host", "host_address", "job_toolshed", "open_workflow_host", "run_host",
           "shared_name", "start_host", "stop_host"]

logger = logging.getLogger(__name__)

#: The environment variable naming the host's state file (set by the workflow for its jobs).
HOST_ENV = "SPACETOOLS_TOOLSHED_HOST"


def _read_state(state_path: str | Path) -> dict | None:
    """The host's state (``address``, ``pid``), or None when there is no file or its host has exited."""
    try:
        state = json.loads(Path(state_path).read_text())
    except (OSError, ValueError):
        return None
    pid = state.get("pid") if isinstance(state, dict) else None
    if not isinstance(pid, int) or pid <= 0 or not state.get("address") or not _alive(pid):
        return None
    return state


def host_address(state_path: str | Path | None = None) -> str | None:
    """The Ray address of a live host (``state_path``, default ``$SPACETOOLS_TOOLSHED_HOST``), else None."""
    state_path = state_path or os.environ.get(HOST_ENV)
    if not state_path:
        return None
    state = _read_state(state_path)
    return state["address"] if state else None


def run_host(state_path: str | Path, num_cpus: int | None = None, watch_pid: int | None = None,
             poll_s: float = 1.0) -> int:
    """Hold a Ray cluster until SIGTERM/SIGINT or until ``watch_pid`` exits; its address goes to ``state_path``."""
    import ray

    from spacetools.toolshed.client import ensure_ray

    state_path = Path(state_path)
    state_path.parent.mkdir(parents=True, exist_ok=True)
    init = {"num_cpus": num_cpus} if num_cpus else {}
    ensure_ray(None, include_dashboard=False, log_to_driver=False, **init)
    address = ray.get_runtime_context().gcs_address
    write_json_atomic(state_path, {"address": address, "pid": os.getpid(), "started": time.time(),
                                   "watch_pid": watch_pid})
    logger.info("Toolshed host: Ray at %s (pid %d, state %s)", address, os.getpid(), state_path)
    finished = threading.Event()
    for number in (signal.SIGTERM, signal.SIGINT):
        signal.signal(number, lambda *_: finished.set())
    try:
        while not finished.wait(poll_s):
            if watch_pid and not _alive(watch_pid):
                logger.info("Toolshed host: process %d has exited; stopping", watch_pid)
                break
    finally:
        with contextlib.suppress(OSError, ValueError):
            if json.loads(state_path.read_text()).get("pid") == os.getpid():
                state_path.unlink()
        ray.shutdown()
    return 0


def start_host(state_path: str | Path, *, watch_pid: int | None = None, num_cpus: int | None = None,
               log_path: str | Path | None = None, timeout_s: float = 120.0) -> str:
    """Start a host daemon (its own session: a Ctrl-C of the caller's terminal goes to the caller only), wait
    until its cluster is up, and return the address. A live host at ``state_path`` is reused."""
    state_path = Path(state_path)
    state = _read_state(state_path)
    if state is not None:
        return state["address"]
    state_path.parent.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-m", "spacetools.cli", "toolshed", "host", "--state", str(state_path)]
    if watch_pid:
        command += ["--watch-pid", str(watch_pid)]
    if num_cpus:
        command += ["--num-cpus", str(num_cpus)]
    environment = dict(os.environ, RAY_AUTH_MODE=os.environ.get("RAY_AUTH_MODE", "disabled"))
    environment.pop(HOST_ENV, None)
    process = start_daemon(command, log_path, environment)

    def address() -> str | None:
        state = _read_state(state_path)
        return state["address"] if state is not None and state.get("pid") == process.pid else None

    return wait_until_serving(process, address, "Toolshed host", log_path, timeout_s)


def stop_host(state_path: str | Path, timeout_s: float = 60.0) -> bool:
    """Stop the host of ``state_path`` (and with it every Toolshed it holds). False when none was running."""
    state = _read_state(state_path)
    if state is None:
        return False
    stop_process(int(state["pid"]), timeout_s)
    return True


def _file_stamps(value: Any) -> list:
    """(path, size, mtime_ns) of every file under the existing paths named by strings in ``value``."""
    stamps: list = []
    if isinstance(value, dict):
        for key in sorted(value):
            stamps += _file_stamps(value[key])
    elif isinstance(value, (list, tuple)):
        for item in value:
            stamps += _file_stamps(item)
    elif isinstance(value, str) and value and len(value) < 4096 and os.path.exists(value):
        path = Path(value)
        for file in sorted([path] if path.is_file() else (p for p in path.rglob("*") if p.is_file())):
            stat = file.stat()
            stamps.append((str(file), stat.st_size, stat.st_mtime_ns))
    return stamps


def shared_name(config: Any) -> str:
    """The shared Toolshed's name for a tool config: its settings and the files they name (a retrained tool
    model gives a new name, so no job calls a Toolshed that serves an older model).

    >>> shared_name({"tools": {"a": {"class": "m:A"}}}) == shared_name({"tools": {"a": {"class": "m:A"}}})
    True
    >>> shared_name({"tools": {"a": {"class": "m:A"}}}) == shared_name({"tools": {"a": {"class": "m:B"}}})
    False
    """
    from spacetools.toolshed.config import load_config

    settings = dataclasses.asdict(load_config(config))
    digest = hashlib.sha1(json.dumps([settings, _file_stamps(settings), os.getcwd()], sort_keys=True,
                                     default=str).encode()).hexdigest()
    return f"shared-{settings['name']}-{digest[:12]}"


@contextlib.contextmanager
def _lock(path: Path) -> Iterator[None]:
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _shared(config: Any, address: str, state_path: str) -> Any:
    from spacetools.toolshed.client import connect, serve, stop

    name = shared_name(config)
    # One lock per shared Toolshed: a job attaching to one that is up never waits while another is being served.
    with _lock(Path(f"{state_path}.{name}.lock")):
        try:
            shed = connect(name, address=address)
            shed.status()
            logger.info("attached to the workflow's shared Toolshed %r", name)
            return shed
        except LookupError:
            pass  # no job has served it yet
        except Exception as error:  # noqa: BLE001 (a broken router is replaced, not used)
            logger.warning("shared Toolshed %r does not answer (%r); serving it again", name, error)
            with contextlib.suppress(Exception):
                stop(name)
        shed = serve(config, name=name, address=address, detached=True, replace=True)
        logger.info("serving the workflow's shared Toolshed %r (later jobs attach to it)", name)
        return shed


def job_toolshed(config: Any, *, tools: Sequence[str] | None = None, embedded: bool = False,
                 address: str | None = None, **init_kwargs: Any) -> Any:
    """A job's Toolshed for ``config``: the shared one of a live host, else one served for this job.

    The shared Toolshed serves the whole config (jobs that use fewer tools share it; the rollout engine's
    ``tools`` list limits what a policy may call). ``address`` (a profile's own cluster) bypasses the host.
    Call ``.close()`` when done: it stops a Toolshed served for this job and leaves a shared one running.
    """
    import ray

    from spacetools.toolshed.client import serve

    state_path = os.environ.get(HOST_ENV)
    host = host_address(state_path) if address is None else None
    if host is not None and ray.is_initialized() and ray.get_runtime_context().gcs_address != host:
        logger.info("this process is on another Ray cluster; serving a Toolshed for this job")
        host = None
    if host is not None:
        attached_here = not ray.is_initialized()
        try:
            shed = _shared(config, host, str(state_path))
            shed.shared = True
            return shed
        except Exception as error:  # noqa: BLE001 (the job still runs, on its own Toolshed)
            logger.warning("cannot use the workflow's shared Toolshed (%r); serving one for this job", error)
            if attached_here and ray.is_initialized():
                ray.shutdown()
    return serve(config, address=address, detached=False, replace=True, embedded=embedded, tools=tools,
                 **init_kwargs)


def open_workflow_host(state_path: str | Path, log_path: str | Path | None = None) -> str | None:
    """Start the host for a workflow run (the calling process is watched) and point its jobs at it.

    A host that cannot start is logged and skipped: every job then serves its own Toolshed.
    """
    if log_path:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    try:
        address = start_host(state_path, watch_pid=os.getpid(), log_path=log_path)
    except Exception as error:  # noqa: BLE001 (the workflow still runs, job by job)
        logger.warning("no shared Toolshed for this run (%s); each job serves its own", error)
        os.environ.pop(HOST_ENV, None)
        return None
    os.environ[HOST_ENV] = str(state_path)
    logger.info("jobs share the Toolsheds of the host at %s (state %s)", address, state_path)
    return address


def close_workflow_host(state_path: str | Path) -> bool:
    """Stop the workflow's host (its Toolsheds and Ray cluster end with it)."""
    os.environ.pop(HOST_ENV, None)
    return stop_host(state_path)
