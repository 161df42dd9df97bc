"""Every failure comes back as an error ToolOutput; the pool keeps serving through crashes."""

from __future__ import annotations

import asyncio
import os
import pickle
import signal
import time

import pytest


def test_unknown_tool_and_method(toolshed):
    out = toolshed.call_sync("nosuch.method")
    assert out.error and out.error_kind == "unknown_tool" and "available tools:" in out.text
    out = toolshed.call_sync("echo.nosuch")
    assert out.error and out.error_kind == "unknown_method" and "echo.echo" in out.text


def test_bad_arguments_show_signature(toolshed):
    out = toolshed.call_sync("echo.add", a="one", b=2)
    assert out.error and out.error_kind == "bad_arguments"
    assert "Expected: echo.add(a: number, b: number)" in out.text
    out = toolshed.call_sync("echo.add", a=1)
    assert out.error and "missing required argument 'b'" in out.text
    out = toolshed.call_with_sync("echo.add", {"a": 1, "b": 2, "c": 3})
    assert out.error and "unexpected argument(s) 'c'" in out.text
    assert out.render_text().startswith("Error: ")


def test_out_of_range_and_exception(toolshed):
    out = toolshed.call_sync("echo.echo", text="x", repeat=-1)
    assert out.error and out.error_kind == "invalid_value" and "repeat must be >= 0" in out.text
    assert "Expected: echo.echo(text: string, repeat: integer = 1)" in out.text
    out = toolshed.call_sync("flaky.fail", message="kaput")
    assert out.error and out.error_kind == "tool_exception" and "RuntimeError: kaput" in out.text


def test_timeout(toolshed):
    started = time.perf_counter()
    out = toolshed.call_sync("flaky.sleep", seconds=1.5, timeout_s=0.3)
    assert out.error and out.error_kind == "timeout" and "0.3 s" in out.text
    assert time.perf_counter() - started < 1.2


def _busy_pid(toolshed, tool: str, timeout: float = 5.0) -> int:
    deadline = time.time() + timeout
    while time.time() < deadline:
        busy = [a["pid"] for a in toolshed.status()["tools"][tool]["actors"] if a["busy"]]
        if busy:
            return busy[0]
        time.sleep(0.02)
    raise AssertionError(f"no busy actor in {tool}")


def test_killed_actor_is_replaced_and_pool_keeps_serving(toolshed):
    async def run():
        victim = asyncio.ensure_future(toolshed.call("single.sleep", seconds=5.0))
        pid = await asyncio.get_running_loop().run_in_executor(None, _busy_pid, toolshed, "single")
        queued = [asyncio.ensure_future(toolshed.call("single.pid")) for _ in range(3)]
        others = [asyncio.ensure_future(toolshed.call("flaky.sleep", seconds=0.2)) for _ in range(4)]
        await asyncio.sleep(0.2)
        os.kill(pid, signal.SIGKILL)
        return pid, await victim, await asyncio.gather(*queued), await asyncio.gather(*others)

    pid, victim, queued, others = asyncio.run(run())
    assert victim.error and victim.error_kind == "actor_crashed" and "restarted" in victim.text
    # Calls queued behind the dead actor ran on its replacement; other pools were untouched.
    assert all(not q.error for q in queued) and {q.value for q in queued} != {pid}
    assert all(not o.error for o in others)
    status = toolshed.status()["tools"]["single"]
    assert status["num_actors"] == 1 and status["crashes"] >= 1


def test_crash_inside_tool(toolshed):
    out = toolshed.call_sync("flaky.crash")
    assert out.error and out.error_kind == "actor_crashed"
    outs = toolshed.call_many_sync([("flaky.pid", {}, None)] * 4)
    assert all(not o.error for o in outs)


@pytest.mark.parametrize("local_lane", [True, False], ids=["lane", "ray"])
def test_cancelled_queued_call_never_runs(toolshed, local_lane):
    from spacetools.toolshed import connect

    shed = connect(toolshed.name, local_lane=local_lane)

    async def run():
        blocker = asyncio.ensure_future(shed.call("single.sleep", seconds=2.0))
        deadline = time.monotonic() + 10
        # `before` once the blocker holds the actor: on a loaded machine its dispatch can outlast any fixed sleep,
        # and its own execution would then be counted after `before`
        while not any(a["busy"] for a in shed.status()["tools"]["single"]["actors"]) and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        before = shed.status()["tools"]["single"]
        assert any(a["busy"] for a in before["actors"]), "the blocker never reached the actor"
        queued = asyncio.ensure_future(shed.call("single.sleep", seconds=0.01))
        await asyncio.sleep(0.15)
        queued.cancel()
        await asyncio.sleep(0.15)
        dropped = shed.status()["tools"]["single"]  # out of the queue before the blocker ends
        await blocker
        await asyncio.sleep(0.3)
        return before, dropped, shed.status()["tools"]["single"]

    before, dropped, status = asyncio.run(run())
    assert dropped["queued"] == 0 and dropped["dropped"] == before["dropped"] + 1
    assert status["executions"] == before["executions"], "a cancelled queued call reached the actor"
    assert status["queued"] == 0


@pytest.mark.parametrize("local_lane", [True, False], ids=["lane", "ray"])
def test_lost_reply_becomes_a_timeout_error(ray_cluster, local_lane):
    """A frozen router never answers: a tool call still ends, at its limit plus the grace, as a timeout error, and a
    router method (a session, the status) raises ToolshedNoReply at the grace."""
    from spacetools.toolshed import ToolshedNoReply, connect
    from spacetools.toolshed.testing import served_toolshed

    config = {
        "toolshed": {"name": f"test-frozen-{local_lane}", "default_timeout_s": 2, "reply_grace_s": 0.5},
        "tools": {"echo": {"class": "spacetools.toolshed.testing:Echo"}},
    }
    with served_toolshed(config) as served:
        shed = connect(served.name, local_lane=local_lane)
        assert shed.call_sync("echo.add", a=1, b=2).value == 3  # connected, the router's limits learnt
        pid = served.status()["pid"]
        os.kill(pid, signal.SIGSTOP)
        try:
            started = time.perf_counter()
            out = asyncio.run(shed.call("echo.add", a=1, b=2, timeout_s=1.0))
            waited = time.perf_counter() - started
            many = shed.call_many_sync([("echo.add", {"a": 1, "b": 2}, None)] * 2)  # the router's 2 s + 0.5
            started = time.perf_counter()
            with pytest.raises(ToolshedNoReply, match="did not answer create_session within 0.5 s") as raised:
                asyncio.run(shed.create_session())
            with pytest.raises(ToolshedNoReply, match="status"):
                shed.status()
            session_wait = time.perf_counter() - started
        finally:
            os.kill(pid, signal.SIGCONT)
        assert out.error and out.error_kind == "timeout" and "no reply" in out.text and "1.5 s" in out.text
        assert 1.4 < waited < 10
        assert [o.error_kind for o in many] == ["timeout", "timeout"] and "2.5 s" in many[0].text
        assert 0.9 < session_wait < 10  # two router methods, each given up at the 0.5 s grace
        copied = pickle.loads(pickle.dumps(raised.value))  # e.g. out of a Ray task that made the call
        assert (copied.method, copied.waited_s, str(copied)) == ("create_session", 0.5, str(raised.value))
        assert shed.call_sync("echo.add", a=2, b=2).value == 4  # thawed, the router serves again
        assert shed.release_session_sync(shed.create_session_sync())
