"""``spacetools demo``: serve the interactive web demo (argument parsing only; the app is in ``server``)."""

from __future__ import annotations

import argparse
import logging
import os

logger = logging.getLogger(__name__)


def _config_from_args(args: argparse.Namespace):
    from spacetools.demo.policies import DEFAULT_API_MODELS
    from spacetools.demo.server import DemoConfig
    from spacetools.validation import build_dataclass

    results = args.results or [os.environ.get("SPACETOOLS_RESULTS", "results")]
    values = {
        "host": args.host, "port": args.port, "results_dirs": results, "data": args.data or [],
        "trace_dirs": args.traces or [], "runs_dir": args.runs_dir,
        "tool_config": args.tool_config, "toolshed": args.toolshed, "tools": not args.no_tools,
        "checkpoints": args.checkpoint or [], "api_models": args.api_model or list(DEFAULT_API_MODELS),
        "max_upload_mb": args.max_upload_mb, "max_image_side": args.max_image_side, "max_turns": args.max_turns,
        "max_new_tokens": args.max_new_tokens, "max_concurrent_runs": args.max_concurrent_runs,
    }
    return build_dataclass(DemoConfig, values, "demo")


def _demo(args: argparse.Namespace) -> int:
    from spacetools.demo.server import DemoServer

    config = _config_from_args(args)
    # One tool profile serves every profile's trained tool models: point it at the first results dir.
    os.environ.setdefault("SPACETOOLS_RESULTS", config.results_dirs[0])
    server = DemoServer(config)
    print(f"SpaceTools demo: {server.url}  (Ctrl-C to stop)", flush=True)
    try:
        server.run()
    except KeyboardInterrupt:
        pass
    return 0


def add_subparsers(subparsers: argparse._SubParsersAction) -> None:
    """Add ``demo`` to the ``spacetools`` command."""
    demo = subparsers.add_parser("demo", help="serve the interactive web demo (runs, trace browser, Toolshed status)")
    demo.add_argument("--host", default="127.0.0.1", help="address to listen on (default: loopback only)")
    demo.add_argument("--port", type=int, default=7860, help="port (0: any free one)")
    demo.add_argument("--results", action="append",
                      help="results folder searched for splits, trajectories and checkpoints (repeatable; "
                           "default: $SPACETOOLS_RESULTS or results)")
    demo.add_argument("--data", action="append", help="another records.parquet (or its folder) to offer")
    demo.add_argument("--traces", action="append", help="another folder searched for trajectories*.jsonl")
    demo.add_argument("--runs-dir", help="where demo runs are written (default: <results>/demo/runs)")
    demo.add_argument("--tool-config", default="configs/tools/default.yaml", help="tool config to serve")
    demo.add_argument("--toolshed", help="attach to this running Toolshed instead of serving --tool-config")
    demo.add_argument("--no-tools", action="store_true", help="no Toolshed (tool-free modes only)")
    demo.add_argument("--checkpoint", action="append", help="a policy checkpoint directory to offer (repeatable)")
    demo.add_argument("--api-model", action="append",
                      help="an API model to offer, e.g. openai:gpt-4o or anthropic:claude-sonnet-4-5 (repeatable)")
    demo.add_argument("--max-upload-mb", type=float, default=25.0)
    demo.add_argument("--max-image-side", type=int, default=768, help="uploads are scaled down to this side")
    demo.add_argument("--max-turns", type=int, default=6, help="default turn limit on the page")
    demo.add_argument("--max-new-tokens", type=int, default=256)
    demo.add_argument("--max-concurrent-runs", type=int, default=2)
    demo.set_defaults(handler=_demo)
