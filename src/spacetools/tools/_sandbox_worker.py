"""The code executor's worker: a long-lived "zygote" that forks one jailed child per request.

Run as a script (``python -I _sandbox_worker.py``) so it imports nothing of ours. The zygote imports
numpy once; each request forks a child that drops privileges, sets rlimits, installs a seccomp
filter (no open/socket/fork/exec/kill), then runs the checked code. Only JSON crosses back.
Protocol on stdin/stdout: 4-byte big-endian length + JSON payload, one reply per request.
"""

from __future__ import annotations

import ast
import base64
import ctypes
import io
import json
import math
import os
import resource
import select
import signal
import struct
import sys
import time

ALLOWED_IMPORTS = {"math", "numpy", "numpy.linalg", "numpy.fft", "numpy.random"}
NUMPY_SUBMODULES = {"linalg", "fft", "random"}
# Attribute names that reach files, raw memory, pickles or interpreter internals.
DENIED_ATTRIBUTES = {
    "load",
    "loads",
    "save",
    "savez",
    "savez_compressed",
    "fromfile",
    "tofile",
    "loadtxt",
    "savetxt",
    "genfromtxt",
    "fromregex",
    "memmap",
    "open_memmap",
    "ctypeslib",
    "ctypes",
    "lib",
    "f2py",
    "testing",
    "distutils",
    "DataSource",
    "dump",
    "dumps",
    "show_config",
    "show_runtime",
    "format",
    "format_map",
    "mro",
    "get_include",
    "info",
    "source",
    "lookfor",
    "byte_bounds",
    "setbufsize",
    "seterrcall",
    "char",
    "rec",
    "ma",
    "polynomial",
    "typing",
    "exceptions",
    "dtypes",
    "emath",
    "strings",
    "matlib",
}
DENIED_PREFIXES = ("_", "gi_", "cr_", "ag_", "f_", "tb_", "co_", "func_", "im_")
SAFE_BUILTINS = [
    "abs",
    "all",
    "any",
    "ascii",
    "bin",
    "bool",
    "bytes",
    "callable",
    "chr",
    "complex",
    "dict",
    "divmod",
    "enumerate",
    "filter",
    "float",
    "frozenset",
    "hash",
    "hex",
    "int",
    "isinstance",
    "issubclass",
    "iter",
    "len",
    "list",
    "map",
    "max",
    "min",
    "next",
    "oct",
    "ord",
    "pow",
    "range",
    "repr",
    "reversed",
    "round",
    "set",
    "slice",
    "sorted",
    "str",
    "sum",
    "tuple",
    "zip",
    "True",
    "False",
    "None",
    "ArithmeticError",
    "AssertionError",
    "AttributeError",
    "Exception",
    "IndexError",
    "KeyError",
    "LookupError",
    "NameError",
    "OverflowError",
    "RuntimeError",
    "StopIteration",
    "TypeError",
    "ValueError",
    "ZeroDivisionError",
    "MemoryError",
    "NotImplementedError",
]
ARRAY_KINDS = set("biufc")


class CodeRejected(Exception):
    """The code uses a construct outside the sandbox's language subset."""


