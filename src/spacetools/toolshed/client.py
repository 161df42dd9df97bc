"""The Toolshed client: start a router on Ray or attach to one by name, then call tools.

`Toolshed` is a thin handle on the named router actor; it works from any process attached to the
same Ray cluster. Calls are coroutines (`await ts.call(...)`) with `*_sync` twins for plain code.
Large arguments are put in the object store here and passed by reference. On the router's node,
calls travel over the local lane (a Unix socket, see ``lane.py``) rather than a Ray call; calls
that go through Ray keep a heartbeat lease, so that the router drops them if this process dies.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import os
import threading
import time
import uuid
import weakref
from collections.abc import Iterable, Sequence
from typing import Any

import ray

from spacetools.toolshed.config import DEFAULT_NAME, NAMESPACE, ToolshedConfig, load_config
from spacetools.toolshed.lane import HoldsReference, LaneClient
from spacetools.toolshed.outputs import ErrorKind, ToolOutput, error_output
from spacetools.toolshed.payload import content_digest, estimate_nbytes, summarize
from spacetools.toolshed.router import Blob, ToolshedRouter
from spacetools.toolshed.schema import (
    MethodSpec,
    anthropic_schema,
    hermes_tools_block,
    openai_schema,
    public_name,
)

__all__ = ["LANE_ENV", "Toolshed", "ToolshedNoReply", "connect", "ensure_ray", "router_actor_name", "serve", "stop"]

logger = logging.getLogger(__name__)

LANE_ENV = "SPACETOOLS_TOOLSHED_LANE"  # "0": this process calls the router through Ray only


def _lost_reply(name: str, waited_s: float) -> ToolOutput:
    """The answer to a call whose reply never came: the router answers every call within its time limit, so
    one that has not by then plus a grace was lost (a frozen router, a dropped message); waiting on would hang
    the caller's rollout for good."""
    logger.warning("Toolshed call %s: no reply within %.0f s; answering it with a timeout error", name, waited_s)
    return error_output(
        ErrorKind.TIMEOUT,
        f"{name} got no reply from the Toolshed router within {waited_s:g} s; try again or use another tool.",
    )


class ToolshedNoReply(TimeoutError):
    """A router method (a session's creation or release, a variable, the status) got no reply within the
    router's ``reply_grace_s``: the router is frozen or the reply was lost. Tool calls never raise it; theirs
    come back as timeout errors (:func:`_lost_reply`)."""

    def __init__(self, method: str, waited_s: float):
        super().__init__(f"the Toolshed router did not answer {method} within {waited_s:g} s (reply_grace_s)")
        self.method, self.waited_s = method, waited_s

    def __reduce__(self):  # crosses Ray and process boundaries whole (the default passes only the message)
        return (type(self), (self.method, self.waited_s))


#: Router methods that may take longer than the reply grace: they wait on the tools themselves.
_UNBOUNDED_METHODS = frozenset({"call", "shutdown"})


def router_actor_name(name: str) -> str:
    return f"toolshed:{name}"


def ensure_ray(address: str | None = None, **init_kwargs: Any) -> None:
    """Attach to Ray (``address``) or start a local cluster, once per process.

    Ray's token auth is off for local clusters unless the caller set RAY_AUTH_MODE: ``spacetools/__init__.py`` sets
    that default before Ray is imported. It is not set here: Ray has read it on import, and the cluster's processes,
    started now, would read another mode than this client (every start failed so).
    """
    if ray.is_initialized():
        return
    init_kwargs.setdefault("include_dashboard", False)
    init_kwargs.setdefault("log_to_driver", True)
    init_kwargs.setdefault("namespace", NAMESPACE)
    if address is not None:
        for local_only in ("num_cpus", "num_gpus", "object_store_memory", "_temp_dir", "include_dashboard"):
            init_kwargs.pop(local_only, None)
    ray.init(address=address, **init_kwargs)


