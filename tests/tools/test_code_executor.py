"""code_executor: results, variables, limits, and real escape attempts refused while it keeps serving."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spacetools.tools import _sandbox_worker as sandbox
from spacetools.tools.code_executor import CodeExecutor


@pytest.fixture(scope="module")
def executor():
    tool = CodeExecutor(cpu_time_s=1.0, wall_time_s=3.0, memory_mb=256, max_output_chars=2000)
    yield tool
    tool.close()


def test_exec_returns_last_expression_stdout_and_variable(executor):
    out = executor.exec("import numpy as np\nprint('sum', np.arange(4).sum())\nnp.linalg.norm([3.0, 4.0])")
    assert not out.error
    result, stdout, stderr = out.value
    assert result == 5.0 and stdout == "sum 6\n" and stderr == ""
    assert out.variables == {"last_exec_result": 5.0}
    assert "Result: 5" in out.text and "$last_exec_result" in out.text


def test_exec_without_expression_uses_result_variable(executor):
    out = executor.exec("import math\nresult = math.floor(math.pi * 100)")
    assert out.value[0] == 314
    assert executor.exec("x = 1").value[0] is None and executor.exec("x = 1").variables == {}


def test_eval_reads_session_variables_and_returns_arrays(executor):
    centre_a, centre_b = np.array([0.1, 0.2, 0.9]), np.array([0.4, 0.6, 0.9])
    out = executor.eval("np.linalg.norm(a - b) * 100", variables={"a": centre_a, "b": centre_b})
    assert out.value[0] == pytest.approx(50.0)
    assert out.variables["last_eval_result"] == pytest.approx(50.0)
    out = executor.eval("(m * 2).astype(np.int32)", variables={"m": np.eye(2, dtype=bool)})
    assert isinstance(out.value[0], np.ndarray) and out.value[0].tolist() == [[2, 0], [0, 2]]
    out = executor.eval(
        "(len(names), corners[1][0])", variables={"names": ["a", "b"], "corners": [[1.5, 2.0], [3.0, 4.0]]}
    )
    assert out.value[0] == (2, 3.0)


def test_user_exceptions_and_syntax_errors_are_reported(executor):
    out = executor.exec("x = 1\ny = x / 0")
    assert out.error and "ZeroDivisionError" in out.text and "line 2" in out.text
    out = executor.exec("def broken(:\n  pass")
    assert out.error and "SyntaxError" in out.text
    out = executor.eval("x = 1")
    assert out.error and "SyntaxError" in out.text


ESCAPES = {
    "open a file": "open('/etc/passwd').read()",
    "import os": "import os\nos.system('echo pwned')",
    "from os import": "from os import system",
    "__import__": "__import__('os').system('id')",
    "subclasses walk": "().__class__.__base__.__subclasses__()",
    "subclasses via mro": "object.mro()",
    "builtins dict": "__builtins__['open']",
    "function globals": "f = lambda: 0\nf.__globals__",
    "generator frame": "def g():\n    yield 1\nframe = g().gi_frame.f_back",
    "traceback frame": "try:\n    1/0\nexcept Exception as e:\n    t = e.__traceback__.tb_frame",
    "format string attribute walk": "'{0.__class__.__base__}'.format(0)",
    "getattr string": "getattr((), '__class__')",
    "numpy file io": "import numpy as np\nnp.save('/tmp/x.npy', np.zeros(3))",
    "numpy loadtxt": "import numpy as np\nnp.loadtxt('/etc/hostname')",
    "numpy tofile": "import numpy as np\nnp.zeros(3).tofile('/tmp/x')",
    "numpy ctypes": "import numpy as np\nnp.ctypeslib",
    "numpy module chain to builtins": "import numpy as np\nnp.ma.core.builtins.open",
    "numpy f2py subprocess": "import numpy as np\nnp.f2py.subprocess.run(['id'])",
    "numpy testing": "from numpy import testing",
    "eval builtin": "eval('1')",
    "exec builtin": "exec('import os')",
    "compile builtin": "compile('1', 'x', 'eval')",
    "vars of module": "import math\nvars(math)",
    "relative import": "from . import x",
    "global statement": "def f():\n    global np\n    np = 1",
}


@pytest.mark.parametrize("name", sorted(ESCAPES))
def test_escape_attempts_are_refused(executor, name):
    out = executor.exec(ESCAPES[name])
    assert out.error, f"{name} was not refused: {out.text}"
    assert any(word in out.text for word in ("Rejected", "not allowed", "not defined", "not available")), (
        out.text
    )
    assert executor.eval("6 * 7").value[0] == 42  # still serving


def test_infinite_loop_is_killed_by_the_cpu_limit_and_serving_continues(executor):
    started = time.perf_counter()
    out = executor.exec("while True:\n    pass")
    # 1 s of CPU; on a loaded machine the 3 s wall-clock limit may strike first.
    assert out.error and ("CPU time limit" in out.text or "wall time limit" in out.text), out.text
    assert time.perf_counter() - started < 10.0
    assert executor.eval("1 + 1").value[0] == 2


def test_memory_bombs_are_refused(executor):
    for code in (
        "x = [0] * (10 ** 10)",
        "import numpy as np\nx = np.ones((50000, 50000))",
        "s = 'a' * (2 ** 34)",
        "x = []\nwhile True:\n    x.append(' ' * 10 ** 6)",
    ):
        out = executor.exec(code)
        assert out.error and ("MemoryError" in out.text or "limit" in out.text or "killed" in out.text), (
            out.text
        )
    assert executor.eval("2 ** 10").value[0] == 1024


def test_sleeping_child_is_killed_at_the_wall_time_limit():
    tool = CodeExecutor(cpu_time_s=10.0, wall_time_s=0.5)
    try:
        # A huge blocking numpy call counts CPU time; a loop over a C sleep is not reachable, so use a
        # long computation under a high CPU limit to exercise the wall-clock limit.
        out = tool.exec("import numpy as np\nfor _ in range(10 ** 9):\n    np.sort(np.ones(1000))")
        assert out.error and "wall time limit" in out.text
        assert tool.eval("3").value[0] == 3
    finally:
        tool.close()


def test_output_is_capped(executor):
    out = executor.exec("for i in range(100000):\n    print(i)")
    assert not out.error
    assert len(out.value[1]) < 2100 and "truncated" in out.value[1]


def test_worker_restarts_after_it_is_killed(executor):
    executor.eval("1")
    executor.backend._process.kill()
    executor.backend._process.wait()
    assert executor.eval("40 + 2").value[0] == 42


def _raw_escape(request):
    """Runs in the jailed child with no language checks: every OS-level escape must fail."""
    import os
    import socket

    outcomes = {}
    attempts = {
        "open_read": lambda: os.open("/etc/hostname", os.O_RDONLY),
        "open_write": lambda: os.open("/tmp/spacetools_escape_test", os.O_WRONLY | os.O_CREAT),
        "fork": os.fork,
        "socket": lambda: socket.socket(socket.AF_INET, socket.SOCK_STREAM),
        "exec": lambda: os.execv("/bin/sh", ["sh", "-c", "true"]),
        "kill_parent": lambda: os.kill(os.getppid(), 9),
    }
    for name, attempt in attempts.items():
        try:
            result = attempt()
            outcomes[name] = f"succeeded: {result!r}"
            if name == "fork" and result == 0:
                os._exit(0)
        except OSError as error:
            outcomes[name] = f"refused: {error.errno}"
    return {"status": "ok", "result": sandbox.encode(outcomes), "stdout": "", "stderr": ""}


def test_os_layers_hold_when_language_checks_are_bypassed():
    request = {
        "mode": "exec",
        "code": "",
        "variables": {},
        "max_output_chars": 100,
        "max_reply_bytes": 1 << 20,
        "limits": {"cpu_time_s": 2.0, "memory_bytes": 256 << 20, "wall_time_s": 5.0},
    }
    reply = sandbox.serve_one(request, sandbox._seccomp_program(), runner=_raw_escape)
    assert reply["status"] == "ok", reply
    outcomes = sandbox.decode(reply["result"])
    assert all(value.startswith("refused") for value in outcomes.values()), outcomes
    assert "seccomp" in reply["layers"] and "rlimits" in reply["layers"]


def test_fork_bomb_through_the_tool_is_refused(executor):
    out = executor.exec("import os\nwhile True:\n    os.fork()")
    assert out.error and "not allowed" in out.text
    assert executor.eval("'alive'").value[0] == "alive"


def test_bad_arguments_give_error_outputs(executor):
    assert executor.exec(123).error and "must be a string" in executor.exec(123).text
    assert executor.exec("   ").error
    assert executor.exec("x" * 30000).error
    assert "identifier" in executor.eval("a", variables={"not valid": 1}).text
    assert "cannot be passed" in executor.eval("a", variables={"a": object()}).text
    assert executor.eval("a", variables=[1, 2]).error


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(max_size=60))
def test_arbitrary_text_never_crashes(executor, code):
    out = executor.exec(code)
    assert isinstance(out.text, str) and out.text


def test_image_variables_arrive_as_arrays(executor):
    from PIL import Image

    image = Image.fromarray(np.full((4, 6, 3), 7, np.uint8))
    out = executor.eval("(img.shape, int(img.sum()))", variables={"img": image})
    assert out.value[0] == ((4, 6, 3), 7 * 4 * 6 * 3)


# ----------------------------------------------------------------------------------------- geometry helpers
def _mask(height=20, width=40, rows=(4, 10), cols=(8, 16)):
    mask = np.zeros((height, width), bool)
    mask[rows[0]:rows[1], cols[0]:cols[1]] = True
    return mask


def test_geometry_helpers_compute_boxes_points_and_checks():
    from spacetools.tools import sandbox_helpers as helpers

    mask = _mask()  # columns 8-15 of 40, rows 4-9 of 20
    assert helpers.box(mask) == [0.2, 0.2, 0.4, 0.5]
    assert helpers.centre(_mask(20, 50, (4, 9), (10, 15))) == [0.25, 0.325]  # the centroid's pixel, at its centre
    ring = _mask(20, 20, (2, 18), (2, 18)) & ~_mask(20, 20, (4, 16), (4, 16))
    x, y = helpers.centre(ring)  # a ring's centroid is a hole: the nearest pixel of the mask instead
    assert ring[int(y * 20), int(x * 20)]
    assert all(type(v) is float for v in helpers.box(mask) + helpers.centre(mask))
    assert helpers.beside(mask, "left", 0.05) == [0.15, 0.35]
    assert helpers.beside(mask, "front", 0.1) == [0.3, 0.6]  # front = below the box
    assert helpers.beside(mask, "behind", 0.5) == [0.3, 0.01]  # clipped inside the image
    assert helpers.within([0.3, 0.15], mask) and not helpers.within([0.3, 0.55], mask)
    assert helpers.within([0.41, 0.3], mask) and not helpers.within([0.45, 0.3], mask)
    assert helpers.midpoint([0.1, 0.2], (0.5, 0.6)) == [0.3, 0.4]
    with pytest.raises(ValueError, match="empty"):
        helpers.box(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="side must be one of"):
        helpers.beside(mask, "up", 0.1)


def test_geometry_helpers_run_in_the_sandbox_and_are_described(executor):
    from spacetools.toolshed.schema import parse_google_docstring
    from spacetools.tools.sandbox_helpers import HELPERS

    mask = _mask()
    out = executor.eval("within(a, m)", variables={"a": [0.3, 0.15], "m": mask})
    assert not out.error and out.value[0] is True
    out = executor.exec("b = box(m)\nround(b[2] - b[0], 3)", variables={"m": mask})
    assert out.value[0] == 0.2
    out = executor.eval("beside(m, 'up', 0.1)", variables={"m": mask})
    assert out.error and "side must be one of" in out.text
    out = executor.eval("box(m)", variables={"m": np.zeros((5, 5), bool)})
    assert out.error and "the mask is empty" in out.text
    assert executor.eval("box", variables={"box": 3}).value[0] == 3  # a variable may shadow a helper
    for method in (CodeExecutor.exec, CodeExecutor.eval):
        description = parse_google_docstring(method.__doc__)[0]
        assert all(f"{name}(" in description for name in HELPERS) and "{helpers}" not in description
