"""A warm launcher: ``spacetools`` commands of a workflow run fork from one process that has imported torch.

Every ``spacetools`` job of a run spends ~6 s importing torch, transformers and the Qwen2.5-VL modelling code
before its first line of work: most of a smoke-profile job, and of a researcher's quick re-run. The launcher is a
small daemon (``spacetools launcher serve``) that imports them once and then, for each request on its Unix
socket, forks a child that runs the command. The client is the ``spacetools`` command itself: when
``$SPACETOOLS_LAUNCHER`` names a live launcher, :func:`forward` hands over its argv, environment, working
directory and its stdin/stdout/stderr (the file descriptors themselves, so the job's log gets the output), waits
for the child and exits with its status. Without a launcher, or when anything about the hand-over fails, the
command simply runs in its own process as before.

The child is a fresh job in every way that matters: its own process group, the client's environment, working
directory and file descriptors, default signal handlers, fresh random seeds (``random``, NumPy, torch), torch's
thread count from the client's ``OMP_NUM_THREADS``, and no logging handlers of the launcher. A request whose
environment differs from the launcher's in a variable that libraries read at import time (``HF_*``,
``TRANSFORMERS_*``, ``TORCH*``, ``CUDA_*``, ...) is refused and runs cold. A client that is killed (Snakemake
cancelling a job) closes its socket; the launcher then terminates the child's process group.

The launcher never initialises CUDA, so a child may. Accounting: the child's CPU time and peak RSS are not in the
client's process tree (where Snakemake's ``benchmark:`` looks), so the launcher appends them per job to its
usage file (``launcher.jsonl`` beside its log), which ``benchmarks/bench_workflow.py`` reads.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import selectors
import signal
import socket
import struct
import sys
import time
from pathlib import Path

from spacetools.processes import alive as _alive
from spacetools.processes import start_daemon, stop_process, wait_until_serving

__all__ = ["LAUNCHER_ENV", "PRELOAD", "close_workflow_launcher", "forward", "open_workflow_launcher", "serve",
           "socket_path_for", "start_launcher", "stop_launcher"]

logger = logging.getLogger(__name__)

#: The environment variable naming the launcher's socket (set by the workflow for its jobs).
LAUNCHER_ENV = "SPACETOOLS_LAUNCHER"
#: Imported once by the launcher (the ~6 s every job would otherwise pay). matplotlib: every training run plots its
#: curves (~0.5 s to import). Ray: every tool-using job attaches to the host's cluster (~0.4 s); importing it starts
#: no thread and no connection, so a forked job's ray.init() runs as in a fresh process.
PRELOAD = ("numpy", "PIL.Image", "torch", "transformers", "transformers.models.qwen2_5_vl.modeling_qwen2_5_vl",
           "pandas", "spacetools.policy", "spacetools.agent", "spacetools.eval.runner", "spacetools.train.grpo",
           "spacetools.train.sft", "matplotlib.pyplot", "ray")
#: Commands that never fork from the launcher (daemons, and the launcher itself).
NOT_FORWARDED = (("launcher",), ("toolshed", "host"), ("demo",))
#: Environment variables read at import time by the preloaded libraries: a request that differs runs cold.
IMPORT_TIME_PREFIXES = ("HF_", "HUGGINGFACE_", "TRANSFORMERS_", "TORCH", "PYTORCH_", "CUDA_", "NCCL_", "KMP_",
                        "MKL_CBWR", "LD_", "PYTHON", "TOKENIZERS_", "SAFETENSORS_", "MPL", "RAY_")
_HEADER = struct.Struct("!I")


def _import_environment(environment: dict) -> dict:
    return {k: v for k, v in environment.items() if k.startswith(IMPORT_TIME_PREFIXES)}


def _send(connection: socket.socket, message: dict, fds: list[int] | None = None) -> None:
    payload = json.dumps(message).encode()
    data = _HEADER.pack(len(payload)) + payload
    if fds:
        sent = socket.send_fds(connection, [data], fds)
        data = data[sent:]
    connection.sendall(data)


def _receive(connection: socket.socket, with_fds: int = 0, pending: bytearray | None = None
             ) -> tuple[dict | None, list[int]]:
    """One message (None at end of stream) and the file descriptors that came with its first bytes.

    ``pending`` holds bytes read past the message (the next one may arrive in the same read): pass the same
    buffer to every call on one connection.
    """
    pending = bytearray() if pending is None else pending
    fds: list[int] = []
    if with_fds and not pending:
        data, fds, _, _ = socket.recv_fds(connection, 65536, with_fds)
        if not data:
            return None, fds
        pending += data

    def fill(size: int) -> bool:
        while len(pending) < size:
            more = connection.recv(65536)
            if not more:
                return False
            pending.extend(more)
        return True

    if not fill(_HEADER.size):
        return None, fds
    (length,) = _HEADER.unpack(bytes(pending[:_HEADER.size]))
    if not fill(_HEADER.size + length):
        return None, fds
    message = json.loads(bytes(pending[_HEADER.size:_HEADER.size + length]))
    del pending[:_HEADER.size + length]
    return message, fds


# ---------------------------------------------------------------------------------------------------- client
def forward(argv: list[str], socket_path: str | None = None, connect_timeout_s: float = 2.0) -> int | None:
    """Run ``spacetools argv`` in a child of the launcher; its exit status, or None to run here instead."""
    socket_path = socket_path or os.environ.get(LAUNCHER_ENV)
    if not socket_path or any(tuple(argv[:len(prefix)]) == prefix for prefix in NOT_FORWARDED):
        return None
    if not argv or argv[0] in ("-h", "--help", "--version"):
        return None
    connection = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        connection.settimeout(connect_timeout_s)
        connection.connect(socket_path)
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        _send(connection, {"argv": list(argv), "env": dict(os.environ), "cwd": os.getcwd()}, [0, 1, 2])
        pending = bytearray()  # the exit message of a quick command may come in the same read as the pid
        reply, _ = _receive(connection, pending=pending)
    except (OSError, ValueError):
        connection.close()
        return None
    if not reply or "pid" not in reply:  # refused (e.g. an import-time variable differs): run here
        connection.close()
        return None
    connection.settimeout(None)

    def stop(number: int, _frame: object) -> None:  # the launcher sees the socket close and ends the child
        connection.close()
        os._exit(128 + number)

    for number in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(number, stop)
    try:
        reply, _ = _receive(connection, pending=pending)
    except OSError:
        reply = None
    connection.close()
    if not reply or "exit" not in reply:
        print("spacetools: the warm launcher ended before the command did", file=sys.stderr)
        return 1
    return int(reply["exit"])


# ---------------------------------------------------------------------------------------------------- server
def _child(request: dict, fds: list[int], closing: list) -> None:
    """In the forked child: become the client's job, run the command, exit with its status."""
    code = 1
    try:
        os.setpgid(0, 0)
        _die_with_parent()
        for handle in closing:
            with contextlib.suppress(OSError):
                handle.close()
        for number in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGCHLD, signal.SIGPIPE):
            signal.signal(number, signal.SIG_DFL)
        for target, fd in enumerate(fds[:3]):
            os.dup2(fd, target)
        for fd in fds:
            if fd > 2:
                os.close(fd)
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        sys.argv = ["spacetools", *request["argv"]]
        import io

        sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), line_buffering=os.isatty(1),
                                      write_through=os.isatty(1))
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), line_buffering=True)
        root = logging.getLogger()
        for handler in list(root.handlers):
            root.removeHandler(handler)
        _fresh_process_state(request["env"])
        from spacetools.cli import main

        try:
            code = int(main(list(request["argv"]), forward_to_launcher=False) or 0)
        except SystemExit as error:
            code = error.code if isinstance(error.code, int) else (0 if error.code is None else 1)
            if not isinstance(error.code, int) and error.code is not None:
                print(error.code, file=sys.stderr)
    except BaseException:  # noqa: BLE001 (the job's traceback goes to its own stderr)
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _die_with_parent() -> None:
    """Linux: SIGTERM this process when the launcher dies, so that no job outlives its client's answer."""
    with contextlib.suppress(Exception):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _fresh_process_state(environment: dict) -> None:
    """Random seeds as a new process would have them, and the job's thread count."""
    import random

    random.seed()
    if "numpy" in sys.modules:
        sys.modules["numpy"].random.seed()
    threads = environment.get("OMP_NUM_THREADS")
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        torch.seed()
        if threads and threads.isdigit() and int(threads) > 0:
            torch.set_num_threads(int(threads))
    if threads and threads.isdigit():
        with contextlib.suppress(Exception):
            from threadpoolctl import threadpool_limits

            threadpool_limits(int(threads))


