"""The Toolshed benchmark: the paper's Tables 8-10, call overhead, and a GRPO-shaped workload.

Every number comes from one run on this machine, against the naive HTTP baseline (one instance,
JSON + base64) serving the same tool classes. Tools come from a tool config (``configs/tools/
bench.yaml``: stand-ins that do real work on 640x480 images and 1M-point clouds). Caching is off
except in the GRPO workload, where it is the thing measured.
"""

from __future__ import annotations

import ast
import asyncio
import copy
import logging
import pathlib
import statistics
import tempfile
import time
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np
import yaml

__all__ = ["run_benchmark"]

logger = logging.getLogger(__name__)

OBJECTS = [
    "red mug",
    "blue box",
    "green bottle",
    "yellow duck",
    "white plate",
    "black phone",
    "bok choy",
    "clock",
]


def _median_std(values: list[float]) -> tuple[float, float]:
    """Median (robust to a shared machine's hiccups) and standard deviation of repeated measurements."""
    return float(np.median(values)), float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def _variant(
    raw: dict, name: str, *, num_actors: int | None = None, latency_scale: float | None = None
) -> dict:
    config = copy.deepcopy(raw)
    config.setdefault("toolshed", {})["name"] = name
    for entry in config["tools"].values():
        if num_actors is not None:
            entry["num_actors"] = num_actors
            entry.pop("autoscale", None)
        if latency_scale is not None and "latency_s" in entry.get("init", {}):
            entry["init"]["latency_s"] = entry["init"]["latency_s"] * latency_scale
    return config


def _point(output: Any) -> tuple[float, float]:
    x, y = ast.literal_eval(output.value)
    return float(x), float(y)


async def _timed(coroutine: Awaitable) -> tuple[Any, float]:
    started = time.perf_counter()
    result = await coroutine
    return result, time.perf_counter() - started


# ---------------------------------------------------------------------------------------- workloads
async def _toolshed_pipeline(ts: Any, session: str, first: str, second: str) -> float:
    """'Is A or B closer?': 2x point, 1x depth, then 2x segment and 2x index (Table 9)."""
    started = time.perf_counter()
    a, b, depth = await asyncio.gather(
        ts.call("pointer.detect_one", session=session, image=0, obj_name=first),
        ts.call("pointer.detect_one", session=session, image=0, obj_name=second),
        ts.call("depth.estimate_depth", session=session, image=0),
    )
    (ax, ay), (bx, by) = _point(a), _point(b)
    results = await asyncio.gather(
        ts.call("segmenter.segment_from_point", session=session, image=0, x=ax, y=ay),
        ts.call("segmenter.segment_from_point", session=session, image=0, x=bx, y=by),
        ts.call("image_ops.index_at", session=session, data="$depth_map", x=ax, y=ay),
        ts.call("image_ops.index_at", session=session, data="$depth_map", x=bx, y=by),
    )
    assert not any(r.error for r in (a, b, depth, *results)), [
        r.text for r in (a, b, depth, *results) if r.error
    ]
    return time.perf_counter() - started


async def _http_pipeline(http: Any, image: Any, first: str, second: str) -> float:
    started = time.perf_counter()
    a, b, depth = await asyncio.gather(
        http.call("pointer.detect_one", image=image, obj_name=first),
        http.call("pointer.detect_one", image=image, obj_name=second),
        http.call("depth.estimate_depth", image=image),
    )
    (ax, ay), (bx, by) = _point(a), _point(b)
    depth_map = depth.value["depth_map"]  # the client must fetch the map and send it back
    results = await asyncio.gather(
        http.call("segmenter.segment_from_point", image=image, x=ax, y=ay),
        http.call("segmenter.segment_from_point", image=image, x=bx, y=by),
        http.call("image_ops.index_at", data=depth_map, x=ax, y=ay),
        http.call("image_ops.index_at", data=depth_map, x=bx, y=by),
    )
    assert not any(r.error for r in (a, b, depth, *results))
    return time.perf_counter() - started


async def _repeat(run: Callable[[], Awaitable[float]], repeats: int) -> list[float]:
    return [await run() for _ in range(repeats)]


