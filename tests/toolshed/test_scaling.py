"""Caching, batching, fair queueing and autoscaling."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

TESTING = "spacetools.toolshed.testing"


@pytest.fixture(scope="module")
def aux_toolshed(ray_cluster):
    from spacetools.toolshed import serve

    shed = serve(
        {
            "toolshed": {"name": "test-aux", "cache_max_bytes": 1_500_000, "session_ttl_s": 2.0},
            "tools": {
                "elastic": {
                    "class": f"{TESTING}:Flaky",
                    "autoscale": {"min_actors": 1, "max_actors": 3, "idle_s": 1.0, "interval_s": 0.1},
                },
                "counter": {"class": f"{TESTING}:CountingSquare", "init": {"delay_s": 0.0}},
            },
        },
        detached=False,
        replace=True,
    )
    yield shed
    shed.stop()


def test_identical_calls_execute_once(toolshed):
    async def run():
        sessions = [await toolshed.create_session() for _ in range(5)]
        first = await asyncio.gather(*[toolshed.call("counter.square", session=s, x=3.0) for s in sessions])
        second = await toolshed.call("counter.square", session=sessions[0], x=3.0)
        other = await toolshed.call("counter.square", x=4.0)
        count = await toolshed.call("counter.count")
        return first, second, other, count

    first, second, other, count = asyncio.run(run())
    assert {o.value["square"] for o in first} == {9.0}
    assert sum(not o.metadata["cached"] for o in first) == 1  # one execution, four coalesced
    assert second.metadata["cached"] and second.value["executions"] == first[0].value["executions"]
    assert other.value["square"] == 16.0 and not other.metadata["cached"]
    assert count.value == 2
    status = toolshed.status()["tools"]["counter"]
    assert status["cache_hits"] >= 1 and status["coalesced"] >= 4


def test_cache_keys_by_content_of_references(toolshed, scene_image):
    # Two sessions holding equal images share the depth estimate; a different image does not.
    a = toolshed.create_session_sync(images=[scene_image])
    b = toolshed.create_session_sync(images=[scene_image.copy()])
    c = toolshed.create_session_sync(images=[scene_image.rotate(180)])
    first = toolshed.call_sync("depth.estimate_depth", session=a, image=0)
    second = toolshed.call_sync("depth.estimate_depth", session=b, image=0)
    third = toolshed.call_sync("depth.estimate_depth", session=c, image=0)
    assert second.metadata["cached"] and not third.metadata["cached"]
    # Downstream calls on a cached variable hit the cache as well (digests follow provenance).
    x = toolshed.call_sync("image_ops.index_at", session=a, data="$depth_map", x=0.1, y=0.2)
    y = toolshed.call_sync("image_ops.index_at", session=b, data="$depth_map", x=0.1, y=0.2)
    assert y.metadata["cached"] and x.value == y.value
    assert first.get_value()["depth_map"].shape == (480, 640)
    for session in (a, b, c):
        toolshed.release_session_sync(session)


def test_cache_is_bounded_by_bytes(aux_toolshed):
    arrays = [np.full((350, 350), i, np.float64) for i in range(3)]  # ~1 MB of output each
    session = aux_toolshed.create_session_sync()
    runs = [
        aux_toolshed.call_sync("counter.square_array", session=session, data=arrays[i]).value
        for i in (0, 1, 0)
    ]
    assert runs == [1, 2, 3], "the first result should have been evicted by the second"
    cache = aux_toolshed.status()["cache"]
    assert cache["bytes"] <= cache["max_bytes"] and cache["evictions"] >= 1
    assert aux_toolshed.get_variable_sync(session, "squared")[0, 0] == 0.0


def test_batchable_calls_are_grouped(toolshed):
    async def run():
        full = await asyncio.gather(*[toolshed.call("batcher.square", x=float(i)) for i in range(8)])
        partial = await asyncio.gather(*[toolshed.call("batcher.square", x=float(i)) for i in range(3)])
        return full, partial

    full, partial = asyncio.run(run())
    assert [o.value["square"] for o in full] == [float(i * i) for i in range(8)]
    assert {o.value["batch"] for o in full} == {8} and len({o.value["invocation"] for o in full}) == 1
    assert {o.value["batch"] for o in partial} == {3}
    assert toolshed.status()["tools"]["batcher"]["batches"] == {8: 1, 3: 1}


def test_fair_queueing_across_sessions(toolshed):
    # One session floods the single actor; a second session's call is served after at most one of them.
    async def run():
        flood = [
            asyncio.ensure_future(toolshed.call("single.sleep", session="flood", seconds=0.1))
            for _ in range(8)
        ]
        await asyncio.sleep(0.05)
        started = time.perf_counter()
        polite = await toolshed.call("single.sleep", session="polite", seconds=0.0)
        waited = time.perf_counter() - started
        await asyncio.gather(*flood)
        return waited, polite

    waited, polite = asyncio.run(run())
    assert not polite.error
    assert waited < 0.45, f"the second session waited {waited:.2f}s behind the flood"


def test_autoscaling_adds_and_removes_actors(aux_toolshed):
    async def run():
        # 12 s of work for one actor: under load an added actor can take several seconds to start, and it must
        # still find calls queued when it does
        return await asyncio.gather(*[aux_toolshed.call("elastic.sleep", seconds=1.0) for _ in range(12)])

    outputs = asyncio.run(run())  # not timed: how much sooner they end depends on the load (actor start-up)
    assert all(not o.error for o in outputs)
    status = aux_toolshed.status()["tools"]["elastic"]
    # The pool may already have scaled an actor that finished early back down (idle_s is 1 s), so read the
    # peak from the scale events rather than the current target.
    assert max(e[2] for e in status["scale_events"]) == 3 and len({o.value for o in outputs}) >= 2, status
    deadline = time.time() + 15
    while time.time() < deadline and aux_toolshed.status()["tools"]["elastic"]["num_actors"] > 1:
        time.sleep(0.2)
    status = aux_toolshed.status()["tools"]["elastic"]
    assert status["num_actors"] == 1 and status["target"] == 1
    ups = [e for e in status["scale_events"] if e[2] > e[1]]
    downs = [e for e in status["scale_events"] if e[2] < e[1]]
    assert ups and len(downs) >= 2


def test_idle_sessions_expire(aux_toolshed):
    session = aux_toolshed.create_session_sync(images=[np.zeros((300, 300, 3), np.uint8)])
    assert aux_toolshed.describe_session(session) is not None
    deadline = time.time() + 10
    while time.time() < deadline and aux_toolshed.describe_session(session) is not None:
        time.sleep(0.25)
    assert aux_toolshed.describe_session(session) is None
