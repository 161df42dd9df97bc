"""The demo's HTTP side: a FastAPI app (JSON API, a server-sent event stream per run, images) and its server.

FastAPI and uvicorn are already core dependencies (the Toolshed HTTP baseline uses them), so the demo adds no
web framework: the page is one static HTML/JS/CSS bundle in ``static/`` that talks to ``/api``. Errors come
back as JSON ``{"error": ...}`` with a 4xx/5xx status and are shown on the page; nothing a request does can
stop the server.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles

from spacetools.demo.policies import DEFAULT_API_MODELS, PolicyRegistry
from spacetools.demo.runs import (
    FileRoots,
    RunManager,
    RunRequest,
    ToolshedHandle,
    UploadStore,
    present_trajectory,
)
from spacetools.demo.splits import SplitCatalog
from spacetools.demo.traces import TraceIndex

__all__ = ["DemoConfig", "DemoServer", "create_app"]

logger = logging.getLogger(__name__)

STATIC = Path(__file__).parent / "static"


@dataclasses.dataclass
class DemoConfig:
    """Everything ``spacetools demo`` can be told (``build_dataclass`` checks a mapping against it)."""

    host: str = "127.0.0.1"
    port: int = 7860
    #: Searched for splits (``records.parquet``), trajectories and checkpoints; the first also holds the runs.
    results_dirs: list[str] = dataclasses.field(default_factory=lambda: ["results"])
    #: More records parquet files (or their folders) to offer as splits.
    data: list[str] = dataclasses.field(default_factory=list)
    #: More folders searched for ``trajectories*.jsonl``.
    trace_dirs: list[str] = dataclasses.field(default_factory=list)
    #: Where demo runs are written (default ``<first results dir>/demo/runs``).
    runs_dir: str | None = None
    #: Tool config to serve (``${SPACETOOLS_RESULTS}`` defaults to the first results dir).
    tool_config: str | None = "configs/tools/default.yaml"
    #: Attach to this running Toolshed instead of serving ``tool_config``.
    toolshed: str | None = None
    #: Name of the Toolshed the demo serves.
    toolshed_name: str = "demo"
    tools: bool = True
    checkpoints: list[str] = dataclasses.field(default_factory=list)
    api_models: list[str] = dataclasses.field(default_factory=lambda: list(DEFAULT_API_MODELS))
    max_upload_mb: float = 25.0
    max_image_side: int = 768
    max_turns: int = 6
    max_new_tokens: int = 256
    max_concurrent_runs: int = 2
    correct_threshold: float = 0.5

    def resolved_runs_dir(self) -> Path:
        return Path(self.runs_dir) if self.runs_dir else Path(self.results_dirs[0]) / "demo" / "runs"


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def create_app(config: DemoConfig, toolshed: ToolshedHandle | None = None) -> Any:
    """The FastAPI app; ``toolshed`` defaults to a handle that serves ``config.tool_config`` when started."""
    runs_dir = config.resolved_runs_dir()
    handle = toolshed or ToolshedHandle(config.tool_config, attach=config.toolshed, name=config.toolshed_name,
                                        enabled=config.tools)
    files = FileRoots([*config.results_dirs, runs_dir])
    splits = SplitCatalog(config.results_dirs, config.data)
    for parquet in splits.files:
        files.add(parquet.parent)
    registry = PolicyRegistry(config.results_dirs, config.checkpoints, config.api_models, config.max_new_tokens)
    uploads = UploadStore(runs_dir / "uploads", config.max_image_side, int(config.max_upload_mb * 2**20))
    runs = RunManager(handle, registry, splits, uploads, runs_dir, files, max_concurrent=config.max_concurrent_runs,
                      max_new_tokens=config.max_new_tokens)
    traces = TraceIndex([*config.results_dirs, *config.trace_dirs, runs_dir], config.correct_threshold)

    app = FastAPI(title="SpaceTools demo", docs_url="/api/docs", openapi_url="/api/openapi.json")
    app.state.config, app.state.toolshed, app.state.runs, app.state.traces = config, handle, runs, traces
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.exception_handler(Exception)
    async def unexpected(request: Request, error: Exception) -> JSONResponse:
        logger.exception("request %s failed", request.url.path)
        return _error(500, f"{type(error).__name__}: {error}")

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> Response:
        return Response(status_code=204)

    @app.get("/healthz")
    def health() -> dict:
        return {"ok": True, "toolshed": handle.state}

    @app.get("/api/config")
    def page_config() -> dict:
        from spacetools.agent.prompts import PROMPT_STYLES

        return {"policies": [p.to_dict() for p in registry.available()], "default_policy": registry.default_spec(),
                "splits": sorted(splits.splits()), "max_turns": config.max_turns,
                "max_turns_limit": runs.max_turns_limit, "modes": ["tools", "direct", "cot"],
                "prompt_styles": list(PROMPT_STYLES), "max_upload_mb": config.max_upload_mb,
                "tools": handle.enabled}

    @app.get("/api/scenes")
    def scenes(split: str, task: str | None = None, text: str | None = None, offset: int = 0,
               limit: int = 100) -> Any:
        try:
            page = splits.query(split, task or None, text, offset, limit)
        except KeyError as error:
            return _error(404, str(error.args[0]))
        files.add(page["root"])
        for item in page["items"]:
            item["image_urls"] = [files.url(p, page["root"]) for p in item["images"]]
        return page

    @app.post("/api/upload")
    async def upload(request: Request) -> Any:
        from spacetools.demo.images import UploadError

        limit = int(config.max_upload_mb * 2**20)
        declared = request.headers.get("content-length")
        if declared and declared.isdigit() and int(declared) > limit:
            return _error(413, f"the upload is {int(declared) / 2**20:.1f} MiB; at most {config.max_upload_mb:g} MiB")
        body = bytearray()
        async for chunk in request.stream():
            body += chunk
            if len(body) > limit:
                return _error(413, f"the upload is over {config.max_upload_mb:g} MiB")
        try:
            stored = await asyncio.to_thread(uploads.put, bytes(body))
        except UploadError as error:
            return _error(400, str(error))
        stored["url"] = files.url(uploads.path(stored["id"]))
        return stored

    @app.post("/api/runs")
    async def start_run(request: Request) -> Any:
        from spacetools.validation import ConfigError, build_dataclass

        try:
            payload = await request.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            return _error(400, "the request body must be JSON")
        try:
            run_request = build_dataclass(RunRequest, payload, "run")
            run = runs.start(run_request)
        except (ConfigError, ValueError) as error:
            return _error(400, str(error))
        return {"run_id": run.id}

    @app.get("/api/runs/{run_id}")
    def run_events(run_id: str) -> Any:
        try:
            run = runs.get(run_id)
        except KeyError:
            return _error(404, f"no run {run_id!r}")
        return {"run_id": run.id, "done": run.done, "events": run.since(0)}

    @app.get("/api/runs/{run_id}/events")
    async def run_stream(run_id: str, request: Request) -> Any:
        try:
            run = runs.get(run_id)
        except KeyError:
            return _error(404, f"no run {run_id!r}")
        last = request.headers.get("last-event-id")
        start = int(last) + 1 if last and last.isdigit() else 0

        async def stream():
            seq, quiet_since = start, time.monotonic()
            yield "retry: 1000\n\n"
            while True:
                events = run.since(seq)
                for event in events:
                    yield f"id: {event['seq']}\ndata: {json.dumps(event, default=str)}\n\n"
                seq += len(events)
                if events:
                    quiet_since = time.monotonic()
                    if events[-1]["type"] == "done":
                        return
                elif time.monotonic() - quiet_since > 15:
                    yield ": keep-alive\n\n"
                    quiet_since = time.monotonic()
                if await request.is_disconnected():
                    return
                await asyncio.sleep(0.1)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    @app.get("/api/status")
    def status() -> dict:
        return handle.status()

    @app.get("/api/traces")
    def trace_list(task: str | None = None, model: str | None = None, correct: str | None = None,
                   tool: str | None = None, source: str | None = None, text: str | None = None, offset: int = 0,
                   limit: int = 50) -> dict:
        return traces.query(task=task or None, model=model or None, correct=correct or None, tool=tool or None,
                            source=source or None, text=text, offset=offset, limit=limit)

    @app.get("/api/traces/item")
    def trace_item(key: str) -> Any:
        try:
            data, base = traces.load(key)
        except KeyError as error:
            return _error(404, str(error.args[0]))
        return present_trajectory(data, base, files)

    @app.get("/files/{index}/{relative:path}", include_in_schema=False)
    def serve_file(index: int, relative: str) -> Any:
        path = files.resolve(index, relative)
        if path is None:
            return _error(404, "no such image")
        return FileResponse(path, headers={"Cache-Control": "max-age=3600"})

    return app


class DemoServer:
    """The app on uvicorn: ``run()`` blocks (the CLI), ``start()`` / ``stop()`` run it on a thread (tests).

    The socket is bound first (port 0 picks a free one), then Toolshed starts in the background, so the page
    answers at once and shows Toolshed's state while the tools load. A Toolshed the server started is
    stopped with it; a ``toolshed`` handle passed in is left running.
    """

    def __init__(self, config: DemoConfig, toolshed: ToolshedHandle | None = None):
        self.config = config
        self.app = create_app(config, toolshed)
        self.toolshed: ToolshedHandle = self.app.state.toolshed
        self._owns_toolshed = toolshed is None  # a handle passed in is closed by whoever made it
        self._socket: socket.socket | None = None
        self._server: Any = None
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return self._bind().getsockname()[1]

    @property
    def url(self) -> str:
        host = self.config.host
        return f"http://{'[' + host + ']' if ':' in host else host}:{self.port}"

    def _bind(self) -> socket.socket:
        if self._socket is None:
            family = socket.AF_INET6 if ":" in self.config.host else socket.AF_INET
            sock = socket.socket(family, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((self.config.host, self.config.port))
            sock.listen(128)
            sock.set_inheritable(True)
            self._socket = sock
        return self._socket

    def _uvicorn(self) -> Any:
        import uvicorn

        settings = uvicorn.Config(self.app, log_level="warning", access_log=False, lifespan="off",
                                  timeout_graceful_shutdown=2)
        self._server = uvicorn.Server(settings)
        return self._server

    def run(self) -> None:
        """Serve until Ctrl-C or SIGTERM, then stop (with the Toolshed this demo started)."""
        import signal

        def terminate(signum: int, frame: Any) -> None:
            raise KeyboardInterrupt

        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, terminate)
        self.start()
        logger.info("SpaceTools demo on %s", self.url)
        try:
            while self._thread is not None and self._thread.is_alive():
                self._thread.join(0.5)
        except KeyboardInterrupt:
            logger.info("stopping the demo")
        finally:
            self.stop()

    def start(self, timeout_s: float = 30.0) -> DemoServer:
        """Serve on a background thread; then start Toolshed from this thread (Ray must start on a thread
        that lives as long as the demo: see :meth:`ToolshedHandle.start`)."""
        sock = self._bind()
        server = self._uvicorn()
        self._thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, name="demo-http", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not server.started:
            if time.monotonic() > deadline or not self._thread.is_alive():
                raise RuntimeError(f"the demo server did not start within {timeout_s:.0f} s")
            time.sleep(0.05)
        self.toolshed.start()
        return self

    def stop(self) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.close()

    def close(self) -> None:
        if self._owns_toolshed:
            self.toolshed.close()
        if self._socket is not None:
            self._socket.close()
            self._socket = None

