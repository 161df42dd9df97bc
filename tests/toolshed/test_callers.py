"""Callers that go away: a killed client process has its queued calls dropped, never executed.

Same-node clients call over the local lane, whose connection is their lease; clients that call
through Ray renew a heartbeat lease. Both paths are exercised with a real subprocess that queues a
call behind a busy single-actor tool and is SIGKILLed.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

TESTING = "spacetools.toolshed.testing"

LEASE_CONFIG = {
    "toolshed": {"name": "test-lease", "client_lease_s": 1.0, "default_timeout_s": 60},
    "tools": {"single": {"class": f"{TESTING}:Flaky", "num_actors": 1}},
}

CHILD = textwrap.dedent(
    """
    import os, sys
    os.environ["RAY_AUTH_MODE"] = "disabled"
    from spacetools.toolshed import connect
    ts = connect(sys.argv[1], address=sys.argv[2], log_to_driver=False)
    ts.call_sync("single.pid")  # attached (and, on the lane, connected)
    print("ready", flush=True)
    sys.stdin.readline()
    print("calling", flush=True)
    ts.call_sync("single.record", tag=sys.argv[3])  # queued behind the parent's busy call
    print("returned", flush=True)
    """
)


@pytest.fixture(scope="module")
def lease_toolshed(ray_cluster):
    from spacetools.toolshed import serve

    shed = serve(LEASE_CONFIG, detached=False, replace=True)
    yield shed
    shed.stop()


def _wait_for(predicate, timeout: float, what: str) -> float:
    started = time.monotonic()
    while time.monotonic() - started < timeout:
        if predicate():
            return time.monotonic() - started
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _kill_queued_caller(shed, ray_cluster, *, lane: bool, busy_s: float) -> dict:
    """A child queues ``single.record`` behind our busy call, is SIGKILLed; report what the router did."""
    tag = f"child-{os.getpid()}-{time.time_ns()}"
    environment = dict(os.environ, SPACETOOLS_TOOLSHED_LANE="1" if lane else "0")
    address = ray_cluster.get_runtime_context().gcs_address
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, shed.name, address, tag],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=environment,
    )
    try:
        assert child.stdout.readline().strip() == "ready", "the child could not attach"

        def single() -> dict:
            return shed.status()["tools"]["single"]

        before = single()
        blocker = threading.Thread(target=shed.call_sync, args=("single.sleep",), kwargs={"seconds": busy_s})
        blocker.start()
        _wait_for(lambda: any(a["busy"] for a in single()["actors"]), 10, "the busy call to start")
        child.stdin.write("go\n")
        child.stdin.flush()
        assert child.stdout.readline().strip() == "calling"
        _wait_for(lambda: single()["queued"] == 1, 10, "the child's call to be queued")
        killed_at = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
        drop_s = _wait_for(
            lambda: single()["queued"] == 0, busy_s, "the dead caller's call to leave the queue"
        )
        still_busy = any(a["busy"] for a in single()["actors"])
        blocker.join(timeout=busy_s + 30)
        assert not blocker.is_alive()
        time.sleep(0.3)
        after = single()
        return {
            "recorded": shed.call_sync("single.recorded").value,
            "tag": tag,
            "drop_s": drop_s,
            "since_kill_s": time.monotonic() - killed_at,
            "still_busy_when_dropped": still_busy,
            "executions": after["executions"] - before["executions"],
            "dropped": after["dropped"] - before["dropped"],
            "queued": after["queued"],
            "clients": shed.status()["clients"],
        }
    finally:
        if child.poll() is None:
            child.kill()


def test_killed_lane_client_has_its_queued_call_dropped(toolshed, ray_cluster):
    report = _kill_queued_caller(toolshed, ray_cluster, lane=True, busy_s=3.0)
    assert report["tag"] not in report["recorded"], "the dead caller's queued call ran"
    # The closed connection dropped the call at once, while the blocker still ran.
    assert report["still_busy_when_dropped"] and report["drop_s"] < 2.0
    assert report["dropped"] == 1 and report["queued"] == 0
    assert report["executions"] == 1  # the blocker, nothing else
    assert report["clients"]["gone"]["lane"] >= 1


def test_killed_ray_client_is_dropped_when_its_lease_lapses(lease_toolshed, ray_cluster):
    report = _kill_queued_caller(lease_toolshed, ray_cluster, lane=False, busy_s=4.0)
    assert report["tag"] not in report["recorded"], "the dead caller's queued call ran"
    # No heartbeat for the 1 s lease: dropped within about a lease, while the blocker still ran.
    assert report["still_busy_when_dropped"] and report["drop_s"] < 3.5
    assert report["dropped"] == 1 and report["queued"] == 0
    assert report["executions"] == 1
    assert report["clients"]["gone"]["ray"] >= 1


def test_live_ray_client_keeps_its_queued_call_past_the_lease(lease_toolshed):
    """Heartbeats renew the 1 s lease: a call queued for ~2.5 s still runs and returns."""
    from spacetools.toolshed import connect

    shed = connect(lease_toolshed.name, local_lane=False)

    async def run():
        blocker = asyncio.ensure_future(shed.call("single.sleep", seconds=2.5))
        await asyncio.sleep(0.3)
        queued = await shed.call("single.record", tag="live")
        return await blocker, queued

    blocker, queued = asyncio.run(run())
    assert not blocker.error and not queued.error, queued.text
    assert queued.value[-1] == "live" and queued.metadata["queue_ms"] > 1500


def test_lane_and_ray_calls_agree(toolshed, scene_image):
    """Same results over the lane and over Ray; results holding references arrive via a parked fetch."""
    from spacetools.toolshed import connect

    lane, ray_path = connect(toolshed.name, local_lane=True), connect(toolshed.name, local_lane=False)
    results = {}
    for label, shed in (("lane", lane), ("ray", ray_path)):
        before = toolshed.status()["clients"]["lane_calls"]
        session = shed.create_session_sync(images=[scene_image])
        depth = shed.call_sync("depth.estimate_depth", session=session, image=0)
        value = shed.call_sync("image_ops.index_at", session=session, data="$depth_map", x=0.5, y=0.5)
        echo = asyncio.run(shed.call("echo.echo", text="ab", repeat=2))
        assert not depth.error and not value.error and not echo.error
        results[label] = (depth.images[0].size, depth.get_value()["depth_map"].shape, value.value, echo.value)
        results[label + "_lane_calls"] = toolshed.status()["clients"]["lane_calls"] - before
        assert toolshed.status()["clients"]["parked"] == 0  # every parked result was fetched
        shed.release_session_sync(session)
    assert results["lane"] == results["ray"]
    assert results["lane"][:2] == ((640, 480), (480, 640)) and results["lane"][3] == "abab"
    assert results["lane_lane_calls"] == 3 and results["ray_lane_calls"] == 0


def test_lane_refuses_ray_references(ray_cluster):
    """References never cross the socket (Ray would pin them forever): the call goes through Ray."""
    from spacetools.toolshed.lane import HoldsReference, decode, encode
    from spacetools.toolshed.outputs import ToolOutput

    ref = ray_cluster.put(1)
    with pytest.raises(HoldsReference):
        encode({"nested": [ref]})
    with pytest.raises(HoldsReference):
        encode(ToolOutput(value=None, _value_ref=(ref, 0)))
    assert decode(encode(ToolOutput(value=3, text="three"))[4:]).value == 3