async def table8(ts3: Any, ts1: Any, http: Any, images: list, repeats: int, latency: float) -> list[dict]:
    """8 simultaneous calls of the latency-bound pointing tool."""
    image = images[0]

    async def toolshed_once(ts: Any) -> float:
        sessions = [await ts.create_session(images=[image]) for _ in range(8)]
        _, elapsed = await _timed(
            asyncio.gather(
                *[
                    ts.call("pointer.detect_one", session=s, image=0, obj_name=OBJECTS[i])
                    for i, s in enumerate(sessions)
                ]
            )
        )
        for s in sessions:
            await ts.release_session(s)
        return elapsed

    async def http_once() -> float:
        _, elapsed = await _timed(
            asyncio.gather(
                *[http.call("pointer.detect_one", image=image, obj_name=OBJECTS[i]) for i in range(8)]
            )
        )
        return elapsed

    http_times = await _repeat(http_once, repeats)
    rows = []
    for system, instances, times in [
        ("naive HTTP", 1, http_times),
        ("Toolshed", 1, await _repeat(lambda: toolshed_once(ts1), repeats)),
        ("Toolshed", 3, await _repeat(lambda: toolshed_once(ts3), repeats)),
    ]:
        median, std = _median_std(times)
        rows.append(
            {
                "system": system,
                "instances": instances,
                "calls": 8,
                "tool_latency_s": latency,
                "wall_clock_s": round(median, 3),
                "wall_clock_std_s": round(std, 3),
                "speedup_vs_http": round(statistics.median(http_times) / median, 2),
                "repeats": repeats,
            }
        )
    return rows


async def table9(ts3: Any, ts1: Any, http: Any, images: list, repeats: int, pipelines: int) -> list[dict]:
    """Concurrent multi-tool pipelines ('is A or B closer?')."""
    pairs = [(OBJECTS[(2 * i) % len(OBJECTS)], OBJECTS[(2 * i + 1) % len(OBJECTS)]) for i in range(pipelines)]

    async def toolshed_once(ts: Any) -> tuple[float, float]:
        sessions = [await ts.create_session(images=[images[i % len(images)]]) for i in range(pipelines)]
        per, wall = await _timed(
            asyncio.gather(*[_toolshed_pipeline(ts, s, *pairs[i]) for i, s in enumerate(sessions)])
        )
        for s in sessions:
            await ts.release_session(s)
        return wall, float(np.mean(per))

    async def http_once() -> tuple[float, float]:
        per, wall = await _timed(
            asyncio.gather(
                *[_http_pipeline(http, images[i % len(images)], *pairs[i]) for i in range(pipelines)]
            )
        )
        return wall, float(np.mean(per))

    rows = []
    for system, instances, run in [
        ("naive HTTP", 1, http_once),
        ("Toolshed", 1, lambda: toolshed_once(ts1)),
        ("Toolshed", 3, lambda: toolshed_once(ts3)),
    ]:
        results = [await run() for _ in range(repeats)]
        wall, wall_std = _median_std([r[0] for r in results])
        per, _ = _median_std([r[1] for r in results])
        rows.append(
            {
                "system": system,
                "instances": instances,
                "pipelines": pipelines,
                "calls_per_pipeline": 7,
                "wall_clock_s": round(wall, 3),
                "wall_clock_std_s": round(wall_std, 3),
                "throughput_pipelines_per_s": round(pipelines / wall, 3),
                "per_pipeline_ms": round(per * 1000, 1),
                "repeats": repeats,
            }
        )
    return rows


