"""Small helpers for the workflow's daemons (the Toolshed host, the warm launcher): start one, wait until it
serves, is a pid alive, stop one."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from typing import TypeVar

__all__ = ["alive", "start_daemon", "stop_process", "wait_until_serving"]

T = TypeVar("T")


def alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (one of another user's counts).

    >>> alive(os.getpid())
    True
    """
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stop_process(pid: int, timeout_s: float = 30.0) -> None:
    """SIGTERM ``pid``, wait up to ``timeout_s`` (reaping it when it is our child), then SIGKILL it if it lives."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while alive(pid) and time.monotonic() < deadline:
        with contextlib.suppress(ChildProcessError):
            if os.waitpid(pid, os.WNOHANG)[0] == pid:  # our own child: reap it
                break
        time.sleep(0.1)
    if alive(pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def start_daemon(command: Sequence[str], log_path: str | os.PathLike | None, env: dict) -> subprocess.Popen:
    """Start ``command`` in its own session (a Ctrl-C of the caller's terminal goes to the caller only), its
    output appended to ``log_path``."""
    log = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115 (the daemon keeps it)
    try:
        return subprocess.Popen(list(command), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=env)
    finally:
        if log is not subprocess.DEVNULL:
            log.close()


def wait_until_serving(process: subprocess.Popen, serving: Callable[[], T | None], what: str,
                       log_path: str | os.PathLike | None = None, timeout_s: float = 120.0) -> T:
    """Poll ``serving()`` until it returns a value (returned); raise if ``process`` exits first or time runs out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = serving()
        if value is not None:
            return value
        if process.poll() is not None:
            raise RuntimeError(f"the {what} exited with status {process.returncode} before serving"
                               + (f" (log: {log_path})" if log_path else ""))
        time.sleep(0.2)
    process.terminate()
    raise TimeoutError(f"the {what} did not start within {timeout_s:.0f} s")
