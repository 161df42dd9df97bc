"""`code_executor`: run a model's Python (math + numpy only) in a jailed, resource-limited process.

A long-lived worker process (``_sandbox_worker.py``, started with ``python -I``) forks one child per
call; the child drops to uid nobody, gets CPU/memory/file rlimits and a seccomp filter (no open,
socket, fork, exec, kill), and runs code that passed an AST check (imports limited to math/numpy, no
dunder or frame attributes, restricted builtins). Geometry helpers (``sandbox_helpers``: a mask's box, a
point beside it, ...) are preloaded so spatial checks are one short expression. Only JSON comes back, so
nothing is unpickled from untrusted code. A crashed or hung child costs one error reply; the worker is restarted if it dies.
"""

from __future__ import annotations

import json
import os
import pathlib
import struct
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from spacetools.tools import _sandbox_worker as sandbox
from spacetools.tools.sandbox_helpers import helpers_summary
from spacetools.toolshed.decorator import tool_method
from spacetools.toolshed.outputs import ErrorKind, ToolOutput, error_output

__all__ = ["CodeExecutor", "SubprocessSandbox"]

_WORKER_PATH = pathlib.Path(sandbox.__file__)


class SubprocessSandbox:
    """The default backend: a forking worker process; ``run(mode, code, variables) -> reply dict``."""

    def __init__(
        self,
        cpu_time_s: float = 5.0,
        memory_mb: int = 512,
        wall_time_s: float = 10.0,
        max_output_chars: int = 10_000,
        max_reply_bytes: int = 8 << 20,
    ):
        self.limits = {
            "cpu_time_s": float(cpu_time_s),
            "memory_bytes": int(memory_mb) << 20,
            "wall_time_s": float(wall_time_s),
        }
        self.max_output_chars = int(max_output_chars)
        self.max_reply_bytes = int(max_reply_bytes)
        self._process: subprocess.Popen | None = None
        self._lock = threading.Lock()

    def _start(self) -> subprocess.Popen:
        environment = {
            "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
            "OPENBLAS_NUM_THREADS": "1",
            "OMP_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1",
            "PYTHONHASHSEED": "0",
        }
        process = subprocess.Popen(
            [sys.executable, "-I", str(_WORKER_PATH)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=environment,
            cwd="/",
            close_fds=True,
        )
        if self._read_message(process, timeout_s=60.0) != b"ready":
            process.kill()
            raise RuntimeError("the code sandbox worker did not start")
        return process

    @staticmethod
    def _read_message(process: subprocess.Popen, timeout_s: float) -> bytes | None:
        result: list[bytes | None] = [None]

        def read() -> None:
            header = process.stdout.read(4)
            if len(header) == 4:
                body = process.stdout.read(struct.unpack(">I", header)[0])
                result[0] = body

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        reader.join(timeout_s)
        return result[0]

    def run(self, mode: str, code: str, variables: dict) -> dict:
        request = {
            "mode": mode,
            "code": code,
            "variables": variables,
            "limits": self.limits,
            "max_output_chars": self.max_output_chars,
            "max_reply_bytes": self.max_reply_bytes,
        }
        payload = json.dumps(request).encode()
        with self._lock:
            for attempt in range(2):
                if self._process is None or self._process.poll() is not None:
                    self._process = self._start()
                try:
                    self._process.stdin.write(struct.pack(">I", len(payload)) + payload)
                    self._process.stdin.flush()
                except (BrokenPipeError, OSError):
                    self._process = None
                    continue
                reply = self._read_message(self._process, self.limits["wall_time_s"] + 30.0)
                if reply is not None:
                    return json.loads(reply)
                self.close()
                if attempt == 0:
                    continue
            return {"status": "exception", "stdout": "", "stderr": "the sandbox worker stopped responding"}

    def close(self) -> None:
        process, self._process = self._process, None
        if process is not None and process.poll() is None:
            process.kill()
            process.wait(timeout=5)

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


_BACKENDS = {"subprocess": SubprocessSandbox}


def _prepare_variables(variables: Any) -> tuple[dict, str | None]:
    """Turn session values into sandbox-safe ones (images become arrays); error text if impossible."""
    if variables is None:
        return {}, None
    if not isinstance(variables, dict):
        return {}, f"variables must be an object mapping names to values, got {type(variables).__name__}"
    prepared = {}
    for name, value in variables.items():
        if not isinstance(name, str) or not name.isidentifier() or name.startswith("_"):
            return {}, f"variable name {name!r} must be a Python identifier not starting with '_'"
        if type(value).__module__.startswith("PIL"):
            value = np.asarray(value)
        if isinstance(value, np.ndarray) and value.dtype.kind not in sandbox.ARRAY_KINDS:
            return {}, f"variable {name!r} is a {value.dtype} array; only numeric arrays can be passed"
        try:
            encoded = sandbox.encode(value)
        except ValueError as error:
            return {}, f"variable {name!r} cannot be passed to the sandbox: {error}"
        if isinstance(encoded, dict) and "__repr__" in encoded:
            return {}, (
                f"variable {name!r} of type {type(value).__name__} cannot be passed to the sandbox; "
                "pass numbers, strings, lists, dicts or numeric arrays"
            )
        prepared[name] = encoded
    return prepared, None


def _shorten(text: str, limit: int = 2000) -> str:
    return text if len(text) <= limit else text[: limit - 20] + f"... [{len(text)} characters]"


class CodeExecutor:
    """Python execution for the policy: ``exec(code)`` and ``eval(expression)``.

    Args:
        backend: ``"subprocess"`` (the jailed forking worker; the only backend).
        cpu_time_s: CPU seconds per call (RLIMIT_CPU).
        memory_mb: address space a call may add on top of the worker's (RLIMIT_AS).
        wall_time_s: wall-clock seconds per call before the child is killed.
        max_output_chars: captured stdout kept per call.
        max_code_chars: longest code accepted.
        store_variables: store non-None results as ``last_exec_result`` / ``last_eval_result``.
    """

    def __init__(
        self,
        backend: str = "subprocess",
        cpu_time_s: float = 5.0,
        memory_mb: int = 512,
        wall_time_s: float = 10.0,
        max_output_chars: int = 10_000,
        max_code_chars: int = 20_000,
        store_variables: bool = True,
    ):
        if backend not in _BACKENDS:
            raise ValueError(
                f"unknown code_executor backend {backend!r}; expected one of {sorted(_BACKENDS)}"
            )
        self.backend = _BACKENDS[backend](
            cpu_time_s=cpu_time_s,
            memory_mb=memory_mb,
            wall_time_s=wall_time_s,
            max_output_chars=max_output_chars,
        )
        self.max_code_chars = int(max_code_chars)
        self.store_variables = bool(store_variables)

    @tool_method(name="exec", timeout_s=60.0)
    def exec(self, code: str, variables: dict | None = None) -> ToolOutput:
        """Execute a multi-line Python block; imports are limited to math and numpy (also preloaded as np).

        The result is the value of the last line when it is an expression, else the variable ``result``.
        Geometry helpers are preloaded: {helpers}

        Args:
            code: Python source, e.g. "import numpy as np\\nd = np.linalg.norm(a - b)\\nd".
            variables: values made available to the code by name, e.g. {"a": "$obj_center"}.
        """
        return self._run("exec", code, variables, "last_exec_result")

    @tool_method(name="eval", timeout_s=60.0)
    def eval(self, expression: str, variables: dict | None = None) -> ToolOutput:
        """Evaluate a single Python expression (math and numpy available as math, np).

        Geometry helpers are preloaded: {helpers}

        Args:
            expression: one expression, e.g. "math.dist(a, b) * 100".
            variables: values made available to the expression by name.
        """
        return self._run("eval", expression, variables, "last_eval_result")

    def _run(self, mode: str, code: Any, variables: Any, variable_name: str) -> ToolOutput:
        what = "code" if mode == "exec" else "expression"
        if not isinstance(code, str):
            return error_output(
                ErrorKind.BAD_ARGUMENTS, f"{what} must be a string of Python, got {type(code).__name__}"
            )
        if not code.strip():
            return error_output(ErrorKind.BAD_ARGUMENTS, f"{what} is empty; pass Python source to run")
        if len(code) > self.max_code_chars:
            return error_output(
                ErrorKind.BAD_ARGUMENTS,
                f"{what} has {len(code)} characters; at most {self.max_code_chars} are accepted",
            )
        prepared, problem = _prepare_variables(variables)
        if problem:
            return error_output(ErrorKind.BAD_ARGUMENTS, problem)
        started = time.perf_counter()
        reply = self.backend.run(mode, code, prepared)
        metadata = {
            "status": reply.get("status"),
            "sandbox_layers": reply.get("layers", []),
            "elapsed_s": time.perf_counter() - started,
        }
        stdout, stderr = reply.get("stdout", ""), reply.get("stderr", "")
        if reply.get("status") != "ok":
            text = f"{what} failed: {stderr}"
            if stdout:
                text += f"\nstdout before the failure:\n{_shorten(stdout)}"
            output = error_output(
                ErrorKind.INVALID_VALUE
                if reply.get("status") in ("rejected", "syntax_error")
                else ErrorKind.TOOL_EXCEPTION,
                text,
                **metadata,
            )
            output.value = (None, stdout, stderr)
            return output
        result = sandbox.decode(reply.get("result"))
        lines = [f"Result: {_shorten(_render(result))}"]
        lines.append(f"stdout:\n{_shorten(stdout)}" if stdout else "stdout: (empty)")
        lines.append(f"stderr:\n{_shorten(stderr)}" if stderr else "stderr: (empty)")
        stored = {}
        if result is not None and self.store_variables:
            stored[variable_name] = result
            lines.append(f"The result is stored as ${variable_name}.")
        return ToolOutput(
            value=(result, stdout, stderr), text="\n".join(lines), variables=stored, metadata=metadata
        )

    def close(self) -> None:
        """Stop the worker process (it restarts on the next call)."""
        self.backend.close()


# The helper list in the two methods' descriptions comes from the functions that run (one source of truth).
for _method in (CodeExecutor.exec, CodeExecutor.eval):
    _method.__doc__ = _method.__doc__.replace("{helpers}", " ".join(helpers_summary().splitlines()))


def _render(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=4, threshold=50) + f" (array {value.dtype} {value.shape})"
    if isinstance(value, float):
        return f"{value:.6g}"
    return repr(value)