async def table10(ts: Any, http: Any, images: list, samples: int) -> list[dict]:
    """Per-tool I/O time (latency minus execution time) with real payloads and no queueing."""
    image = images[0]
    session = await ts.create_session(images=[image])
    depth = await ts.call("depth.estimate_depth", session=session, image=0)
    depth_map = (await depth.get_value_async())["depth_map"]
    steps = [
        (
            "pointer.detect_one (image -> point, overlay)",
            lambda: ts.call("pointer.detect_one", session=session, image=0, obj_name="clock"),
            lambda: http.call("pointer.detect_one", image=image, obj_name="clock"),
        ),
        (
            "segmenter.segment_from_point (image -> mask, overlay)",
            lambda: ts.call("segmenter.segment_from_point", session=session, image=0, x=0.5, y=0.5),
            lambda: http.call("segmenter.segment_from_point", image=image, x=0.5, y=0.5),
        ),
        (
            "depth.estimate_depth (image -> depth map, colour map)",
            lambda: ts.call("depth.estimate_depth", session=session, image=0),
            lambda: http.call("depth.estimate_depth", image=image),
        ),
        (
            "image_ops.index_at (depth map -> value)",
            lambda: ts.call("image_ops.index_at", session=session, data="$depth_map", x=0.5, y=0.5),
            lambda: http.call("image_ops.index_at", data=depth_map, x=0.5, y=0.5),
        ),
    ]
    rows = []
    for step, toolshed_call, http_call in steps:
        measured = {}
        for system, call in [("toolshed", toolshed_call), ("http", http_call)]:
            await call()  # warm-up
            io_ms = []
            for _ in range(samples):
                output, elapsed = await _timed(call())
                assert not output.error, output.text
                io_ms.append(elapsed * 1000 - output.metadata["exec_ms"])
            measured[system] = (float(np.median(io_ms)), float(np.std(io_ms)))
        rows.append(
            {
                "step": step,
                "http_io_ms": round(measured["http"][0], 2),
                "http_io_std_ms": round(measured["http"][1], 2),
                "toolshed_io_ms": round(measured["toolshed"][0], 2),
                "toolshed_io_std_ms": round(measured["toolshed"][1], 2),
                "samples": samples,
            }
        )
    await ts.release_session(session)
    return rows


class _BareTools:
    """The overhead table's methods on a plain Ray actor: the floor for anything built on Ray calls."""

    def __init__(self) -> None:
        from spacetools.toolshed.testing import Echo, ImageOps

        self._echo, self._ops = Echo(), ImageOps()

    def echo(self, text: str) -> str:
        return self._echo.echo(text)

    def shape(self, data: Any) -> Any:
        return self._ops.shape(data)


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


