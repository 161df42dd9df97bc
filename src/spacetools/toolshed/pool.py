"""A pool of identical tool actors with a fair queue, batching, crash recovery and autoscaling.

Calls wait in one queue per pool with a lane per session served round-robin, so one conversation
cannot starve the others; a call starts only when an actor slot is free (no thread pool anywhere).
Batchable methods gather concurrent calls into one invocation. Dead actors are replaced, in-flight
calls on them report the crash (or retry, if configured), and every other call keeps its place.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import logging
import math
import time
from typing import Any

import ray

from spacetools.toolshed.config import ToolConfig
from spacetools.toolshed.outputs import ErrorKind
from spacetools.toolshed.schema import MethodSpec
from spacetools.toolshed.worker import ToolWorker, error_header

__all__ = ["FairQueue", "ToolPool", "WorkItem", "error_header"]

logger = logging.getLogger(__name__)

_ACTOR_ERRORS: tuple = (ray.exceptions.RayActorError,)
if hasattr(ray.exceptions, "ActorUnavailableError"):
    _ACTOR_ERRORS += (ray.exceptions.ActorUnavailableError,)


@dataclasses.dataclass(eq=False)
class WorkItem:
    """One call waiting for, or running on, an actor.

    ``future`` resolves to ``(header, bulk, pictures)``: the worker's header and the ObjectRefs of its
    large values and large images (None when there are none).
    """

    spec: MethodSpec
    kwargs: dict
    slots: list
    resolved: list
    future: asyncio.Future
    lane: str
    enqueued: float = dataclasses.field(default_factory=time.perf_counter)
    started: float | None = None
    cancelled: bool = False
    attempts: int = 0
    actor: Any = None
    waiters: int = 1


class FairQueue:
    """Round-robin over lanes (sessions), FIFO within a lane.

    >>> queue = FairQueue()
    >>> for lane, item in [("a", 1), ("a", 2), ("a", 3), ("b", 4)]:
    ...     queue.push(lane, item)
    >>> [queue.pop() for _ in range(4)]
    [1, 4, 2, 3]
    """

    def __init__(self) -> None:
        self._lanes: collections.OrderedDict[str, collections.deque] = collections.OrderedDict()
        self._size = 0

    def push(self, lane: str, item: Any) -> None:
        self._lanes.setdefault(lane, collections.deque()).append(item)
        self._size += 1

    def push_front(self, lane: str, item: Any) -> None:
        self._lanes.setdefault(lane, collections.deque()).appendleft(item)
        self._lanes.move_to_end(lane, last=False)
        self._size += 1

    def remove(self, lane: str, item: Any) -> bool:
        """Take ``item`` out of its lane (a call whose caller went away); False if it is not queued.

        >>> queue = FairQueue(); queue.push("a", 1); queue.push("a", 2)
        >>> queue.remove("a", 1), queue.remove("a", 1), len(queue), queue.pop()
        (True, False, 1, 2)
        """
        items = self._lanes.get(lane)
        if items is None:
            return False
        try:
            items.remove(item)
        except ValueError:
            return False
        self._size -= 1
        if not items:
            del self._lanes[lane]
        return True

    def pop(self) -> Any:
        if not self._lanes:
            return None
        lane, items = next(iter(self._lanes.items()))
        item = items.popleft()
        self._size -= 1
        if items:
            self._lanes.move_to_end(lane)
        else:
            del self._lanes[lane]
        return item

    def __len__(self) -> int:
        return self._size


@dataclasses.dataclass(eq=False)
class ActorSlot:
    handle: Any
    pid: int
    capacity: int
    busy: int = 0
    calls: int = 0
    idle_since: float = dataclasses.field(default_factory=time.monotonic)
    alive: bool = True


_REMOTE_WORKER = None


def _remote_worker_class() -> Any:
    global _REMOTE_WORKER
    if _REMOTE_WORKER is None:
        _REMOTE_WORKER = ray.remote(ToolWorker)
    return _REMOTE_WORKER


class ToolPool:
    """All actors of one tool and the queue in front of them (lives inside the router's event loop)."""

    def __init__(self, config: ToolConfig, large_value_bytes: int):
        self.config = config
        self.large_value_bytes = large_value_bytes
        self.specs: dict[str, MethodSpec] = {}
        self.actors: list[ActorSlot] = []
        self.queue = FairQueue()
        self.target = config.initial_actors
        self.starting = 0
        self.placement_group = None
        self._batches: dict[str, list[WorkItem]] = {}
        self._batch_timers: dict[str, asyncio.TimerHandle] = {}
        self._tasks: set = set()
        self._closed = False
        self.stats = collections.Counter()
        self.latencies_ms: collections.deque = collections.deque(maxlen=4096)
        self.batch_sizes: collections.Counter = collections.Counter()
        self.scale_events: list = []

    # ---------------------------------------------------------------- actors
    async def start(self) -> None:
        config = self.config
        if config.placement_group is not None:
            from ray.util.placement_group import placement_group

            count = max(config.max_actors or 0, config.initial_actors, 1)
            self.placement_group = placement_group(
                [self._bundle()] * count, strategy=config.placement_group.get("strategy", "PACK")
            )
            await self.placement_group.ready()
        if self.target == 0:
            # A pool that may scale to zero still needs the schemas: start one actor, keep it until idle.
            self.target = 1
        self.starting += self.target
        await asyncio.gather(*[self._add_actor() for _ in range(self.target)])
        if not self.specs:
            raise RuntimeError(f"tool {config.name}: no actor started")
        if config.autoscaled:
            self._spawn(self._autoscale_loop())

    def _bundle(self) -> dict:
        bundle = {"CPU": max(self.config.num_cpus, 0.01)}
        if self.config.num_gpus:
            bundle["GPU"] = self.config.num_gpus
        if self.config.memory:
            bundle["memory"] = self.config.memory
        return bundle

    def _actor_options(self) -> dict:
        options = self.config.actor_options()
        if self.placement_group is not None:
            from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

            used = {getattr(slot, "bundle", None) for slot in self.actors}
            free = [i for i in range(self.placement_group.bundle_count) if i not in used]
            if free:
                options["num_cpus"] = max(self.config.num_cpus, 0.01)
                options["scheduling_strategy"] = PlacementGroupSchedulingStrategy(
                    placement_group=self.placement_group, placement_group_bundle_index=free[0]
                )
                options["_bundle"] = free[0]
        return options

    async def _add_actor(self) -> None:
        """Start one actor; the caller counted it in ``starting`` (so concurrent checks see it at once)."""
        try:
            options = self._actor_options()
            bundle = options.pop("_bundle", None)
            handle = (
                _remote_worker_class()
                .options(**options)
                .remote(self.config.name, self.config.class_path, self.config.init, self.large_value_bytes)
            )
            info = await handle.describe.remote()
        finally:
            self.starting -= 1
        if self._closed:
            ray.kill(handle)
            return
        self.specs = info["specs"]
        slot = ActorSlot(handle, info["pid"], self.config.max_concurrency)
        slot.bundle = bundle
        self.actors.append(slot)
        logger.info("tool %s: actor pid %d up (%d actors)", self.config.name, slot.pid, len(self.actors))
        self._pump()

    def _remove_actor(self, slot: ActorSlot, reason: str) -> None:
        if slot in self.actors:
            self.actors.remove(slot)
        slot.alive = False
        try:
            ray.kill(slot.handle, no_restart=True)
        except Exception:  # already gone
            pass
        logger.info("tool %s: actor pid %d removed (%s)", self.config.name, slot.pid, reason)

    def _spawn(self, coroutine: Any) -> None:
        task = asyncio.ensure_future(coroutine)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            logger.error("tool %s: background task failed: %r", self.config.name, task.exception())

    def _ensure_target(self) -> None:
        missing = self.target - len(self.actors) - self.starting
        for _ in range(max(0, missing)):
            self.starting += 1
            self._spawn(self._add_actor())

    # ---------------------------------------------------------------- queueing
    def submit(self, item: WorkItem) -> None:
        options = item.spec.options
        if options.batchable and options.max_batch_size > 1:
            batch = self._batches.setdefault(item.spec.method, [])
            batch.append(item)
            if len(batch) >= options.max_batch_size:
                self._flush_batch(item.spec.method)
            elif len(batch) == 1:
                loop = asyncio.get_running_loop()
                self._batch_timers[item.spec.method] = loop.call_later(
                    options.max_wait_ms / 1000, self._flush_batch, item.spec.method
                )
            return
        self.queue.push(item.lane, item)
        self._pump()

    def _flush_batch(self, method: str) -> None:
        timer = self._batch_timers.pop(method, None)
        if timer is not None:
            timer.cancel()
        batch = self._batches.pop(method, [])
        batch = [item for item in batch if not item.cancelled]
        if batch:
            self.queue.push(batch[0].lane, batch)
            self._pump()

    def drop(self, item: WorkItem) -> None:
        """Remove a call that has not started from the queue (or its pending batch), so it never runs."""
        batch = self._batches.get(item.spec.method)
        if batch is not None and item in batch:
            batch.remove(item)
            if not batch:
                self._batches.pop(item.spec.method, None)
                timer = self._batch_timers.pop(item.spec.method, None)
                if timer is not None:
                    timer.cancel()
        else:
            self.queue.remove(item.lane, item)
        self.stats["dropped"] += 1

    def queued(self) -> int:
        return len(self.queue) + sum(len(b) for b in self._batches.values())

    def _free_slot(self) -> ActorSlot | None:
        candidates = [slot for slot in self.actors if slot.alive and slot.busy < slot.capacity]
        return min(candidates, key=lambda slot: (slot.busy, slot.calls)) if candidates else None

    def _pump(self) -> None:
        while len(self.queue):
            slot = self._free_slot()
            if slot is None:
                return
            work = self.queue.pop()
            items = work if isinstance(work, list) else [work]
            items = [item for item in items if not item.cancelled and not item.future.done()]
            if not items:
                continue
            slot.busy += 1
            slot.calls += 1
            now = time.perf_counter()
            for item in items:
                item.started, item.actor, item.attempts = now, slot, item.attempts + 1
            self._spawn(self._execute(slot, items))

    async def _execute(self, slot: ActorSlot, items: list[WorkItem]) -> None:
        spec = items[0].spec
        self.stats["executions"] += 1
        try:
            if len(items) == 1 and not spec.options.batchable:
                item = items[0]
                header_ref, bulk_ref, pictures_ref = slot.handle.call.options(num_returns=3).remote(
                    spec.method, item.kwargs, item.slots, *item.resolved
                )
                headers = [await header_ref]
            else:
                resolved, slots_list = [], []
                for item in items:
                    offset = len(resolved)
                    resolved.extend(item.resolved)
                    slots_list.append(
                        [(name, position + offset, index) for name, position, index in item.slots]
                    )
                header_ref, bulk_ref, pictures_ref = slot.handle.call_batch.options(num_returns=3).remote(
                    spec.method, [item.kwargs for item in items], slots_list, *resolved
                )
                headers = await header_ref
                self.batch_sizes[len(items)] += 1
            for item, header in zip(items, headers, strict=False):
                if not item.future.done():
                    item.future.set_result((header, bulk_ref, pictures_ref))
        except _ACTOR_ERRORS as error:
            self.stats["crashes"] += 1
            logger.warning(
                "tool %s: actor pid %d died during %s: %s",
                self.config.name,
                slot.pid,
                spec.name,
                type(error).__name__,
            )
            self._remove_actor(slot, "crashed")
            self._ensure_target()
            for item in items:
                if item.future.done() or item.cancelled:
                    continue
                if item.attempts <= self.config.crash_retries:
                    self.queue.push_front(item.lane, item)
                else:
                    item.future.set_result(
                        (
                            error_header(
                                ErrorKind.ACTOR_CRASHED,
                                f"the {spec.tool} tool process crashed while running {spec.name}; "
                                f"it is being restarted, "
                                f"so the call may be retried. Expected: {spec.signature()}",
                            ),
                            None,
                            None,
                        )
                    )
        except Exception as error:  # serialization or Ray-internal failures: report, keep serving
            logger.exception("tool %s: call failed outside the tool", self.config.name)
            for item in items:
                if not item.future.done():
                    item.future.set_result(
                        (
                            error_header(
                                ErrorKind.TOOL_EXCEPTION,
                                f"{spec.name} failed: {type(error).__name__}: {error}",
                            ),
                            None,
                            None,
                        )
                    )
        finally:
            slot.busy -= 1
            slot.idle_since = time.monotonic()
            self._pump()

    def kill_running(self, item: WorkItem) -> None:
        """End the actor that is running ``item`` (a hung call); the pool replaces it."""
        slot = item.actor
        if slot is not None and slot.alive:
            self._remove_actor(slot, "timed out")
            self._ensure_target()

    # ---------------------------------------------------------------- autoscaling
    async def _autoscale_loop(self) -> None:
        config = self.config
        low, high = config.min_actors or 0, config.max_actors
        while not self._closed:
            await asyncio.sleep(config.autoscale_interval_s)
            queued = self.queued()
            free = sum(max(0, s.capacity - s.busy) for s in self.actors)
            if queued > free and self.target < high:
                want = math.ceil((queued - free) / (config.queue_per_actor * config.max_concurrency))
                new_target = min(high, self.target + max(1, want - self.starting))
                if new_target > self.target:
                    self.scale_events.append((time.time(), self.target, new_target))
                    logger.info(
                        "tool %s: scaling up %d -> %d (queue %d)",
                        config.name,
                        self.target,
                        new_target,
                        queued,
                    )
                    self.target = new_target
                    self._ensure_target()
            elif queued == 0 and self.target > low:
                now = time.monotonic()
                idle = [s for s in self.actors if s.busy == 0 and now - s.idle_since >= config.idle_s]
                if idle and len(self.actors) > low:
                    slot = idle[0]
                    self.scale_events.append((time.time(), self.target, self.target - 1))
                    logger.info("tool %s: scaling down %d -> %d", config.name, self.target, self.target - 1)
                    self.target -= 1
                    self._remove_actor(slot, "idle")

    # ---------------------------------------------------------------- reporting
    def status(self) -> dict:
        latencies = sorted(self.latencies_ms)

        def percentile(q: float) -> float | None:
            if not latencies:
                return None
            return round(latencies[min(len(latencies) - 1, int(q * (len(latencies) - 1) + 0.5))], 3)

        return {
            "actors": [{"pid": s.pid, "busy": s.busy, "calls": s.calls} for s in self.actors],
            "num_actors": len(self.actors),
            "starting": self.starting,
            "target": self.target,
            "queued": self.queued(),
            "calls": self.stats["calls"],
            "errors": self.stats["errors"],
            "executions": self.stats["executions"],
            "cache_hits": self.stats["cache_hits"],
            "coalesced": self.stats["coalesced"],
            "crashes": self.stats["crashes"],
            "dropped": self.stats["dropped"],
            "batches": dict(self.batch_sizes),
            "p50_ms": percentile(0.5),
            "p95_ms": percentile(0.95),
            "scale_events": list(self.scale_events[-20:]),
            "methods": sorted(self.specs),
        }

    async def shutdown(self) -> None:
        self._closed = True
        for task in list(self._tasks):
            task.cancel()
        for slot in list(self.actors):
            self._remove_actor(slot, "shutdown")
        if self.placement_group is not None:
            from ray.util.placement_group import remove_placement_group

            remove_placement_group(self.placement_group)