def check_code(tree: ast.AST) -> None:
    """Reject imports beyond math/numpy and attribute or names that reach interpreter internals."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name not in ALLOWED_IMPORTS:
                    raise CodeRejected(
                        f"import of {alias.name!r} is not allowed; only math and numpy can be imported"
                    )
        elif isinstance(node, ast.ImportFrom):
            if node.level or node.module not in ALLOWED_IMPORTS:
                raise CodeRejected(
                    f"import from {node.module!r} is not allowed; only math and numpy can be imported"
                )
            for alias in node.names:
                if alias.name == "*" or alias.name.startswith("_") or alias.name in DENIED_ATTRIBUTES:
                    raise CodeRejected(f"'from {node.module} import {alias.name}' is not allowed")
        elif isinstance(node, ast.Attribute):
            if node.attr.startswith(DENIED_PREFIXES) or node.attr in DENIED_ATTRIBUTES:
                hint = " (use f-strings)" if node.attr in ("format", "format_map") else ""
                raise CodeRejected(f"attribute '.{node.attr}' is not allowed in the sandbox{hint}")
        elif isinstance(node, ast.Name) and node.id.startswith("__"):
            raise CodeRejected(f"name {node.id!r} is not allowed in the sandbox")
        elif isinstance(node, (ast.Global, ast.Nonlocal)):
            raise CodeRejected("global/nonlocal statements are not allowed in the sandbox")


class SafeModule:
    """A read-only view of an allowed module that hides submodules outside the allow-list."""

    __slots__ = ("_module", "_prefix")

    def __init__(self, module, prefix):
        object.__setattr__(self, "_module", module)
        object.__setattr__(self, "_prefix", prefix)

    def __getattr__(self, name):
        if name.startswith("_") or name in DENIED_ATTRIBUTES:
            raise AttributeError(f"{self._prefix}.{name} is not available in the sandbox")
        value = getattr(self._module, name)
        if type(value).__name__ == "module":
            if self._prefix == "numpy" and name in NUMPY_SUBMODULES:
                return SafeModule(value, f"numpy.{name}")
            raise AttributeError(f"{self._prefix}.{name} is not available in the sandbox")
        return value

    def __setattr__(self, name, value):
        raise AttributeError("sandbox modules are read-only")

    def __dir__(self):
        return [n for n in dir(self._module) if not n.startswith("_") and n not in DENIED_ATTRIBUTES]

    def __repr__(self):
        return f"<module {self._prefix!r} (sandboxed)>"


# ---------------------------------------------------------------- value codec (JSON only, no pickle)


def encode(value, depth=0):
    """A JSON-safe form of a result; arrays become tagged base64 blobs, unknown objects their repr."""
    import numpy as np

    if depth > 20:
        raise ValueError("value nested more than 20 levels deep")
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return value if value.bit_length() < 4000 else {"__repr__": f"<int with {value.bit_length()} bits>"}
    if isinstance(value, float):
        return value if math.isfinite(value) else {"__float__": repr(value)}
    if isinstance(value, complex):
        return {"__complex__": [value.real, value.imag]}
    if isinstance(value, np.generic):
        return encode(value.item(), depth + 1)
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in ARRAY_KINDS:
            return {"__repr__": repr(value)[:2000]}
        data = np.ascontiguousarray(value)
        return {
            "__ndarray__": base64.b64encode(data.tobytes()).decode("ascii"),
            "dtype": data.dtype.str,
            "shape": list(data.shape),
        }
    if isinstance(value, (list, tuple)):
        items = [encode(v, depth + 1) for v in value]
        return items if isinstance(value, list) else {"__tuple__": items}
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {"__dict__": {k: encode(v, depth + 1) for k, v in value.items()}}
    return {"__repr__": repr(value)[:2000]}


def decode(value):
    import numpy as np

    if isinstance(value, list):
        return [decode(v) for v in value]
    if not isinstance(value, dict):
        return value
    if "__ndarray__" in value:
        dtype = np.dtype(value["dtype"])
        if dtype.kind not in ARRAY_KINDS:
            raise ValueError(f"array dtype {dtype} is not numeric")
        return (
            np.frombuffer(base64.b64decode(value["__ndarray__"]), dtype=dtype).reshape(value["shape"]).copy()
        )
    if "__tuple__" in value:
        return tuple(decode(v) for v in value["__tuple__"])
    if "__dict__" in value:
        return {k: decode(v) for k, v in value["__dict__"].items()}
    if "__complex__" in value:
        return complex(*value["__complex__"])
    if "__float__" in value:
        return float(value["__float__"])
    if "__repr__" in value:
        return value["__repr__"]
    raise ValueError(f"unknown encoded value with keys {sorted(value)}")


# ---------------------------------------------------------------- jail

AUDIT_ARCH_X86_64 = 0xC000003E
# x86_64 syscall numbers the child may not make: files, sockets, processes, signals to others, ptrace.
DENIED_SYSCALLS_X86_64 = {
    "open": 2,
    "openat": 257,
    "openat2": 437,
    "creat": 85,
    "socket": 41,
    "socketpair": 53,
    "connect": 42,
    "bind": 49,
    "listen": 50,
    "accept": 43,
    "accept4": 288,
    "fork": 57,
    "vfork": 58,
    "clone": 56,
    "clone3": 435,
    "execve": 59,
    "execveat": 322,
    "kill": 62,
    "tkill": 200,
    "tgkill": 234,
    "ptrace": 101,
    "unlink": 87,
    "unlinkat": 263,
    "rename": 82,
    "renameat": 264,
    "renameat2": 316,
    "mkdir": 83,
    "mkdirat": 258,
    "rmdir": 84,
    "chmod": 90,
    "fchmodat": 268,
    "chown": 92,
    "link": 86,
    "linkat": 265,
    "symlink": 88,
    "symlinkat": 266,
    "truncate": 76,
    "mount": 165,
    "umount2": 166,
    "chroot": 161,
    "process_vm_writev": 311,
    "process_vm_readv": 310,
    "memfd_create": 319,
    "io_uring_setup": 425,
    "bpf": 321,
    "personality": 135,
    "setuid": 105,
    "setgid": 106,
    "setreuid": 113,
    "setresuid": 117,
    "unshare": 272,
    "setns": 308,
    "pidfd_open": 434,
    "pidfd_send_signal": 424,
    "name_to_handle_at": 303,
    "open_by_handle_at": 304,
    "mknod": 133,
    "mknodat": 259,
    "keyctl": 250,
    "add_key": 248,
}


def _seccomp_program() -> bytes | None:
    """A classic-BPF seccomp filter returning EPERM for the denied syscalls (None off x86_64 Linux)."""
    if not sys.platform.startswith("linux") or os.uname().machine != "x86_64":
        return None
    ld_abs, jeq, jge, ret = 0x20, 0x15, 0x35, 0x06
    allow, kill, eperm = 0x7FFF0000, 0x80000000, 0x00050000 | 1
    numbers = sorted(set(DENIED_SYSCALLS_X86_64.values()))
    insns = [
        (ld_abs, 0, 0, 4),
        (jeq, 1, 0, AUDIT_ARCH_X86_64),
        (ret, 0, 0, kill),
        (ld_abs, 0, 0, 0),
        (jge, 0, 1, 0x40000000),
        (ret, 0, 0, kill),
    ]  # the x32 ABI is refused outright
    for index, number in enumerate(numbers):
        remaining = len(numbers) - index - 1
        insns.append((jeq, remaining + 1, 0, number))
    insns.append((ret, 0, 0, allow))
    insns.append((ret, 0, 0, eperm))
    return b"".join(struct.pack("HBBI", *i) for i in insns)


def _install_seccomp(program: bytes) -> bool:
    libc = ctypes.CDLL(None, use_errno=True)
    count = len(program) // 8
    buffer = ctypes.create_string_buffer(program, len(program))

    class SockFprog(ctypes.Structure):
        _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.c_void_p)]

    prog = SockFprog(count, ctypes.addressof(buffer))
    pr_set_no_new_privs, pr_set_seccomp, seccomp_mode_filter = 38, 22, 2
    if libc.prctl(pr_set_no_new_privs, 1, 0, 0, 0) != 0:
        return False
    return libc.prctl(pr_set_seccomp, seccomp_mode_filter, ctypes.byref(prog), 0, 0) == 0


def _jail(limits: dict, keep_fd: int, seccomp_program: bytes | None) -> list[str]:
    """Confine the current (child) process; returns the layers that took effect."""
    layers = []
    inherited_vm = _current_vm_bytes()  # measured before dropping privileges hides /proc/self
    devnull = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1, 2):
        os.dup2(devnull, fd)
    os.closerange(3, keep_fd)
    os.closerange(keep_fd + 1, 1 << 16)
    if os.getuid() == 0:
        try:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            layers.append("uid nobody")
        except OSError:
            pass
    cpu = max(1, int(math.ceil(limits["cpu_time_s"])))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
    address_space = limits["memory_bytes"] + inherited_vm
    resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
    resource.setrlimit(resource.RLIMIT_NPROC, (0, 0))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    resource.setrlimit(resource.RLIMIT_NOFILE, (keep_fd + 1, keep_fd + 1))
    layers.append("rlimits")
    if seccomp_program is not None and _install_seccomp(seccomp_program):
        layers.append("seccomp")
    return layers


def _current_vm_bytes() -> int:
    try:
        with open("/proc/self/statm") as handle:
            return int(handle.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


# ---------------------------------------------------------------- running code


class CappedWriter(io.TextIOBase):
    def __init__(self, limit: int):
        self.limit, self.parts, self.size, self.truncated = limit, [], 0, False

    def write(self, text):
        text = str(text)
        room = self.limit - self.size
        if room > 0:
            self.parts.append(text[:room])
        self.size += len(text)
        self.truncated = self.truncated or self.size > self.limit
        return len(text)

    def getvalue(self):
        tail = f"\n[output truncated at {self.limit} characters]" if self.truncated else ""
        return "".join(self.parts) + tail


_HELPERS: dict | None = None


def helpers() -> dict:
    """The geometry helpers of ``sandbox_helpers.py`` (loaded by path: this script imports nothing of ours).

    The zygote loads them before it forks, so a jailed child (which may not open files) inherits them.
    """
    global _HELPERS
    if _HELPERS is None:
        import importlib.util

        path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "sandbox_helpers.py")
        spec = importlib.util.spec_from_file_location("sandbox_helpers", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        _HELPERS = dict(module.HELPERS)
    return _HELPERS


def _namespace(variables: dict, stdout: CappedWriter) -> dict:
    import builtins

    import numpy

    modules = {"math": SafeModule(math, "math"), "numpy": SafeModule(numpy, "numpy")}
    for name in NUMPY_SUBMODULES:
        modules[f"numpy.{name}"] = SafeModule(getattr(numpy, name), f"numpy.{name}")

    def restricted_import(name, globals=None, locals=None, fromlist=(), level=0):
        if not level and name in ALLOWED_IMPORTS:
            return modules[name] if fromlist else modules[name.split(".")[0]]
        # numpy's C code imports its own helpers (e.g. numpy._core._methods) through the calling
        # frame's builtins; those are already loaded and are never handed to the user's code,
        # whose import statements were checked against ALLOWED_IMPORTS.
        if not level and name.startswith("numpy.") and name in sys.modules:
            return __import__(name, globals, locals, fromlist, level)
        raise ImportError(f"import of {name!r} is not allowed; only math and numpy can be imported")

    def sandbox_print(*args, sep=" ", end="\n", **_ignored):
        stdout.write(sep.join(str(a) for a in args) + end)

    safe = {name: getattr(builtins, name) for name in SAFE_BUILTINS}
    safe.update(__import__=restricted_import, print=sandbox_print)
    namespace = {
        "__builtins__": safe,
        "__name__": "sandbox",
        "math": modules["math"],
        "np": modules["numpy"],
        "numpy": modules["numpy"],
        **helpers(),
    }
    namespace.update(variables)
    return namespace


def run_code(request: dict) -> dict:
    """Check and run one request in the current process (the jailed child); returns the reply."""
    stdout = CappedWriter(request["max_output_chars"])
    mode = request["mode"]
    try:
        tree = ast.parse(request["code"], filename="<code>", mode="eval" if mode == "eval" else "exec")
        check_code(tree)
    except SyntaxError as error:
        return {
            "status": "syntax_error",
            "stderr": f"SyntaxError: {error.msg} (line {error.lineno})",
            "stdout": "",
        }
    except CodeRejected as error:
        return {"status": "rejected", "stderr": f"Rejected: {error}", "stdout": ""}
    namespace = _namespace(request["variables"], stdout)
    result = None
    try:
        if mode == "eval":
            result = eval(compile(tree, "<code>", "eval"), namespace)
        else:
            body, last = tree.body, None
            if body and isinstance(body[-1], ast.Expr):
                body, last = body[:-1], ast.Expression(body[-1].value)
            exec(compile(ast.Module(body=body, type_ignores=[]), "<code>", "exec"), namespace)
            if last is not None:
                result = eval(compile(last, "<code>", "eval"), namespace)
            else:
                result = namespace.get("result")
    except BaseException as error:  # the user's exception is the tool's output, not a crash
        line = ""
        trace = error.__traceback__
        while trace is not None:
            if trace.tb_frame.f_code.co_filename == "<code>":
                line = f" (line {trace.tb_lineno})"
            trace = trace.tb_next
        return {
            "status": "exception",
            "stdout": stdout.getvalue(),
            "stderr": f"{type(error).__name__}: {error}{line}",
        }
    try:
        encoded = encode(result)
    except Exception as error:
        return {
            "status": "exception",
            "stdout": stdout.getvalue(),
            "stderr": f"the result could not be returned: {error}",
        }
    return {"status": "ok", "result": encoded, "stdout": stdout.getvalue(), "stderr": ""}


def serve_one(request: dict, seccomp_program: bytes | None, runner=None) -> dict:
    """Fork a jailed child for one request, wait with a wall-time limit, return its reply.

    ``runner`` (default :func:`run_code`) is what the child runs; tests pass raw escape attempts to
    show that the OS layers hold even when the language checks are bypassed.
    """
    runner = runner or run_code
    read_fd, write_fd = os.pipe()
    started = time.monotonic()
    pid = os.fork()
    if pid == 0:
        try:
            os.close(read_fd)
            layers = _jail(request["limits"], write_fd, seccomp_program)
            request["variables"] = {k: decode(v) for k, v in request["variables"].items()}
            reply = runner(request)
            reply["layers"] = layers
            payload = json.dumps(reply).encode()
        except BaseException as error:
            payload = json.dumps(
                {"status": "exception", "stdout": "", "stderr": f"{type(error).__name__}: {error}"}
            ).encode()
        try:
            view = memoryview(payload)
            while view:
                view = view[os.write(write_fd, view) :]
        finally:
            os._exit(0)
    os.close(write_fd)
    chunks, size, limit = [], 0, request["max_reply_bytes"]
    deadline = started + request["limits"]["wall_time_s"]
    status = None
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            status = "timeout"
            break
        ready, _, _ = select.select([read_fd], [], [], remaining)
        if not ready:
            continue
        chunk = os.read(read_fd, 1 << 16)
        if not chunk:
            break
        chunks.append(chunk)
        size += len(chunk)
        if size > limit:
            status = "too_large"
            break
    os.close(read_fd)
    if status is not None:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    _, wait_status = os.waitpid(pid, 0)
    elapsed = time.monotonic() - started
    if status == "timeout":
        return {
            "status": "timeout",
            "stdout": "",
            "elapsed_s": elapsed,
            "stderr": f"wall time limit of {request['limits']['wall_time_s']} s exceeded",
        }
    if status == "too_large":
        return {
            "status": "too_large",
            "stdout": "",
            "elapsed_s": elapsed,
            "stderr": f"the reply exceeded {limit} bytes; return a smaller result",
        }
    if os.WIFSIGNALED(wait_status) and not chunks:
        number = os.WTERMSIG(wait_status)
        why = {
            signal.SIGXCPU: f"CPU time limit of {request['limits']['cpu_time_s']} s exceeded",
            signal.SIGKILL: "killed (CPU time or memory limit)",
            signal.SIGSEGV: "crashed (segmentation fault), probably out of memory",
        }.get(number, f"signal {number}")
        return {"status": "killed", "stdout": "", "stderr": why, "elapsed_s": elapsed}
    try:
        reply = json.loads(b"".join(chunks))
    except ValueError:
        return {
            "status": "exception",
            "stdout": "",
            "stderr": "the sandbox returned no readable reply",
            "elapsed_s": elapsed,
        }
    reply["elapsed_s"] = elapsed
    return reply


def _read_exact(stream, size: int) -> bytes | None:
    data = b""
    while len(data) < size:
        chunk = stream.read(size - len(data))
        if not chunk:
            return None
        data += chunk
    return data


def main() -> None:
    import numpy  # noqa: F401  (imported once here, inherited by every child)
    import numpy.fft  # noqa: F401
    import numpy.linalg  # noqa: F401
    import numpy.random  # noqa: F401

    helpers()
    program = _seccomp_program()
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    stdout.write(struct.pack(">I", 5) + b"ready")
    stdout.flush()
    while True:
        header = _read_exact(stdin, 4)
        if header is None:
            return
        body = _read_exact(stdin, struct.unpack(">I", header)[0])
        if body is None:
            return
        try:
            reply = serve_one(json.loads(body), program)
        except Exception as error:  # keep serving: a broken request gets an error reply
            reply = {"status": "exception", "stdout": "", "stderr": f"sandbox error: {error}"}
        payload = json.dumps(reply).encode()
        stdout.write(struct.pack(">I", len(payload)) + payload)
        stdout.flush()


if __name__ == "__main__":
    main()