async def overhead(
    sheds: dict[str, Any], http: Any, images: list, samples: int, small_samples: int | None = None
) -> list[dict]:
    """A call's cost over calling the same method in-process, per Toolshed mode, HTTP and a bare Ray actor.

    Robust on a loaded machine: every repetition runs each system once, in a rotating order, so a
    burst of load hits all of them alike; medians and 90th percentiles are reported, with the load.
    """
    import os

    import ray

    from spacetools.toolshed.testing import Echo, ImageOps

    echo, ops = Echo(), ImageOps()
    bare = ray.remote(num_cpus=0)(_BareTools).remote()
    image_array = np.asarray(images[0])
    sessions = {}
    for label, ts in sheds.items():
        sessions[label] = session = await ts.create_session(images=[images[0]])
        await ts.call("depth.estimate_depth", session=session, image=0)  # $depth_map: 480x640 float32
        await ts.call(
            "pointcloud.random_cloud", session=session, num_points=1_000_000
        )  # $cloud: 1M x 3 float32
    first = next(iter(sheds))
    depth_map = await sheds[first].get_variable(sessions[first], "depth_map")
    cloud = await sheds[first].get_variable(sessions[first], "cloud")
    depth_ref, cloud_ref = ray.put(depth_map), ray.put(cloud)  # the bare actor's "by reference"

    def shape_case(payload: str, value: Any, variable: str | None = None, ray_ref: Any = None) -> tuple:
        """A case of ``image_ops.shape(value)``; Toolshed (and the bare actor) get it by reference if named."""

        def toolshed_call(ts: Any, session: Any) -> Awaitable:
            if variable is None:
                return ts.call("image_ops.shape", data=value)
            return ts.call("image_ops.shape", session=session, data=f"${variable}")

        mode = "argument" if variable is None else f"reference (${variable})"
        bare_value = value if variable is None else ray_ref
        return (payload, mode, lambda: ops.shape(value), toolshed_call,
                lambda: http.call("image_ops.shape", data=value), lambda: bare.shape.remote(bare_value))

    cases = [  # payload, how Toolshed receives it, in-process call, Toolshed call, HTTP call, bare Ray call
        (
            "small (one short string)",
            "inline",
            lambda: echo.echo("x"),
            lambda ts, s: ts.call("echo.echo", text="x"),
            lambda: http.call("echo.echo", text="x"),
            lambda: bare.echo.remote("x"),
        ),
        shape_case("640x480x3 uint8 image", image_array),
        shape_case("480x640 float32 depth map", depth_map, "depth_map", depth_ref),
        shape_case("1M x 3 float32 point cloud", cloud),
        shape_case("1M x 3 float32 point cloud", cloud, "cloud", cloud_ref),
    ]

    async def local_call(function: Callable[[], Any]) -> None:
        function()

    rows = []
    for payload, mode, local, toolshed_call, http_call, bare_call in cases:
        systems: dict[str, Callable[[], Awaitable]] = {"in_process": lambda local=local: local_call(local)}
        for label, ts in sheds.items():
            systems[label] = lambda ts=ts, label=label, call=toolshed_call: call(ts, sessions[label])
        systems["http"] = http_call
        systems["ray_actor"] = bare_call
        count = (small_samples or samples) if "small" in payload else samples
        labels = list(systems)
        times: dict[str, list[float]] = {label: [] for label in labels}
        for label in labels:  # warm-up
            await systems[label]()
        load = os.getloadavg()[0]
        for repetition in range(count):
            shift = repetition % len(labels)
            for label in labels[shift:] + labels[:shift]:
                started = time.perf_counter()
                output = await systems[label]()
                elapsed = (time.perf_counter() - started) * 1000
                assert not getattr(output, "error", False), output.text
                times[label].append(elapsed)
        load = (load + os.getloadavg()[0]) / 2
        base = float(np.median(times["in_process"]))
        row = {"payload": payload, "toolshed_passing": mode, "in_process_ms": round(base, 4)}
        legacy = [label for label in sheds if label in ("toolshed_router", "toolshed_embedded")]
        extra = [label for label in sheds if label not in legacy]
        for label in [*legacy, "http", None, *extra]:  # the original columns first, in their order
            if label is None:
                row["samples"] = count
                continue
            measured = float(np.median(times[label]))
            row[f"{label}_ms"] = round(measured, 3)
            row[f"{label}_overhead_ms"] = round(measured - base, 3)
        for label in [*sheds, "http"]:
            row[f"{label}_p90_ms"] = round(_percentile(times[label], 90), 3)
        bare_ms = float(np.median(times["ray_actor"]))
        row["ray_actor_ms"] = round(bare_ms, 3)
        row["ray_actor_p90_ms"] = round(_percentile(times["ray_actor"], 90), 3)
        for label in sheds:
            row[f"{label}_vs_ray_actor"] = round(row[f"{label}_ms"] / bare_ms, 2)
        row["load_1min"] = round(load, 2)
        rows.append(row)
    for label, ts in sheds.items():
        await ts.release_session(sessions[label])
    ray.kill(bare)
    return rows