def serve(socket_path: str | os.PathLike, *, watch_pid: int | None = None, preload: tuple[str, ...] = PRELOAD,
          usage_path: str | os.PathLike | None = None, poll_s: float = 0.2,
          startup_environment: dict | None = None) -> int:
    """Import ``preload``, then fork a child for every request on ``socket_path`` until SIGTERM or ``watch_pid``
    exits. Single-threaded (forking is only safe from a process with one thread of Python).

    ``startup_environment``: the environment before any import (default: now); requests are compared with it.
    """
    import importlib

    before = dict(startup_environment if startup_environment is not None else os.environ)
    # A CUDA driver initialised before fork() is unusable in the child: a device check during the imports must
    # ask NVML, never the driver (the child, with the job's environment, may then initialise CUDA itself).
    os.environ.setdefault("PYTORCH_NVML_BASED_CUDA_CHECK", "1")
    started = time.perf_counter()
    for name in preload:
        try:
            importlib.import_module(name)
        except Exception as error:  # noqa: BLE001 (a missing optional module only costs its jobs the import)
            logger.warning("launcher: could not preload %s (%s)", name, error)
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_initialized():
        logger.warning("launcher: CUDA was initialised while importing; forks could not use it, so not serving")
        return 1
    if "PYTORCH_NVML_BASED_CUDA_CHECK" not in before:
        del os.environ["PYTORCH_NVML_BASED_CUDA_CHECK"]
    logger.info("launcher: preloaded %d modules in %.1f s", len(preload), time.perf_counter() - started)
    environment = _import_environment(before)
    # What the imports themselves set (e.g. torch's TORCHINDUCTOR_CACHE_DIR): a cold process would have them too.
    set_by_imports = {k: v for k, v in os.environ.items() if before.get(k) != v}
    socket_path = Path(socket_path)
    socket_path.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileNotFoundError):
        socket_path.unlink()
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(socket_path))
    listener.listen(64)
    listener.setblocking(False)
    selector = selectors.DefaultSelector()
    selector.register(listener, selectors.EVENT_READ)
    children: dict[int, dict] = {}  # pid -> {"connection", "argv", "started"}
    stopping = []
    for number in (signal.SIGTERM, signal.SIGINT):
        signal.signal(number, lambda *_: stopping.append(True))
    usage = open(usage_path, "a") if usage_path else None  # noqa: SIM115 (held for the daemon's life)
    logger.info("launcher: serving on %s (pid %d)", socket_path, os.getpid())
    try:
        while not stopping:
            for key, _ in selector.select(timeout=poll_s):
                if key.fileobj is listener:
                    _accept(listener, selector, children, environment, set_by_imports)
                else:  # a client's socket became readable: it closed (cancelled or killed)
                    pid = next((p for p, c in children.items() if c["connection"] is key.fileobj), None)
                    selector.unregister(key.fileobj)
                    if pid is not None:
                        logger.info("launcher: client of %d (%s) went away; terminating it", pid,
                                    " ".join(children[pid]["argv"][:3]))
                        with contextlib.suppress(ProcessLookupError):
                            os.killpg(pid, signal.SIGTERM)
                        children[pid]["orphaned"] = True
            _reap(children, selector, usage)
            if watch_pid and not _alive(watch_pid):
                logger.info("launcher: process %d has exited; stopping", watch_pid)
                break
    finally:
        for pid in list(children):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGTERM)
        deadline = time.monotonic() + 10
        while children and time.monotonic() < deadline:
            _reap(children, selector, usage)
            time.sleep(0.1)
        for pid in list(children):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)
        listener.close()
        with contextlib.suppress(FileNotFoundError):
            socket_path.unlink()
        if usage:
            usage.close()
    return 0