def serve(
    config: str | dict | ToolshedConfig,
    *,
    name: str | None = None,
    address: str | None = None,
    detached: bool = True,
    replace: bool = False,
    embedded: bool = False,
    tools: Sequence[str] | None = None,
    **init_kwargs: Any,
) -> Toolshed:
    """Start a Toolshed (router and tool pools) and return a client once every pool is ready.

    Args:
        config: a tool-config YAML path, dict or :class:`ToolshedConfig`.
        name: router name (default: the config's ``toolshed.name``); other processes attach with it.
        address: Ray cluster address; None starts or reuses a local cluster.
        detached: keep serving after this process exits (on a cluster that outlives it).
        replace: stop a running Toolshed of the same name first (otherwise an error).
        embedded: run the router inside this process (on a background event loop) instead of as a
            named actor: one Ray hop per call instead of two, but only this process can call it.
        tools: serve only these tools of the config (a job that points only starts no depth or grasp actors).
    """
    config = load_config(config)
    if tools is not None:
        config = config.only(tools)
    name = name or config.name
    config.name = name
    ensure_ray(address, **init_kwargs)
    if embedded:
        loop = _background_loop()
        router = ToolshedRouter(config)
        sizes = asyncio.run_coroutine_threadsafe(router.start(), loop).result()
        logger.info("Toolshed %r serving in-process %s", name, sizes)
        return Toolshed(_EmbeddedBackend(router, loop), name)
    actor_name = router_actor_name(name)
    existing = _lookup(actor_name)
    if existing is not None:
        if not replace:
            raise RuntimeError(f"a Toolshed named {name!r} is already running; stop it or pass replace=True")
        stop(name)
    options = {
        "name": actor_name,
        "namespace": NAMESPACE,
        "num_cpus": 0,
        "max_concurrency": 100_000,
        "max_restarts": 0,
    }
    if detached:
        options["lifetime"] = "detached"
    router = ray.remote(ToolshedRouter).options(**options).remote(config)
    try:
        sizes = ray.get(router.start.remote(True))
    except Exception:
        ray.kill(router)
        raise
    logger.info("Toolshed %r serving %s", name, sizes)
    return Toolshed(router, name)


_LOOP: asyncio.AbstractEventLoop | None = None
_LOOP_LOCK = threading.Lock()


_LOOP_PID: int | None = None


def _background_loop() -> asyncio.AbstractEventLoop:
    """One daemon event-loop thread per process: embedded routers and synchronous lane calls run on it."""
    global _LOOP, _LOOP_PID
    with _LOOP_LOCK:
        if _LOOP is None or _LOOP.is_closed() or _LOOP_PID != os.getpid():  # (a forked child has no thread)
            _LOOP, _LOOP_PID = asyncio.new_event_loop(), os.getpid()
            threading.Thread(target=_LOOP.run_forever, name="toolshed-router", daemon=True).start()
        return _LOOP


def _lookup(actor_name: str) -> Any:
    try:
        return ray.get_actor(actor_name, namespace=NAMESPACE)
    except ValueError:
        return None


def connect(
    name: str = DEFAULT_NAME,
    *,
    address: str | None = "auto",
    local_lane: bool | None = None,
    **init_kwargs: Any,
) -> Toolshed:
    """Attach to a running Toolshed by name (from any process on the cluster).

    ``local_lane=False`` makes every call a Ray actor call even on the router's node.
    """
    ensure_ray(address, **init_kwargs)
    router = _lookup(router_actor_name(name))
    if router is None:
        raise LookupError(
            f"no Toolshed named {name!r} on this Ray cluster (start one with `spacetools toolshed serve`)"
        )
    return Toolshed(router, name, local_lane=local_lane)


def stop(name: str = DEFAULT_NAME) -> bool:
    """Stop a Toolshed: end its pools and router. Returns False when none was running."""
    router = _lookup(router_actor_name(name))
    if router is None:
        return False
    try:
        ray.get(router.shutdown.remote(), timeout=60)
    finally:
        ray.kill(router)
    return True


