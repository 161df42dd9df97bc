"""The local lane: a Unix-domain socket from same-node clients straight into the router's event loop.

A Ray actor call costs about a millisecond per hop, and a call through the router is two hops
(client -> router -> tool actor). Clients on the router's node send their calls over a socket
instead (~0.1 ms); the router runs them exactly as Ray-delivered calls (sessions, cache, fair queue,
batching, timeouts), and Ray still carries the tool call and every large value. Nothing holding an
ObjectRef crosses the socket (Ray would pin an out-of-band reference forever): such requests go
through Ray, and such results are parked in the router for one Ray fetch. The connection is also
the caller's liveness lease: when it closes (the process died), the router drops its queued calls.
The socket lives in a fresh 0700 directory, so only the router's own user can connect.
"""

from __future__ import annotations

import asyncio
import io
import itertools
import logging
import os
import pickle
import shutil
import struct
import tempfile
from typing import Any

__all__ = ["HoldsReference", "LaneClient", "LaneServer", "decode", "encode"]

logger = logging.getLogger(__name__)

_HEADER = struct.Struct("!I")
MAX_FRAME_BYTES = 1 << 30
_REFERENCE_TYPES: tuple | None = None


class HoldsReference(Exception):
    """The message holds a Ray ObjectRef or actor handle, so it must travel through Ray instead."""


def _reference_types() -> tuple:
    global _REFERENCE_TYPES
    if _REFERENCE_TYPES is None:
        import ray
        from ray.actor import ActorHandle

        _REFERENCE_TYPES = (ray.ObjectRef, ActorHandle)
    return _REFERENCE_TYPES


class _Pickler(pickle.Pickler):
    """A pickler that refuses Ray references instead of serializing them out of band."""

    def reducer_override(self, obj: Any) -> Any:
        if isinstance(obj, _reference_types()):
            raise HoldsReference(type(obj).__name__)
        return NotImplemented


def encode(message: Any) -> bytes:
    """One frame: a 4-byte length, then the pickled message; HoldsReference for Ray references.

    >>> decode(encode(("call", {"x": 1}))[4:])
    ('call', {'x': 1})
    """
    buffer = io.BytesIO()
    buffer.write(b"\0\0\0\0")
    _Pickler(buffer, protocol=pickle.HIGHEST_PROTOCOL).dump(message)
    frame = buffer.getbuffer()
    _HEADER.pack_into(frame, 0, len(frame) - _HEADER.size)
    del frame
    return buffer.getvalue()


def decode(body: bytes) -> Any:
    """The message of one frame body."""
    return pickle.loads(body)


async def _read_frame(reader: asyncio.StreamReader) -> Any:
    (size,) = _HEADER.unpack(await reader.readexactly(_HEADER.size))
    if size > MAX_FRAME_BYTES:
        raise ConnectionError(f"lane frame of {size} bytes exceeds the limit")
    return decode(await reader.readexactly(size))


class LaneServer:
    """The router's end: one task per request, all cancelled when their connection closes.

    ``run(name, arguments, session_id, timeout_s)`` is the router's ``call`` coroutine and
    ``park(output)`` stores a result that holds references and returns a token for ``take_parked``.
    """

    def __init__(self, run: Any, park: Any):
        self._run, self._park = run, park
        self.path: str | None = None
        self._directory: str | None = None
        self._server: asyncio.AbstractServer | None = None
        self.connections = 0
        self.calls = 0
        self.gone = 0  # connections that closed with calls still open

    async def start(self) -> str:
        self._directory = tempfile.mkdtemp(prefix="toolshed-lane-")  # mode 0700: this user only
        self.path = os.path.join(self._directory, "router.sock")
        self._server = await asyncio.start_unix_server(self._serve, path=self.path)
        return self.path

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None
        if self._directory is not None:
            shutil.rmtree(self._directory, ignore_errors=True)
            self._directory = None

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        tasks: dict[int, asyncio.Task] = {}
        self.connections += 1
        try:
            while True:
                request_id, op, payload = await _read_frame(reader)
                if op == "call":
                    task = asyncio.ensure_future(self._answer(request_id, payload, writer))
                    tasks[request_id] = task
                    task.add_done_callback(lambda _t, rid=request_id: tasks.pop(rid, None))
                elif op == "cancel" and payload in tasks:
                    tasks[payload].cancel()
        except (asyncio.IncompleteReadError, ConnectionError, OSError):
            pass  # the client closed the connection or its process died
        except Exception:
            logger.exception("local lane: bad frame; closing the connection")
        finally:
            self.connections -= 1
            if tasks:
                logger.info("local lane: client gone, dropping its %d call(s)", len(tasks))
                self.gone += 1
            for task in list(tasks.values()):
                task.cancel()
            writer.close()

    async def _answer(self, request_id: int, payload: tuple, writer: asyncio.StreamWriter) -> None:
        self.calls += 1
        output = await self._run(*payload)
        try:
            frame = encode((request_id, "ok", output))
        except HoldsReference:
            frame = encode((request_id, "parked", self._park(output)))
        except Exception as error:  # noqa: BLE001 - an unpicklable result: the client gets the reason
            frame = encode((request_id, "error", f"{type(error).__name__}: {error}"))
        if not writer.is_closing():
            writer.write(frame)


class LaneClient:
    """The caller's end, bound to one event loop: requests are multiplexed by id on one connection."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        self._reader, self._writer = reader, writer
        self._ids = itertools.count()
        self._pending: dict[int, asyncio.Future] = {}
        self.loop = asyncio.get_running_loop()
        self.closed = False
        self._reading = asyncio.ensure_future(self._read())

    @classmethod
    async def open(cls, path: str) -> LaneClient:
        reader, writer = await asyncio.open_unix_connection(path)
        return cls(reader, writer)

    async def _read(self) -> None:
        error: BaseException = ConnectionError("lost the local lane to the Toolshed router")
        try:
            while True:
                request_id, status, payload = await _read_frame(self._reader)
                future = self._pending.pop(request_id, None)
                if future is not None and not future.done():
                    future.set_result((status, payload))
        except (asyncio.IncompleteReadError, ConnectionError, OSError):
            pass
        except asyncio.CancelledError:
            error = ConnectionError("the local lane was closed")
        finally:
            self.closed = True
            if not self.loop.is_closed():
                self._writer.close()  # also when the loop ends (asyncio.run) and cancels this reader
            for future in self._pending.values():
                if not future.done():
                    future.set_exception(error)
            self._pending.clear()

    async def request(self, payload: tuple) -> tuple[str, Any]:
        """Send one call; returns ``(status, payload)``. Cancelling the await cancels the call."""
        if self.closed:
            raise ConnectionError("the local lane is closed")
        request_id = next(self._ids)
        frame = encode((request_id, "call", payload))  # HoldsReference before anything is sent
        future = self.loop.create_future()
        self._pending[request_id] = future
        self._writer.write(frame)
        try:
            return await future
        except asyncio.CancelledError:
            self._pending.pop(request_id, None)
            if not self.closed and not self._writer.is_closing():
                self._writer.write(encode((None, "cancel", request_id)))
            raise

    def close(self) -> None:
        self.closed = True
        self._reading.cancel()
        if not self.loop.is_closed():
            self._writer.close()