def _accept(listener: socket.socket, selector: selectors.BaseSelector, children: dict, environment: dict,
            set_by_imports: dict) -> None:
    try:
        connection, _ = listener.accept()
    except BlockingIOError:
        return
    connection.setblocking(True)
    connection.settimeout(10.0)
    fds: list[int] = []
    try:
        request, fds = _receive(connection, with_fds=3)
        if request is None or len(fds) != 3:
            raise ValueError("incomplete request")
        differs = sorted(k for k in set(environment) | set(_import_environment(request["env"]))
                         if environment.get(k) != request["env"].get(k))
        if differs:
            logger.info("launcher: %s runs cold (import-time variables differ: %s)",
                        " ".join(request["argv"][:2]), ", ".join(differs))
            _send(connection, {"refused": f"import-time variables differ: {', '.join(differs)}"})
            raise ValueError("refused")
    except (OSError, ValueError, KeyError):
        for fd in fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        connection.close()
        return
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    closing = [listener, selector, *[c["connection"] for c in children.values()], connection]
    pid = os.fork()
    if pid == 0:
        request["env"] = {**request["env"], **set_by_imports}
        _child(request, fds, closing)  # never returns
    for fd in fds:
        os.close(fd)
    connection.settimeout(None)
    children[pid] = {"connection": connection, "argv": request["argv"], "started": time.time(),
                     "cwd": request["cwd"]}
    selector.register(connection, selectors.EVENT_READ)
    _send(connection, {"pid": pid})
    logger.info("launcher: %d runs %s", pid, " ".join(request["argv"][:4]))