async def grpo_workload(
    ts: Any, prompts: int, rollouts: int, variant_rate: float, seed: int = 0
) -> list[dict]:
    """GRPO-shaped load: every rollout of every prompt runs the pipeline at once (64 x 5 by default)."""
    from spacetools.toolshed.testing import make_scene_image

    rng = np.random.default_rng(seed)
    images = [ts.put(make_scene_image(1000 + p)) for p in range(prompts)]
    pairs = [(OBJECTS[p % len(OBJECTS)], OBJECTS[(p + 3) % len(OBJECTS)]) for p in range(prompts)]
    # A rollout sometimes words an object differently ("the red mug"), which is a different call.
    wording = rng.random((prompts, rollouts, 2)) < variant_rate

    async def rollout(p: int, r: int, depth_method: str) -> int:
        session = await ts.create_session(images=[images[p]])
        first, second = (("the " if wording[p, r, k] else "") + pairs[p][k] for k in range(2))
        a, b, _ = await asyncio.gather(
            ts.call("pointer.detect_one", session=session, image=0, obj_name=first),
            ts.call("pointer.detect_one", session=session, image=0, obj_name=second),
            ts.call(depth_method, session=session, image=0),
        )
        (ax, ay), (bx, by) = _point(a), _point(b)
        outputs = await asyncio.gather(
            ts.call("segmenter.segment_from_point", session=session, image=0, x=ax, y=ay),
            ts.call("segmenter.segment_from_point", session=session, image=0, x=bx, y=by),
            ts.call("image_ops.index_at", session=session, data="$depth_map", x=ax, y=ay),
            ts.call("image_ops.index_at", session=session, data="$depth_map", x=bx, y=by),
        )
        await ts.release_session(session)
        assert not any(o.error for o in outputs), [o.text for o in outputs if o.error]
        return 7

    def counters() -> dict:
        tools = ts.status()["tools"]
        return {
            key: sum(t[key] for t in tools.values())
            for key in ("calls", "executions", "cache_hits", "coalesced")
        }

    rows = []
    baseline_computed = None
    for label, caching, depth_method in [
        ("no cache", False, "depth.estimate_depth"),
        ("cache", True, "depth.estimate_depth"),
        ("cache + batching", True, "depth.estimate_depth_batched"),
    ]:
        ts.set_caching(caching, clear=True)
        before = counters()
        _, wall = await _timed(
            asyncio.gather(*[rollout(p, r, depth_method) for p in range(prompts) for r in range(rollouts)])
        )
        after = counters()
        delta = {k: after[k] - before[k] for k in after}
        computed = delta["calls"] - delta["cache_hits"] - delta["coalesced"]
        baseline_computed = baseline_computed or computed
        rows.append(
            {
                "mode": label,
                "prompts": prompts,
                "rollouts": rollouts,
                "variant_rate": variant_rate,
                "tool_calls": delta["calls"],
                "calls_computed": computed,
                "tool_invocations": delta["executions"],
                "served_from_cache": delta["cache_hits"] + delta["coalesced"],
                "execution_reduction": round(baseline_computed / max(1, computed), 2),
                "wall_clock_s": round(wall, 2),
                "calls_per_s": round(delta["calls"] / wall, 1),
            }
        )
    ts.set_caching(True, clear=True)
    return rows