def _lane_wanted(local_lane: bool | None) -> bool:
    if local_lane is not None:
        return bool(local_lane)
    return os.environ.get(LANE_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


class _Heartbeat:
    """One daemon thread per process renewing the leases of clients with Ray-path calls in flight."""

    def __init__(self) -> None:
        self.backends: weakref.WeakSet = weakref.WeakSet()
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.thread: threading.Thread | None = None

    def watch(self, backend: _ActorBackend) -> None:
        if backend in self.backends and self.thread is not None:
            return
        with self.lock:
            self.backends.add(backend)
            if self.thread is None or not self.thread.is_alive():
                self.thread = threading.Thread(target=self._run, name="toolshed-heartbeat", daemon=True)
                self.thread.start()
        self.wake.set()  # a shorter lease may have joined

    def _run(self) -> None:
        while True:
            backends = list(self.backends)
            for backend in backends:
                if backend.ray_inflight > 0:
                    try:
                        backend.handle.renew_lease.remote(backend.client_id)  # fire and forget
                    except Exception as error:  # noqa: BLE001 - the router is gone: its calls fail on their own
                        logger.debug("Toolshed heartbeat failed: %r", error)
            interval = min([b.lease_s / 4 for b in backends] or [1.0])
            self.wake.wait(max(0.05, interval))
            self.wake.clear()


_HEARTBEAT = _Heartbeat()


class _ActorBackend:
    """Calls the named router actor: over the local lane where it can, otherwise as Ray actor calls."""

    def __init__(self, handle: Any, local_lane: bool | None = None):
        self.handle = handle
        self.client_id = uuid.uuid4().hex
        self.lane_wanted = _lane_wanted(local_lane)
        self.lease_s = 10.0
        self.ray_inflight = 0
        self._counter_lock = threading.Lock()
        self._address: dict | None = None  # the router's lane address, fetched once
        self._lanes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # event loop -> LaneClient

    # -------------------------------------------------------------- plain router methods
    def submit(self, method: str, *args: Any) -> Any:
        return getattr(self.handle, method).remote(*args)

    def _method_deadline_s(self, method: str) -> float | None:
        """How long a router method may wait for its reply: the router's reply grace (None: unbounded)."""
        if method in _UNBOUNDED_METHODS:
            return None
        return float((self._address or {}).get("reply_grace_s") or 60.0)

    async def call(self, method: str, *args: Any) -> Any:
        """A router method's reply; :class:`ToolshedNoReply` when it has not come within the reply grace."""
        ref = self.submit(method, *args)
        deadline = self._method_deadline_s(method)
        try:
            async with asyncio.timeout(deadline):
                return await ref
        except asyncio.CancelledError:
            ray.cancel(ref)  # the router drops the call if it is still queued
            raise
        except TimeoutError:
            ray.cancel(ref)
            raise ToolshedNoReply(method, deadline) from None

    def call_sync(self, method: str, *args: Any) -> Any:
        ref = self.submit(method, *args)
        deadline = self._method_deadline_s(method)
        try:
            return ray.get(ref, timeout=deadline)
        except ray.exceptions.GetTimeoutError:
            ray.cancel(ref)
            raise ToolshedNoReply(method, deadline) from None

    def stop(self, name: str) -> bool:
        for lane in list(self._lanes.values()):
            if isinstance(lane, LaneClient) and lane.loop is _LOOP:
                _LOOP.call_soon_threadsafe(lane.close)
        return stop(name)

    # -------------------------------------------------------------- tool calls
    def _lane_path(self, address: dict) -> str | None:
        path = address.get("path")
        if not path or not self.lane_wanted:
            return None
        if address.get("node_id") != ray.get_runtime_context().get_node_id() or not os.path.exists(path):
            return None
        return path

    def _learn_address(self, address: dict) -> None:
        self.lease_s = float(address.get("lease_s") or self.lease_s)
        self._address = address

    async def _know_address(self) -> None:
        """Fetch the router's lane address and limits once (within the default grace, as any router method)."""
        if self._address is None:
            self._learn_address(await self.call("lane_address"))

    def _know_address_sync(self) -> None:
        if self._address is None:
            self._learn_address(self.call_sync("lane_address"))

    def _deadline_s(self, timeout_s: Any) -> float:
        """How long a call may wait for its reply: its own limit (or the router's largest) plus the grace."""
        address = self._address or {}
        limit = timeout_s or address.get("call_timeout_s") or 300.0
        return float(limit) + float(address.get("reply_grace_s") or 60.0)

    async def _lane(self) -> LaneClient | None:
        """This event loop's connection to the router (opened on first use); None: use Ray."""
        if not self.lane_wanted:
            return None
        loop = asyncio.get_running_loop()
        lane = self._lanes.get(loop)
        if isinstance(lane, LaneClient) and not lane.closed:
            return lane
        if lane is False:
            return None
        if isinstance(lane, asyncio.Future):  # another coroutine of this loop is connecting
            return await asyncio.shield(lane)
        for stale in [other for other in list(self._lanes) if other.is_closed()]:
            self._lanes.pop(stale, None)  # connections of finished event loops (asyncio.run)
        opening = loop.create_future()
        self._lanes[loop] = opening
        lane, settled = None, False
        try:
            await self._know_address()
            path = self._lane_path(self._address)
            if path is not None:
                lane = await LaneClient.open(path)
            settled = True
        except Exception as error:  # noqa: BLE001 - no lane here: Ray calls work everywhere
            logger.info("Toolshed local lane unavailable (%s); using Ray calls", error)
            settled = True
        finally:
            if settled:
                self._lanes[loop] = lane if lane is not None else False
            else:  # cancelled while connecting: the next call tries again
                self._lanes.pop(loop, None)
            opening.set_result(lane)
        return lane

    async def _ray_call(self, name: str, arguments: dict, session: Any, timeout_s: Any) -> ToolOutput:
        await self._know_address()  # the lease length decides the heartbeat interval
        self._enter_ray()
        try:
            return await self.call("call", name, arguments, session, timeout_s, self.client_id)
        finally:
            self._leave_ray()

    def _enter_ray(self) -> None:
        with self._counter_lock:
            self.ray_inflight += 1
        _HEARTBEAT.watch(self)

    def _leave_ray(self) -> None:
        with self._counter_lock:
            self.ray_inflight -= 1

    async def call_tool(self, name: str, arguments: dict, session: Any, timeout_s: Any) -> ToolOutput:
        """One tool call: over this loop's lane when nothing in it is a Ray reference, else through Ray.

        A reply that has not come within the call's deadline (:meth:`_deadline_s`) is answered as a timeout,
        and the call is cancelled (over the lane, or with ``ray.cancel``).
        """
        await self._know_address()
        deadline = self._deadline_s(timeout_s)
        try:
            async with asyncio.timeout(deadline):
                return await self._call_tool(name, arguments, session, timeout_s)
        except TimeoutError:
            return _lost_reply(name, deadline)

    async def _call_tool(self, name: str, arguments: dict, session: Any, timeout_s: Any) -> ToolOutput:
        lane = None if _holds_blob(arguments) else await self._lane()
        if lane is not None:
            try:
                status, payload = await lane.request((name, arguments, session, timeout_s))
            except HoldsReference:
                pass  # a reference nested in an argument: Ray must carry it
            except ConnectionError:
                if self._lanes.get(asyncio.get_running_loop()) is lane:
                    del self._lanes[asyncio.get_running_loop()]
                raise
            else:
                if status == "ok":
                    return payload
                if status == "parked":
                    return await self.handle.take_parked.remote(payload)
                return error_output(ErrorKind.TOOL_EXCEPTION, f"{name} could not be returned: {payload}")
        return await self._ray_call(name, arguments, session, timeout_s)

    def _sync_lane_loop(self) -> asyncio.AbstractEventLoop | None:
        """The background loop that carries synchronous calls over the lane (None: use Ray)."""
        if not self.lane_wanted or threading.current_thread().name == "toolshed-router":
            return None
        self._know_address_sync()
        if self._lane_path(self._address) is None:
            return None
        return _background_loop()

    def call_tool_sync(self, name: str, arguments: dict, session: Any, timeout_s: Any) -> ToolOutput:
        loop = self._sync_lane_loop()
        if loop is not None:
            return asyncio.run_coroutine_threadsafe(
                self.call_tool(name, arguments, session, timeout_s), loop
            ).result()
        self._know_address_sync()
        return self._ray_calls_sync([(name, arguments, session, timeout_s)])[0]

    def _ray_calls_sync(self, calls: list) -> list:
        """Ray-path calls, each answered within its deadline (a lost reply becomes a timeout error)."""
        self._enter_ray()
        try:
            refs = [self.submit("call", *call, self.client_id) for call in calls]
            started, outputs = time.monotonic(), []
            for ref, call in zip(refs, calls):
                deadline = self._deadline_s(call[3])
                try:
                    outputs.append(ray.get(ref, timeout=max(0.0, started + deadline - time.monotonic())))
                except ray.exceptions.GetTimeoutError:
                    ray.cancel(ref)
                    outputs.append(_lost_reply(call[0], deadline))
            return outputs
        finally:
            self._leave_ray()

    def call_tools_sync(self, calls: list) -> list:
        loop = self._sync_lane_loop()
        if loop is not None:

            async def gather() -> list:
                return list(await asyncio.gather(*[self.call_tool(*call) for call in calls]))

            return asyncio.run_coroutine_threadsafe(gather(), loop).result()
        self._know_address_sync()
        return self._ray_calls_sync(calls)


def _holds_blob(arguments: dict) -> bool:
    return any(isinstance(value, Blob) for value in arguments.values())


class _EmbeddedBackend:
    """Calls a router living on this process's background event loop."""

    def __init__(self, router: ToolshedRouter, loop: asyncio.AbstractEventLoop):
        self.router, self.loop = router, loop

    def submit(self, method: str, *args: Any) -> concurrent.futures.Future:
        return asyncio.run_coroutine_threadsafe(getattr(self.router, method)(*args), self.loop)

    def _method_deadline_s(self, method: str) -> float | None:
        return None if method in _UNBOUNDED_METHODS else self.router.config.reply_grace_s

    async def call(self, method: str, *args: Any) -> Any:
        """A router method's reply; :class:`ToolshedNoReply` when it has not come within the reply grace."""
        future = self.submit(method, *args)
        deadline = self._method_deadline_s(method)
        try:
            async with asyncio.timeout(deadline):
                return await asyncio.wrap_future(future)
        except asyncio.CancelledError:
            future.cancel()
            raise
        except TimeoutError:
            future.cancel()
            raise ToolshedNoReply(method, deadline) from None

    def call_sync(self, method: str, *args: Any) -> Any:
        self._refuse_router_thread()
        future = self.submit(method, *args)
        deadline = self._method_deadline_s(method)
        try:
            return future.result(timeout=deadline)
        except concurrent.futures.TimeoutError:
            future.cancel()
            raise ToolshedNoReply(method, deadline) from None

    @staticmethod
    def _refuse_router_thread() -> None:
        if threading.current_thread().name == "toolshed-router":
            raise RuntimeError(
                "synchronous Toolshed calls cannot run on the router's own event loop; use await"
            )

    def _deadline_s(self, timeout_s: Any) -> float:
        return float(timeout_s or self.router.call_timeout_s()) + self.router.config.reply_grace_s

    async def call_tool(self, name: str, arguments: dict, session: Any, timeout_s: Any) -> ToolOutput:
        deadline = self._deadline_s(timeout_s)
        try:
            async with asyncio.timeout(deadline):
                return await self.call("call", name, arguments, session, timeout_s)
        except TimeoutError:
            return _lost_reply(name, deadline)

    def call_tool_sync(self, name: str, arguments: dict, session: Any, timeout_s: Any) -> ToolOutput:
        return self.call_tools_sync([(name, arguments, session, timeout_s)])[0]

    def call_tools_sync(self, calls: list) -> list:
        self._refuse_router_thread()
        futures = [self.submit("call", *call) for call in calls]
        started, outputs = time.monotonic(), []
        for future, call in zip(futures, calls):
            deadline = self._deadline_s(call[3])
            try:
                outputs.append(future.result(timeout=max(0.0, started + deadline - time.monotonic())))
            except concurrent.futures.TimeoutError:
                future.cancel()
                outputs.append(_lost_reply(call[0], deadline))
        return outputs

    def stop(self, name: str) -> bool:
        asyncio.run_coroutine_threadsafe(self.router.shutdown(), self.loop).result(timeout=60)
        return True


class Toolshed:
    """Client handle. Picklable: pass it to Ray tasks or other actors and call from there."""

    def __init__(
        self,
        router: Any,
        name: str = DEFAULT_NAME,
        large_value_bytes: int = 64 * 1024,
        local_lane: bool | None = None,
    ):
        """``local_lane``: call over the router's Unix socket when on its node (default: yes, unless
        the environment sets ``SPACETOOLS_TOOLSHED_LANE=0``); False forces Ray actor calls."""
        self._backend = (
            router
            if isinstance(router, (_ActorBackend, _EmbeddedBackend))
            else _ActorBackend(router, local_lane)
        )
        self.name = name
        self.large_value_bytes = large_value_bytes
        self.local_lane = local_lane
        #: Shared by the jobs of a workflow run (:func:`spacetools.toolshed.host.job_toolshed`): close() leaves it up.
        self.shared = False
        self._specs: dict[str, MethodSpec] | None = None

    @property
    def embedded(self) -> bool:
        return isinstance(self._backend, _EmbeddedBackend)

    def __reduce__(self):
        if self.embedded:
            raise TypeError(
                "an embedded Toolshed lives in one process; serve it with embedded=False to share it"
            )
        return (Toolshed, (self._backend.handle, self.name, self.large_value_bytes, self.local_lane))

    @classmethod
    def connect(cls, name: str = DEFAULT_NAME, **kwargs: Any) -> Toolshed:
        return connect(name, **kwargs)

    @classmethod
    def serve(cls, config: Any, **kwargs: Any) -> Toolshed:
        return serve(config, **kwargs)

    # ---------------------------------------------------------------- schemas
    def specs(self) -> dict[str, MethodSpec]:
        """Every exposed method, keyed ``tool.method``."""
        if self._specs is None:
            self._specs = self._backend.call_sync("specs")
        return self._specs

    def schemas(self, format: str = "openai", tools: Iterable[str] | None = None) -> Any:
        """Schemas of the exposed methods: ``openai``, ``anthropic`` (lists) or ``hermes`` (a text block).

        ``tools`` restricts to the named tools (``"depth"``) or methods (``"depth.estimate"``).
        """
        specs = self.select(tools)
        if format == "openai":
            return [openai_schema(spec) for spec in specs]
        if format == "anthropic":
            return [anthropic_schema(spec) for spec in specs]
        if format == "hermes":
            return hermes_tools_block(specs)
        raise ValueError(f"unknown schema format {format!r}; expected openai, anthropic or hermes")

    def select(self, tools: Iterable[str] | None = None) -> list[MethodSpec]:
        specs = self.specs()
        if tools is None:
            return list(specs.values())
        wanted = [public_name(t) for t in tools]
        chosen = [s for s in specs.values() if s.name in wanted or s.tool in wanted]
        missing = [w for w in wanted if not any(s.name == w or s.tool == w for s in chosen)]
        if missing:
            raise KeyError(f"unknown tools {missing}; available: {sorted(specs)}")
        return chosen

    # ---------------------------------------------------------------- calls
    def _prepare(self, name: str, arguments: dict) -> dict:
        """Put large argument values in the object store so they travel by reference."""
        prepared = {}
        deterministic = None
        for key, value in arguments.items():
            if isinstance(value, Blob):
                prepared[key] = value
            elif (
                not isinstance(value, (str, int, float, bool, type(None)))
                and estimate_nbytes(value) >= self.large_value_bytes
            ):
                if deterministic is None:
                    spec = self.specs().get(public_name(name))
                    deterministic = bool(spec and spec.options.deterministic)
                digest = content_digest(value) if deterministic else os.urandom(16).hex()
                prepared[key] = Blob(ray.put(value), digest, estimate_nbytes(value), summarize(value))
            else:
                prepared[key] = value
        return prepared

    async def call(
        self, name: str, /, session: str | None = None, *, timeout_s: float | None = None, **arguments: Any
    ) -> ToolOutput:
        """Call ``tool.method`` (or ``tool__method``) with keyword arguments; tool failures never raise."""
        return await self.call_with(name, arguments, session=session, timeout_s=timeout_s)

    async def call_with(
        self, name: str, arguments: dict | None, session: str | None = None, timeout_s: float | None = None
    ) -> ToolOutput:
        """Like :meth:`call` with the arguments as a dict (as parsed from a model's tool call)."""
        output = await self._backend.call_tool(name, self._prepare(name, arguments or {}), session, timeout_s)
        return await output.resolve_images_async()

    async def call_many(self, calls: Iterable[tuple]) -> list[ToolOutput]:
        """Run ``(name, arguments, session)`` calls concurrently; results in order."""
        return list(await asyncio.gather(*[self.call_with(*call) for call in calls]))

    def call_sync(
        self, name: str, /, session: str | None = None, *, timeout_s: float | None = None, **arguments: Any
    ) -> ToolOutput:
        return self.call_with_sync(name, arguments, session=session, timeout_s=timeout_s)

    def call_with_sync(
        self, name: str, arguments: dict | None, session: str | None = None, timeout_s: float | None = None
    ) -> ToolOutput:
        output = self._backend.call_tool_sync(name, self._prepare(name, arguments or {}), session, timeout_s)
        return output.resolve_images()

    def call_many_sync(self, calls: Iterable[tuple]) -> list[ToolOutput]:
        outputs = self._backend.call_tools_sync(
            [(name, self._prepare(name, args or {}), session, None) for name, args, session in calls]
        )
        return [output.resolve_images() for output in outputs]

    # ---------------------------------------------------------------- sessions
    def put(self, value: Any) -> Blob:
        """Put a value in the object store once, to pass it to many calls (e.g. a GRPO group's image)."""
        return Blob(ray.put(value), content_digest(value), estimate_nbytes(value), summarize(value))

    def _images(self, images: Iterable[Any] | None) -> list:
        prepared = []
        for image in images or []:
            if isinstance(image, Blob):
                prepared.append(image)
                continue
            nbytes = estimate_nbytes(image)
            if nbytes >= self.large_value_bytes:
                prepared.append(Blob(ray.put(image), content_digest(image), nbytes, summarize(image)))
            else:
                prepared.append(image)
        return prepared

    async def create_session(self, images: Iterable[Any] | None = None, session_id: str | None = None) -> str:
        """Open a conversation holding ``images`` (indices 0..n-1); returns its session id."""
        return await self._backend.call("create_session", session_id, self._images(images))

    def create_session_sync(self, images: Iterable[Any] | None = None, session_id: str | None = None) -> str:
        return self._backend.call_sync("create_session", session_id, self._images(images))

    async def ensure_session(self, session: str, images: Iterable[Any] | None = None) -> bool:
        """Create ``session`` with ``images`` unless it already exists (several adapters may share one)."""
        return await self._backend.call("ensure_session", session, self._images(images))

    async def add_images(self, session: str, images: Iterable[Any]) -> list[int]:
        return await self._backend.call("add_images", session, self._images(images))

    async def release_session(self, session: str) -> bool:
        return await self._backend.call("release_session", session)

    def release_session_sync(self, session: str) -> bool:
        return self._backend.call_sync("release_session", session)

    async def get_variable(self, session: str, name: str) -> Any:
        return await self._backend.call("get_variable", session, name)

    def get_variable_sync(self, session: str, name: str) -> Any:
        return self._backend.call_sync("get_variable", session, name)

    def describe_session(self, session: str) -> dict | None:
        return self._backend.call_sync("describe_session", session)

    # ---------------------------------------------------------------- operations
    def status(self) -> dict:
        return self._backend.call_sync("status")

    def set_caching(self, enabled: bool, clear: bool = False) -> None:
        """Switch the content cache on or off for every tool (``clear`` empties it)."""
        self._backend.call_sync("set_caching", enabled, clear)

    def release_session_nowait(self, session: str) -> None:
        """Release without waiting (safe in ``__del__``)."""
        self._backend.submit("release_session", session)

    def variable_refs(self, session: str) -> dict:
        """Which of a session's variables are held as object references (name -> object id)."""
        return self._backend.call_sync("variable_refs", session)

    def held_object_ids(self) -> list[str]:
        """Object ids the router still references (to check that releases free memory)."""
        return self._backend.call_sync("held_object_ids")

    def stop(self) -> bool:
        return self._backend.stop(self.name)

    def close(self) -> bool:
        """End this process's use: stop the Toolshed unless it is shared with other jobs (then leave it up)."""
        return False if self.shared else self.stop()