def _reap(children: dict, selector: selectors.BaseSelector, usage: object) -> None:
    while children:
        try:
            pid, status, rusage = os.wait4(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        child = children.pop(pid, None)
        if child is None:
            continue
        code = os.waitstatus_to_exitcode(status)
        code = 128 - code if code < 0 else code  # killed by a signal: the shell's convention
        connection = child["connection"]
        with contextlib.suppress(KeyError, ValueError):
            selector.unregister(connection)
        with contextlib.suppress(OSError):
            _send(connection, {"exit": code})
        connection.close()
        record = {"pid": pid, "argv": child["argv"], "cwd": child["cwd"], "exit": code, "started": child["started"],
                  "wall_s": round(time.time() - child["started"], 3),
                  "cpu_s": round(rusage.ru_utime + rusage.ru_stime, 3),
                  "max_rss_mib": round(rusage.ru_maxrss / 1024, 1)}
        if usage is not None:
            usage.write(json.dumps(record) + "\n")
            usage.flush()
        logger.info("launcher: %d exited %d after %.1f s (%.1f CPU s)", pid, code, record["wall_s"], record["cpu_s"])


# ---------------------------------------------------------------------------------------------------- daemon
def socket_path_for(directory: str | os.PathLike) -> str:
    """An absolute socket path under ``directory`` (or in the temp dir when that would pass the ~100-byte limit
    of Unix socket names)."""
    path = Path(directory).resolve() / "launcher.sock"
    if len(str(path)) <= 100:
        return str(path)
    import hashlib
    import tempfile

    digest = hashlib.sha1(str(path).encode()).hexdigest()[:12]
    return str(Path(tempfile.gettempdir()) / f"spacetools-launcher-{digest}.sock")


def _answers(socket_path: str | os.PathLike) -> bool:
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.settimeout(1.0)
        probe.connect(str(socket_path))
        return True
    except OSError:
        return False
    finally:
        probe.close()


def start_launcher(socket_path: str | os.PathLike, *, watch_pid: int | None = None,
                   log_path: str | os.PathLike | None = None, timeout_s: float = 120.0, wait: bool = True) -> int:
    """Start the launcher daemon (its own session) and, with ``wait``, wait until it serves; returns its pid.

    Without ``wait`` the caller goes on while the launcher imports (~8 s): commands started before it serves
    simply run cold.
    """
    socket_path = Path(socket_path)
    socket_path.parent.mkdir(parents=True, exist_ok=True)
    stop_launcher(socket_path)  # one of an earlier run that is still up (its watched process lives on)
    command = [sys.executable, "-m", "spacetools.cli", "launcher", "serve", "--socket", str(socket_path)]
    if watch_pid:
        command += ["--watch-pid", str(watch_pid)]
    if log_path:
        command += ["--usage", str(Path(log_path).with_suffix(".jsonl"))]
    environment = dict(os.environ)
    environment.pop(LAUNCHER_ENV, None)
    process = start_daemon(command, log_path, environment)
    socket_path.with_suffix(".pid").write_text(str(process.pid))
    if not wait:
        return process.pid
    return wait_until_serving(process, lambda: process.pid if socket_path.exists() and _answers(socket_path) else None,
                              "launcher", log_path, timeout_s)


def stop_launcher(socket_path: str | os.PathLike, timeout_s: float = 30.0) -> bool:
    """Stop the launcher of ``socket_path`` (its running children are terminated). False when none ran."""
    pid_path = Path(socket_path).with_suffix(".pid")
    try:
        pid = int(pid_path.read_text())
    except (OSError, ValueError):
        return False
    pid_path.unlink(missing_ok=True)
    if pid <= 0 or not _alive(pid):
        return False
    stop_process(pid, timeout_s)
    return True


def open_workflow_launcher(socket_path: str | os.PathLike, log_path: str | os.PathLike | None = None) -> bool:
    """Start the launcher for a workflow run (the calling process is watched) and point its jobs at it.

    A launcher that cannot start is logged and skipped: every job then imports for itself.
    """
    if log_path:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    try:
        start_launcher(socket_path, watch_pid=os.getpid(), log_path=log_path, wait=False)
    except Exception as error:  # noqa: BLE001 (the workflow still runs, every job cold)
        logger.warning("no warm launcher for this run (%s); each job imports for itself", error)
        os.environ.pop(LAUNCHER_ENV, None)
        return False
    os.environ[LAUNCHER_ENV] = str(socket_path)
    logger.info("spacetools jobs fork from the warm launcher at %s", socket_path)
    return True


def close_workflow_launcher(socket_path: str | os.PathLike) -> bool:
    """Stop the workflow's launcher."""
    os.environ.pop(LAUNCHER_ENV, None)
    return stop_launcher(socket_path)
