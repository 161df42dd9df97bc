"""Serving on a real Ray cluster: calls, concurrency, other processes, sessions and variables."""

from __future__ import annotations

import asyncio
import pickle
import subprocess
import sys
import time

import numpy as np
import pytest


def test_sync_and_async_calls(toolshed):
    out = toolshed.call_sync("echo.echo", text="ab", repeat=3)
    assert not out.error and out.value == "ababab" and out.text == "ababab"
    out = asyncio.run(toolshed.call("echo__add", a=2, b=0.5))  # the identifier-safe name works too
    assert out.value == 2.5 and out.metadata["tool"] == "echo"


def test_many_concurrent_coroutines(toolshed):
    async def run():
        return await asyncio.gather(*[toolshed.call("echo.echo", text=str(i)) for i in range(300)])

    outputs = asyncio.run(run())
    assert [o.value for o in outputs] == [str(i) for i in range(300)]
    pids = {o.metadata["pid"] for o in outputs}
    assert len(pids) == 2  # both echo actors served


def test_three_actors_serve_in_parallel(toolshed, scene_image):
    session = toolshed.create_session_sync(images=[scene_image])

    async def run():
        started = time.perf_counter()
        outputs = await asyncio.gather(
            *[
                toolshed.call("pointer.detect_one", session=session, image=0, obj_name=f"object {i}")
                for i in range(6)
            ]
        )
        return outputs, time.perf_counter() - started

    outputs, elapsed = asyncio.run(run())
    assert all(not o.error for o in outputs)
    assert len({o.metadata["pid"] for o in outputs}) == 3  # all three actors served
    # Faster than one actor doing the six in turn (1.2 s); the speed-up itself is measured by `bench toolshed`.
    assert elapsed < 0.2 * 6, f"6 calls of 0.2 s on 3 actors took {elapsed:.2f}s"
    toolshed.release_session_sync(session)


