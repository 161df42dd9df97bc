"""The Toolshed router: one named, detached async Ray actor that owns pools, sessions and the cache.

Every client (in any process) talks to the router by name; the router resolves ``$variables`` and
image indices to object references and hands them to a tool actor as top-level Ray arguments, so
large values move from the object store straight to the tool. Results come back as small headers;
large values stay behind as router-owned references. Same-node clients reach the router over the
local lane (``lane.py``) instead of a Ray call; every caller holds a lease (its lane connection, or
heartbeats for Ray-path calls), and a caller that goes away has its queued calls dropped.
"""

from __future__ import annotations

import asyncio
import dataclasses
import hashlib
import logging
import os
import time
import uuid
from typing import Any

import ray

from spacetools.toolshed.cache import ResultCache, cache_key
from spacetools.toolshed.config import ToolshedConfig
from spacetools.toolshed.lane import LaneServer
from spacetools.toolshed.outputs import ErrorKind, ToolOutput, error_output
from spacetools.toolshed.payload import content_digest, estimate_nbytes, summarize
from spacetools.toolshed.pool import ToolPool, WorkItem
from spacetools.toolshed.schema import IMAGE, bad_arguments_text, bind_arguments, is_variable_reference, public_name
from spacetools.toolshed.sessions import Entry, Session

__all__ = ["Blob", "ToolshedRouter"]

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class Blob:
    """A large argument the client already put in the object store, with its content digest."""

    ref: Any
    digest: str
    nbytes: int
    summary: str


@dataclasses.dataclass
class _Ticket:
    """What a Ray-path call of a leased client is waiting on (None until it is queued)."""

    item: WorkItem | None = None


def _derived_digest(key: str | None, label: str) -> str:
    """Digest of an output of a deterministic call (its content follows from the call's key)."""
    if key is None:
        return uuid.uuid4().hex
    return hashlib.blake2b(f"{key}/{label}".encode(), digest_size=16).hexdigest()


async def _wait(future: asyncio.Future, timeout: float) -> Any:
    """Await a shared future with a per-waiter timeout, leaving the future itself untouched.

    Cheaper than ``wait_for(shield(...))`` (no extra tasks), which matters at ~1 ms per call.
    """
    loop = asyncio.get_running_loop()
    waiter = loop.create_future()

    def relay(done: asyncio.Future) -> None:
        if waiter.done():
            return
        if done.cancelled():
            waiter.set_exception(asyncio.TimeoutError())
        else:
            waiter.set_result(done.result())

    def expire() -> None:
        if not waiter.done():
            waiter.set_exception(asyncio.TimeoutError())

    if future.done():
        relay(future)
    else:
        future.add_done_callback(relay)
    timer = loop.call_later(timeout, expire)
    try:
        return await waiter
    finally:
        timer.cancel()
        future.remove_done_callback(relay)