# ---------------------------------------------------------------------------------------- driver
def run_benchmark(
    config: str | pathlib.Path = "configs/tools/bench.yaml",
    output_dir: str | pathlib.Path = "results/toolshed",
    *,
    repeats: int = 5,
    samples: int = 30,
    pipelines: int = 8,
    prompts: int = 64,
    rollouts: int = 5,
    variant_rate: float = 0.05,
    grpo_latency_scale: float = 0.2,
    num_cpus: int = 4,
    address: str | None = None,
    quick: bool = False,
    only: list[str] | None = None,
) -> dict[str, Any]:
    """Run every measurement once and write ``<output_dir>/*.csv``; returns the tables as DataFrames.

    Args:
        config: the benchmark tool config (its latency-bound tool must be ``pointer``).
        output_dir: where the CSVs go.
        repeats: repetitions for Tables 8 and 9 (median and std reported).
        samples: calls per cell for Table 10 and the overhead table.
        pipelines: concurrent pipelines in Table 9.
        prompts, rollouts: size of the GRPO-shaped workload.
        variant_rate: chance that a rollout words an object differently (a distinct call).
        grpo_latency_scale: scales tool latencies in the GRPO workload so it runs in seconds.
        num_cpus: logical CPUs of the local Ray cluster (tools in the bench config request none).
        address: an existing Ray cluster instead of a local one.
        quick: a small smoke run (fewer repeats, samples and prompts).
        only: run just these tables (``table8_scaling``, ``table9_pipeline``, ``table10_io``,
            ``overhead``, ``grpo_workload``); the others' CSVs are left as they are.
    """
    import os

    import pandas as pd

    from spacetools.toolshed.client import connect, ensure_ray, serve
    from spacetools.toolshed.http_baseline import HttpBaselineServer, HttpToolClient
    from spacetools.toolshed.testing import make_scene_image

    if quick:
        repeats, samples, pipelines, prompts = 1, 4, 4, 8
    known = ("table8_scaling", "table9_pipeline", "table10_io", "overhead", "grpo_workload")
    wanted = set(only or known)
    if wanted - set(known):
        raise ValueError(f"unknown tables {sorted(wanted - set(known))}; expected some of {known}")
    output = pathlib.Path(output_dir)
    output.mkdir(parents=True, exist_ok=True)
    raw = yaml.safe_load(pathlib.Path(config).read_text())
    if quick:
        # A smoke run proves the path (its numbers mean nothing): every table at the GRPO workload's scaled tool
        # latencies, and that workload on the 3-instance Toolshed already up rather than on a fourth one.
        raw = _variant(raw, raw.get("toolshed", {}).get("name", "bench"), latency_scale=grpo_latency_scale)
    latency = float(raw["tools"]["pointer"].get("init", {}).get("latency_s", 0.3))
    ensure_ray(
        address,
        num_cpus=num_cpus,
        _temp_dir=tempfile.mkdtemp(prefix="raybench_", dir="/tmp"),
        log_to_driver=False,
    )
    images = [make_scene_image(seed) for seed in range(8)]
    tables: dict[str, Any] = {}
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as handle:
        yaml.safe_dump(_variant(raw, "bench-http", num_actors=1), handle)
    try:
        with HttpBaselineServer(handle.name) as url:
            logger.info("starting Toolshed (1 and 3 instances) and the HTTP baseline at %s", url)
            needs_ts3 = bool(wanted & {"table8_scaling", "table9_pipeline", "table10_io"}) or (
                quick and "grpo_workload" in wanted
            )
            ts3 = serve(_variant(raw, "bench"), detached=False, replace=True) if needs_ts3 else None
            ts1 = serve(_variant(raw, "bench-x1", num_actors=1), detached=False, replace=True)
            small = _variant(raw, "bench-embedded", num_actors=1)
            small["tools"] = {
                k: v for k, v in small["tools"].items() if k in ("echo", "image_ops", "depth", "pointcloud")
            }
            embedded = serve(small, embedded=True)
            started = [ts for ts in (ts1, ts3, embedded) if ts is not None]
            for ts in started:
                ts.set_caching(False, clear=True)

            async def measure() -> None:
                http = HttpToolClient(url)
                try:
                    if "table8_scaling" in wanted:
                        logger.info("table 8")
                        tables["table8_scaling"] = await table8(ts3, ts1, http, images, repeats, latency)
                    if "table9_pipeline" in wanted:
                        logger.info("table 9")
                        tables["table9_pipeline"] = await table9(ts3, ts1, http, images, repeats, pipelines)
                    if "table10_io" in wanted:
                        logger.info("table 10")
                        tables["table10_io"] = await table10(ts3, http, images, max(5, samples // 3))
                    if "overhead" in wanted:
                        logger.info("overhead (load %.1f)", os.getloadavg()[0])
                        # The same router reached over Ray calls only (no local lane), for comparison.
                        ts1_ray = connect(ts1.name, address=address, local_lane=False)
                        tables["overhead"] = await overhead(
                            {
                                "toolshed_router": ts1,
                                "toolshed_embedded": embedded,
                                "toolshed_router_ray": ts1_ray,
                            },
                            http,
                            images,
                            samples * 2,
                            small_samples=samples * 10,
                        )
                finally:
                    await http.close()

            asyncio.run(measure())
            reused = ts3 if quick and "grpo_workload" in wanted else None
            for ts in started:
                if ts is not reused:
                    ts.stop()
        if "grpo_workload" in wanted:
            logger.info("GRPO-shaped workload: %d prompts x %d rollouts", prompts, rollouts)
            grpo = reused or serve(
                _variant(raw, "bench-grpo", latency_scale=grpo_latency_scale), detached=False, replace=True
            )
            tables["grpo_workload"] = asyncio.run(grpo_workload(grpo, prompts, rollouts, variant_rate))
            grpo.stop()
    finally:
        os.unlink(handle.name)
    frames = {}
    for name, rows in tables.items():
        frame = pd.DataFrame(rows)
        frame.to_csv(output / f"{name}.csv", index=False)
        frames[name] = frame
        print(f"\n== {name} ==")
        print(frame.to_string(index=False))
    return frames