def test_other_process_attaches_by_name(toolshed, ray_cluster):
    address = ray_cluster.get_runtime_context().gcs_address
    script = (
        "import os; os.environ['RAY_AUTH_MODE']='disabled'\n"
        "from spacetools.toolshed import connect\n"
        f"ts = connect('test-main', address={address!r}, log_to_driver=False)\n"
        "print(ts.call_sync('echo.add', a=40, b=2).value)\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().splitlines()[-1] == "42"


def test_variables_stay_in_object_store(toolshed, scene_image):
    session = toolshed.create_session_sync(images=[scene_image])
    depth = toolshed.call_sync("depth.estimate_depth", session=session, image=0)
    assert not depth.error and depth.variables["depth_map"] == "float32 array 480x640"
    assert depth.value is None and depth._value_ref is not None  # large raw value left behind
    assert depth.get_value()["depth_map"].shape == (480, 640)
    assert depth.image_indices == [1] and depth.images[0].size == (640, 480)
    # The prompt image was put by the client, the colour map stayed a worker output: both by reference.
    assert toolshed.describe_session(session)["image_kinds"] == ["ref", "bulk"]
    assert "$depth_map" in depth.render_text()

    cloud = toolshed.call_sync("pointcloud.random_cloud", session=session, num_points=1_000_000)
    held = toolshed.variable_refs(session)
    assert {"depth_map", "cloud"} <= set(held)  # both held as object references
    bounds = toolshed.call_sync("pointcloud.bounds", session=session, points="$cloud")
    assert not bounds.error and "1000000 points" in bounds.text
    # Only small headers crossed to this process: the 12 MB cloud did not.
    assert len(pickle.dumps(bounds)) < 5_000 and len(pickle.dumps(cloud)) < 5_000
    value = toolshed.call_sync("image_ops.index_at", session=session, data="$depth_map", x=0.5, y=0.5)
    expected = toolshed.get_variable_sync(session, "depth_map")[240, 320]
    assert value.value == pytest.approx(float(expected))
    # A tool output image is addressable by its index in later calls.
    again = toolshed.call_sync(
        "segmenter.segment_from_point", session=session, image=depth.image_indices[0], x=0.5, y=0.5
    )
    assert not again.error and again.variables["segmentation_mask"] == "bool array 480x640"
    median = toolshed.call_sync(
        "image_ops.masked_median", session=session, data="$depth_map", mask="$segmentation_mask"
    )
    assert not median.error and 1.0 <= median.value <= 10.0

    # The cloud (pointcloud is not cached) is freed on release; the depth map stays, kept by the cache.
    released_ids = {held["cloud"]}
    assert released_ids <= set(toolshed.held_object_ids())
    toolshed.release_session_sync(session)
    del depth, cloud, bounds, again
    deadline = time.time() + 10
    while time.time() < deadline:
        still = released_ids & set(toolshed.held_object_ids())
        if not still:
            break
        time.sleep(0.2)
    assert not still, "released session's objects are still referenced by the router"
    assert held["depth_map"] in set(toolshed.held_object_ids())
    assert toolshed.describe_session(session) is None


def test_client_large_argument_goes_by_reference(toolshed):
    points = np.random.default_rng(0).normal(size=(200_000, 3)).astype(np.float32)
    out = toolshed.call_sync("pointcloud.bounds", points=points)
    assert out.value["min"] == pytest.approx(points.min(axis=0).tolist())


def test_images_by_index_and_session_api(toolshed, scene_image):
    async def run():
        session = await toolshed.create_session(images=[scene_image])
        added = await toolshed.add_images(session, [scene_image.rotate(90)])
        out = await toolshed.call("image_ops.mean", session=session, data="$missing")
        bad_index = await toolshed.call("depth.estimate_depth", session=session, image=7)
        last = await toolshed.call("depth.estimate_depth", session=session, image=-1)
        await toolshed.release_session(session)
        return added, out, bad_index, last

    added, missing, bad_index, last = asyncio.run(run())
    assert added == [1]
    assert missing.error and missing.error_kind == "unknown_variable"
    assert bad_index.error and "out of range: the conversation holds images 0-1" in bad_index.text
    assert not last.error


def test_schemas_and_status(toolshed):
    schemas = toolshed.schemas("openai", tools=["depth.estimate_depth"])
    assert [s["function"]["name"] for s in schemas] == ["depth__estimate_depth"]
    assert "<tools>" in toolshed.schemas("hermes", tools=["echo.add"])
    assert toolshed.schemas("anthropic", tools=["echo.add"])[0]["name"] == "echo__add"
    with pytest.raises(KeyError):
        toolshed.select(["nope"])
    status = toolshed.status()
    echo = status["tools"]["echo"]
    assert echo["num_actors"] == 2 and echo["calls"] > 0 and echo["p50_ms"] is not None
    assert set(echo) >= {"queued", "errors", "p95_ms", "actors"}


def test_runtime_env_and_placement_group(toolshed, ray_cluster):
    out = toolshed.call_sync("isolated.env", name="SPACETOOLS_MARKER")
    assert out.value == "isolated-env"
    assert toolshed.call_sync("flaky.env", name="SPACETOOLS_MARKER").value == ""
    assert toolshed.call_sync("isolated.python").value == sys.executable
    from ray.util import placement_group_table

    assert any(pg["state"] == "CREATED" for pg in placement_group_table().values())


def test_embedded_router_serves_in_process(ray_cluster, scene_image):
    from spacetools.toolshed import serve

    shed = serve(
        {
            "toolshed": {"name": "test-embedded"},
            "tools": {
                "depth": {"class": "spacetools.toolshed.testing:DepthLike"},
                "image_ops": {"class": "spacetools.toolshed.testing:ImageOps"},
            },
        },
        embedded=True,
    )
    try:
        assert shed.embedded
        session = shed.create_session_sync(images=[scene_image])
        assert not shed.call_sync("depth.estimate_depth", session=session, image=0).error

        async def run():
            return await asyncio.gather(
                *[
                    shed.call("image_ops.index_at", session=session, data="$depth_map", x=i / 10, y=0.5)
                    for i in range(10)
                ]
            )

        values = [o.value for o in asyncio.run(run())]
        assert len(values) == 10 and all(1.0 <= v <= 10.0 for v in values)
        assert "depth_map" in shed.variable_refs(session)
        with pytest.raises(TypeError, match="embedded"):
            pickle.dumps(shed)
    finally:
        shed.stop()


def test_variables_inside_an_object_argument(toolshed, scene_image):
    """``{"p": "$mug"}`` (code_executor's ``variables``) gets small stored values; unknown names are errors."""
    session = toolshed.create_session_sync(images=[scene_image])
    point = toolshed.call_sync("pointer.detect_one", session=session, image=0, obj_name="mug")
    assert not point.error
    (name,) = point.variables
    described = toolshed.call_sync("echo.describe", session=session, values={"p": f"${name}", "k": 3})
    assert not described.error and "p: str" not in described.value and "k: int" in described.value
    missing = toolshed.call_sync("echo.describe", session=session, values={"p": "$nothing"})
    assert missing.error and missing.error_kind == "unknown_variable" and f"${name}" in missing.text
    toolshed.release_session_sync(session)


def test_serving_a_subset_of_the_config_starts_only_those_tools(ray_cluster):
    """``serve(..., tools=[...])``: a pointing-only job does not start (or wait for) the other tools' actors."""
    from spacetools.toolshed import serve

    config = {
        "toolshed": {"name": "test-subset"},
        "tools": {
            "echo": {"class": "spacetools.toolshed.testing:Echo"},
            "depth": {"class": "spacetools.toolshed.testing:DepthLike"},
            "image_ops": {"class": "spacetools.toolshed.testing:ImageOps"},
        },
    }
    with pytest.raises(ValueError, match="no tool 'pointer'"):
        serve(config, embedded=True, tools=["pointer"])
    shed = serve(config, embedded=True, tools=["echo.echo", "image_ops"])
    try:
        assert {name.split(".")[0] for name in shed.specs()} == {"echo", "image_ops"}
        assert set(shed.status()["tools"]) == {"echo", "image_ops"}
        missing = shed.call_sync("depth.estimate_depth", image=0)
        assert missing.error and "depth" in missing.text, missing.text
    finally:
        shed.stop()