class ToolshedRouter:
    """Router actor body. Create with :func:`spacetools.toolshed.client.serve`, not directly."""

    def __init__(self, config: ToolshedConfig):
        if ray.is_initialized() and ray.get_runtime_context().get_actor_id() is not None:
            logging.basicConfig(level=logging.INFO)  # the router's own actor process (not an embedding one)
        self.config = config
        self.pools: dict[str, ToolPool] = {
            name: ToolPool(tool, config.large_value_bytes) for name, tool in config.tools.items()
        }
        self.sessions: dict[str, Session] = {}
        self.cache = ResultCache(config.cache_max_bytes)
        self._inflight: dict[str, asyncio.Future] = {}
        self.started = time.time()
        self._ready = False
        self.caching = True
        self.lane: LaneServer | None = None
        self._parked: dict[str, tuple[ToolOutput, float]] = {}
        self._leases: dict[str, float] = {}  # Ray-path client id -> lease deadline (monotonic)
        self._client_tasks: dict[str, set] = {}  # Ray-path client id -> its call tasks in flight
        self._lapsed: set = set()  # tasks cancelled because their client's lease ran out
        self.clients_gone = 0
        self.calls_dropped = 0

    # ---------------------------------------------------------------- lifecycle
    async def start(self, open_lane: bool = False) -> dict:
        """Start every pool (and, for a named router, the local lane); returns actors per tool."""
        results = await asyncio.gather(
            *[pool.start() for pool in self.pools.values()], return_exceptions=True
        )
        outcomes = zip(self.pools, results, strict=True)
        failures = {name: repr(result) for name, result in outcomes if isinstance(result, BaseException)}
        if failures:
            raise RuntimeError(f"tools failed to start: {failures}")
        if open_lane and self.config.local_lane:
            try:
                self.lane = LaneServer(self.call, self._park)
                await self.lane.start()
            except OSError as error:  # no Unix sockets here: every client uses Ray calls
                logger.warning("local lane unavailable (%s); clients will use Ray calls", error)
                self.lane = None
        self._ready = True
        self._sweeper = asyncio.ensure_future(self._expire_sessions())
        self._lease_sweeper = asyncio.ensure_future(self._expire_leases())
        return {name: len(pool.actors) for name, pool in self.pools.items()}

    async def lane_address(self) -> dict:
        """Where same-node clients connect (``path`` None: no lane) and the Ray-path lease length."""
        return {
            "path": self.lane.path if self.lane else None,
            "node_id": ray.get_runtime_context().get_node_id() if ray.is_initialized() else None,
            "lease_s": self.config.client_lease_s,
            "call_timeout_s": self.call_timeout_s(),
            "reply_grace_s": self.config.reply_grace_s,
        }

    def call_timeout_s(self) -> float:
        """The longest a call waits here before it is answered with a timeout (the largest tool limit).

        Clients allow this (or the call's own ``timeout_s``) plus a grace for a reply: a reply that has
        not come by then was lost, and the caller gets a timeout error instead of waiting forever.
        """
        limits = [
            spec.options.timeout_s or pool.config.timeout_s or self.config.default_timeout_s
            for pool in self.pools.values()
            for spec in pool.specs.values()
        ]
        return float(max(limits, default=self.config.default_timeout_s))

    def _park(self, output: ToolOutput) -> str:
        """Hold a lane result that references objects until its client fetches it through Ray."""
        token = uuid.uuid4().hex
        self._parked[token] = (output, time.monotonic() + max(60.0, 4 * self.config.client_lease_s))
        return token

    async def take_parked(self, token: str) -> ToolOutput:
        """The parked result of a lane call (Ray moves its references to the caller)."""
        parked = self._parked.pop(token, None)
        if parked is None:
            return error_output(
                ErrorKind.UNAVAILABLE, "the result of this call expired before it was fetched"
            )
        return parked[0]

    async def renew_lease(self, client_id: str) -> None:
        """A Ray-path client's heartbeat: its queued calls stay queued for another lease period."""
        self._leases[client_id] = time.monotonic() + self.config.client_lease_s

    async def _expire_leases(self) -> None:
        """Cancel the calls of Ray-path clients whose lease ran out (the process died), free old parkings."""
        interval = min(1.0, max(0.05, self.config.client_lease_s / 4))
        while True:
            await asyncio.sleep(interval)
            now = time.monotonic()
            for client_id in [c for c, deadline in self._leases.items() if deadline < now]:
                tasks = self._client_tasks.get(client_id, {})
                # Calls already running on an actor finish (their results still reach the session).
                waiting = [
                    t for t, ticket in tasks.items() if ticket.item is None or ticket.item.started is None
                ]
                if waiting:
                    self.clients_gone += 1
                    logger.info(
                        "client %s sent no heartbeat for %.1f s: dropping its %d queued call(s)",
                        client_id,
                        self.config.client_lease_s,
                        len(waiting),
                    )
                for task in waiting:
                    self._lapsed.add(task)
                    task.cancel()
                if len(waiting) == len(tasks):
                    self._client_tasks.pop(client_id, None)
                    del self._leases[client_id]
            for token in [t for t, (_, deadline) in self._parked.items() if deadline < now]:
                del self._parked[token]

    async def _expire_sessions(self) -> None:
        """Release sessions idle longer than ``session_ttl_s`` (trajectories whose owner never released)."""
        ttl = self.config.session_ttl_s
        while True:
            await asyncio.sleep(max(1.0, min(60.0, ttl / 4)))
            cutoff = time.time() - ttl
            for session_id in [sid for sid, s in self.sessions.items() if s.last_used < cutoff]:
                self.sessions.pop(session_id, None)
                logger.info("session %s expired after %.0f s idle", session_id, ttl)

    async def set_caching(self, enabled: bool, clear: bool = False) -> None:
        """Switch result caching (and coalescing of identical calls) on or off, e.g. for measurements."""
        self.caching = bool(enabled)
        if clear:
            self.cache.clear()

    async def ready(self) -> bool:
        return self._ready

    async def specs(self) -> dict:
        return {spec.name: spec for pool in self.pools.values() for spec in pool.specs.values()}

    async def shutdown(self) -> None:
        for sweeper in (getattr(self, "_sweeper", None), getattr(self, "_lease_sweeper", None)):
            if sweeper is not None:
                sweeper.cancel()
        if self.lane is not None:
            await self.lane.close()
        self._parked.clear()
        for pool in self.pools.values():
            await pool.shutdown()
        self.sessions.clear()
        self.cache.clear()

    # ---------------------------------------------------------------- sessions
    def _session(self, session_id: str | None, create: bool = True) -> Session | None:
        if session_id is None:
            return None
        session = self.sessions.get(session_id)
        if session is None and create:
            session = self.sessions[session_id] = Session(str(session_id))
        return session

    def _image_entry(self, image: Any) -> Entry:
        if isinstance(image, Blob):
            return Entry("ref", image.ref, image.digest, image.nbytes, image.summary)
        nbytes = estimate_nbytes(image)
        entry = Entry("inline", image, content_digest(image), nbytes, summarize(image))
        return entry.materialize(self.config.large_value_bytes)

    async def create_session(self, session_id: str | None = None, images: list | None = None) -> str:
        session_id = session_id or uuid.uuid4().hex
        session = self._session(session_id)
        session.images.extend(self._image_entry(image) for image in images or [])
        return session_id

    async def ensure_session(self, session_id: str, images: list | None = None) -> bool:
        """Create ``session_id`` holding ``images`` unless it exists; True when it was created."""
        if session_id in self.sessions:
            return False
        await self.create_session(session_id, images)
        return True

    async def add_images(self, session_id: str, images: list) -> list[int]:
        session = self._session(session_id)
        start = len(session.images)
        session.images.extend(self._image_entry(image) for image in images)
        return list(range(start, len(session.images)))

    async def release_session(self, session_id: str) -> bool:
        return self.sessions.pop(session_id, None) is not None

    async def describe_session(self, session_id: str) -> dict | None:
        session = self.sessions.get(session_id)
        return session.describe() if session else None

    async def get_variable(self, session_id: str, name: str) -> Any:
        """A variable's value (fetched from the object store for large ones); KeyError if absent."""
        session = self.sessions.get(session_id)
        name = name.removeprefix("$")
        if session is None or name not in session.variables:
            raise KeyError(f"session {session_id!r} has no variable {name!r}")
        entry = session.variables[name]
        if entry.kind == "inline":
            return entry.value
        if entry.kind == "ref":
            return await entry.value
        return (await entry.value)[entry.index]

    async def variable_refs(self, session_id: str) -> dict:
        """For inspection: which variables are held as object references (name -> ObjectRef hex)."""
        session = self.sessions.get(session_id)
        if session is None:
            return {}
        return {name: e.value.hex() for name, e in session.variables.items() if e.is_reference}

    async def held_object_ids(self) -> list[str]:
        """Object ids this router still references (ownership table); proves that a release freed objects."""
        counts = ray._private.worker.global_worker.core_worker.get_all_reference_counts()
        return [
            key.decode() if isinstance(key, bytes) else key.hex() if hasattr(key, "hex") else str(key)
            for key in counts
        ]

    # ---------------------------------------------------------------- calls
    def _resolve(self, spec: Any, bound: dict, session: Session | None, want_digests: bool):
        kwargs, slots, resolved, digests = {}, [], [], {}
        params = {p.name: p for p in spec.params}
        for name, value in bound.items():
            entry = None
            if isinstance(value, Blob):
                entry = Entry("ref", value.ref, value.digest, value.nbytes, value.summary)
            elif is_variable_reference(value):
                if session is None:
                    return None, error_output(
                        ErrorKind.UNKNOWN_VARIABLE,
                        f"argument {name!r} refers to {value} but the call has no session. "
                        f"Expected: {spec.signature()}",
                    )
                entry = session.variables.get(value[1:])
                if entry is None:
                    known = ", ".join("$" + v for v in session.variables) or "none yet"
                    return None, error_output(
                        ErrorKind.UNKNOWN_VARIABLE,
                        f"unknown variable {value} for argument {name!r}; "
                        f"variables in this conversation: {known}. "
                        f"Expected: {spec.signature()}",
                    )
            elif params[name].kind == IMAGE and isinstance(value, int) and not isinstance(value, bool):
                count = len(session.images) if session else 0
                if not -count <= value < count:
                    held = f"images 0-{count - 1}" if count else "no images"
                    return None, error_output(
                        ErrorKind.INVALID_VALUE,
                        f"image index {value} for argument {name!r} is out of range: "
                        f"the conversation holds {held}. "
                        f"Expected: {spec.signature()}",
                    )
                entry = session.images[value].materialize(self.config.large_value_bytes)
            elif (
                isinstance(value, dict)
                and session is not None
                and any(map(is_variable_reference, value.values()))
            ):
                # "$name" inside an object argument (code_executor's variables): small session values inline
                # (large values stay references: the code sees the name and gets an explanation from the tool)
                value = dict(value)
                for key, item in value.items():
                    if not is_variable_reference(item):
                        continue
                    held = session.variables.get(item[1:])
                    if held is None:
                        known = ", ".join("$" + v for v in session.variables) or "none yet"
                        return None, error_output(
                            ErrorKind.UNKNOWN_VARIABLE,
                            f"unknown variable {item} in argument {name!r} (key {key!r}); "
                            f"variables in this conversation: {known}. Expected: {spec.signature()}",
                        )
                    if held.kind == "inline":
                        value[key] = held.value
            if entry is None:
                kwargs[name] = value
                if want_digests:
                    digests[name] = content_digest(value)
                continue
            digests[name] = entry.digest
            if entry.kind == "inline":
                kwargs[name] = entry.value
            else:
                slots.append((name, len(resolved), entry.index))
                resolved.append(entry.value)
        return (kwargs, slots, resolved, digests), None

    async def call(
        self,
        name: str,
        arguments: dict | None = None,
        session_id: str | None = None,
        timeout_s: float | None = None,
        client_id: str | None = None,
    ) -> ToolOutput:
        """Run one call. ``client_id`` (Ray-path calls) ties the call to that client's lease."""
        started = time.perf_counter()
        if client_id is not None:
            self._leases[client_id] = time.monotonic() + self.config.client_lease_s
            task, ticket = asyncio.current_task(), _Ticket()
            tasks = self._client_tasks.setdefault(client_id, {})
            tasks[task] = ticket
            try:
                return await self._call_counted(name, arguments, session_id, timeout_s, started, ticket)
            except asyncio.CancelledError:
                if task not in self._lapsed:
                    raise  # the caller cancelled (ray.cancel)
                self._lapsed.discard(task)
                task.uncancel()
                return error_output(
                    ErrorKind.CANCELLED,
                    f"{name} was dropped: its caller sent no heartbeat for {self.config.client_lease_s:g} s",
                )
            finally:
                tasks.pop(task, None)
        return await self._call_counted(name, arguments, session_id, timeout_s, started)

    async def _call_counted(
        self,
        name: str,
        arguments: dict | None,
        session_id: str | None,
        timeout_s: float | None,
        started: float,
        ticket: _Ticket | None = None,
    ) -> ToolOutput:
        arguments = arguments or {}
        public = public_name(str(name))
        tool, _, method = public.partition(".")
        pool = self.pools.get(tool)
        if pool is None:
            return error_output(
                ErrorKind.UNKNOWN_TOOL,
                f"unknown tool {tool!r}; available tools: {', '.join(sorted(self.pools))}",
            )
        spec = pool.specs.get(method)
        if spec is None:
            methods = ", ".join(f"{tool}.{m}" for m in sorted(pool.specs))
            return error_output(
                ErrorKind.UNKNOWN_METHOD, f"tool {tool!r} has no method {method!r}; methods: {methods}"
            )
        pool.stats["calls"] += 1
        try:
            output = await self._call(pool, spec, arguments, session_id, timeout_s, ticket)
        except Exception as error:  # a bug or an unpicklable argument must not reach the caller as a crash
            logger.exception("call %s failed in the router", spec.name)
            output = error_output(
                ErrorKind.TOOL_EXCEPTION,
                f"{spec.name} could not be run: "
                f"{type(error).__name__}: {error}. Expected: {spec.signature()}",
            )
        elapsed = (time.perf_counter() - started) * 1000
        pool.latencies_ms.append(elapsed)
        if output.error:
            pool.stats["errors"] += 1
        output.metadata["latency_ms"] = elapsed
        return output

    async def _call(
        self,
        pool: ToolPool,
        spec: Any,
        arguments: dict,
        session_id: str | None,
        timeout_s: float | None,
        ticket: _Ticket | None = None,
    ) -> ToolOutput:
        bound, problem = bind_arguments(spec, arguments)
        if problem:
            return error_output(ErrorKind.BAD_ARGUMENTS, bad_arguments_text(spec, problem))
        session = self._session(session_id)
        if session is not None:
            session.calls += 1
            session.last_used = time.time()
        cacheable = (
            self.caching and spec.options.deterministic and pool.config.cache and self.cache.max_bytes > 0
        )
        resolution, error = self._resolve(spec, bound, session, cacheable)
        if error is not None:
            return error
        kwargs, slots, resolved, digests = resolution
        key = cache_key(spec.name, digests) if cacheable else None
        timeout = (
            timeout_s or spec.options.timeout_s or pool.config.timeout_s or self.config.default_timeout_s
        )

        if key is not None:
            cached = self.cache.get(key)
            if cached is not None:
                pool.stats["cache_hits"] += 1
                return self._finish(spec, session, *cached, key, cached=True)
        item = self._inflight.get(key) if key is not None else None
        owner = item is None
        if not owner:
            pool.stats["coalesced"] += 1
            item.waiters += 1
        else:
            future = asyncio.get_running_loop().create_future()
            item = WorkItem(spec, kwargs, slots, resolved, future, lane=session_id or "")
            if key is not None:
                self._inflight[key] = item
                future.add_done_callback(lambda _f, k=key: self._inflight.pop(k, None))
            pool.submit(item)
        if ticket is not None:
            ticket.item = item
        try:
            header, bulk, pictures = await _wait(item.future, timeout)
        except asyncio.TimeoutError:
            self._abandon(pool, item, timed_out=True)
            return self._timeout(spec, timeout)
        except asyncio.CancelledError:
            self._abandon(pool, item, timed_out=False)
            raise
        if owner and key is not None and not header["error"]:
            nbytes = header["images_nbytes"] + header["bulk_nbytes"] + 1024
            self.cache.put(key, (header, bulk, pictures), nbytes)
        output = self._finish(spec, session, header, bulk, pictures, key, cached=not owner)
        output.metadata["queue_ms"] = ((item.started or item.enqueued) - item.enqueued) * 1000
        return output

    def _abandon(self, pool: ToolPool, item: WorkItem, timed_out: bool) -> None:
        """A caller stopped waiting (timeout, cancel, gone); drop the call when nobody else waits on it."""
        item.waiters -= 1
        if item.waiters > 0:
            return
        if item.started is None:
            item.cancelled = True
            pool.drop(item)
            self.calls_dropped += 1
            if not item.future.done():
                item.future.cancel()
        elif timed_out and pool.config.restart_on_timeout:
            pool.kill_running(item)

    @staticmethod
    def _timeout(spec: Any, timeout: float) -> ToolOutput:
        return error_output(
            ErrorKind.TIMEOUT,
            f"{spec.name} did not finish within {timeout:g} s; try again or use another tool. "
            f"Expected: {spec.signature()}",
        )

    def _finish(
        self,
        spec: Any,
        session: Session | None,
        header: dict,
        bulk: Any,
        pictures: Any,
        key: str | None,
        cached: bool,
    ) -> ToolOutput:
        """Store a result's variables and images in the session; build the caller's ToolOutput.

        Large images stay in ``pictures`` (an ObjectRef the router never fetches); the output carries
        a placeholder for each, which the client fills with one fetch from the object store.
        """
        metadata = {
            "tool": spec.tool,
            "method": spec.method,
            "cached": cached,
            "exec_ms": header.get("exec_ms"),
            "pid": header.get("pid"),
            "batch_size": header.get("batch_size", 1),
            "stored": session is not None,
        }
        if header["error"]:
            return ToolOutput(
                text=header["text"], error=True, error_kind=header["error_kind"], metadata=metadata
            )
        described = {}
        for name, (kind, payload, nbytes, summary) in header["variables"].items():
            described[name] = summary
            if session is None:
                continue
            if kind == "bulk":
                entry = Entry("bulk", bulk, _derived_digest(key, "var/" + name), nbytes, summary, payload)
            else:
                entry = Entry("inline", payload, content_digest(payload), nbytes, summary)
            session.variables[name] = entry
        images, pending, indices = [], [], []
        for position, (kind, payload, nbytes, summary) in enumerate(header["images"]):
            digest = _derived_digest(key, f"image/{position}")
            if kind == "bulk":
                images.append(None)
                pending.append((position, payload))
                entry = Entry("bulk", pictures, digest, nbytes, summary, payload)
            else:
                images.append(payload)
                entry = Entry("inline", payload, digest, nbytes, summary)
            if session is not None:
                session.images.append(entry)
                indices.append(len(session.images) - 1)
        value_kind, value_payload, _, _ = header["value"]
        output = ToolOutput(
            text=header["text"], images=images, variables=described, image_indices=indices, metadata=metadata
        )
        if pending:
            output._pending_images = (pictures, pending)
        if value_kind == "bulk":
            output._value_ref = (bulk, value_payload)
        else:
            output.value = value_payload
        return output

    # ---------------------------------------------------------------- reporting
    async def status(self) -> dict:
        return {
            "name": self.config.name,
            "pid": os.getpid(),
            "uptime_s": round(time.time() - self.started, 1),
            "ready": self._ready,
            "tools": {name: pool.status() for name, pool in self.pools.items()},
            "sessions": {
                "count": len(self.sessions),
                "bytes": sum(s.nbytes() for s in self.sessions.values()),
            },
            "cache": self.cache.stats(),
            "clients": {
                "lane": self.lane.path if self.lane else None,
                "lane_connections": self.lane.connections if self.lane else 0,
                "lane_calls": self.lane.calls if self.lane else 0,
                "ray_leases": len(self._leases),
                "gone": {"lane": self.lane.gone if self.lane else 0, "ray": self.clients_gone},
                "calls_dropped": self.calls_dropped,
                "parked": len(self._parked),
            },
        }
