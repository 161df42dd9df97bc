"""``spacetools toolshed serve|status|stop|export`` and ``spacetools bench toolshed``.

`add_subparsers(subparsers)` registers the ``toolshed`` command on the top-level CLI's argparse
subparsers and `add_bench_subparser(bench_subparsers)` the benchmark; each sub-command stores its
handler in ``func`` (called with the parsed namespace, returns an exit code).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from typing import Any

__all__ = [
    "add_bench_subparser",
    "add_subparsers",
    "bench_command",
    "export_command",
    "export_schemas",
    "format_status",
    "host_command",
    "serve_command",
    "status_command",
    "stop_command",
]

logger = logging.getLogger(__name__)


def add_subparsers(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``toolshed`` and its sub-commands on an argparse ``_SubParsersAction``."""
    parser = subparsers.add_parser("toolshed", help="serve tools on Ray (Toolshed)")
    commands = parser.add_subparsers(dest="toolshed_command", required=True)

    serve = commands.add_parser("serve", help="start a Toolshed from a tool config")
    serve.add_argument("--config", required=True, help="tool config YAML, e.g. configs/tools/bench.yaml")
    serve.add_argument("--address", default=None, help="existing Ray cluster (default: start a local one)")
    serve.add_argument("--name", default=None, help="Toolshed name (default: the config's toolshed.name)")
    serve.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local cluster")
    serve.add_argument(
        "--replace", action="store_true", help="stop a running Toolshed of the same name first"
    )
    serve.add_argument(
        "--no-block",
        action="store_true",
        help="with --address: return once serving (the Toolshed is detached)",
    )
    serve.set_defaults(handler=serve_command)

    status = commands.add_parser("status", help="actors, queues, calls, errors and latency per tool")
    status.add_argument("--name", default="toolshed")
    status.add_argument("--address", default="auto")
    status.add_argument("--json", action="store_true", help="print the raw status as JSON")
    status.set_defaults(handler=status_command)

    stop = commands.add_parser("stop", help="stop a Toolshed")
    stop.add_argument("--name", default="toolshed")
    stop.add_argument("--address", default="auto")
    stop.set_defaults(handler=stop_command)

    host = commands.add_parser(
        "host", help="hold a Ray cluster whose Toolsheds the jobs of a workflow run share (the workflow starts it)"
    )
    host.add_argument("--state", required=True, help="state file: the cluster address, for jobs to attach to")
    host.add_argument("--watch-pid", type=int, default=None, help="exit when this process (the workflow) exits")
    host.add_argument("--num-cpus", type=int, default=None, help="CPUs of the cluster (default: the machine's)")
    host.set_defaults(handler=host_command)

    export = commands.add_parser(
        "export", help="write tool schemas (verl YAML, OpenAI/Anthropic JSON, Hermes)"
    )
    export.add_argument("--format", choices=["verl", "openai", "anthropic", "hermes"], required=True)
    export.add_argument("--output", default="-", help="file to write ('-': standard output)")
    export.add_argument("--config", default=None, help="read schemas from a tool config (no Ray needed)")
    export.add_argument("--name", default=None, help="read schemas from a running Toolshed of this name")
    export.add_argument("--address", default="auto")
    export.add_argument("--tools", nargs="*", default=None, help="tools or tool.method names (default: all)")
    export.add_argument("--identifier-names", action="store_true", help="verl: name tools tool__method")
    export.set_defaults(handler=export_command)
    return parser


def add_bench_subparser(bench_subparsers: Any) -> argparse.ArgumentParser:
    """Register ``toolshed`` under a ``bench`` command's subparsers."""
    parser = bench_subparsers.add_parser(
        "toolshed", help="Toolshed vs naive HTTP (Tables 8-10, overhead, GRPO)"
    )
    parser.add_argument("--config", default="configs/tools/bench.yaml")
    parser.add_argument("--output-dir", default="results/toolshed")
    parser.add_argument("--address", default=None)
    parser.add_argument("--quick", action="store_true", help="a small smoke run")
    parser.add_argument(
        "--only",
        nargs="+",
        default=None,
        metavar="TABLE",
        help="run only these tables (table8_scaling table9_pipeline table10_io overhead grpo_workload)",
    )
    parser.set_defaults(handler=bench_command)
    return parser


def host_command(args: argparse.Namespace) -> int:
    from spacetools.toolshed.host import run_host

    return run_host(args.state, num_cpus=args.num_cpus, watch_pid=args.watch_pid)


def serve_command(args: argparse.Namespace) -> int:
    import ray

    from spacetools.toolshed.client import serve, stop

    init = {"num_cpus": args.num_cpus} if args.num_cpus else {}
    local = args.address is None
    toolshed = serve(
        args.config, name=args.name, address=args.address, detached=True, replace=args.replace, **init
    )
    address = ray.get_runtime_context().gcs_address
    print(f"Toolshed {toolshed.name!r} serving on Ray at {address}")
    print(format_status(toolshed.status()))
    if not local and args.no_block:
        return 0
    print(f"attach with: connect({toolshed.name!r}, address={address!r}); Ctrl-C stops it")
    finished = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: finished.set())
    try:
        while not finished.wait(1.0):
            pass
    except KeyboardInterrupt:
        pass
    stop(toolshed.name)
    return 0


def format_status(status: dict) -> str:
    """A table of the router's status.

    >>> print(format_status({"name": "t", "uptime_s": 1.0, "tools": {"echo": {"num_actors": 2, "target": 2,
    ...     "queued": 0, "calls": 5, "errors": 1, "cache_hits": 0, "p50_ms": 1.5, "p95_ms": 2.0}},
    ...     "sessions": {"count": 0, "bytes": 0}, "cache": {"entries": 0, "bytes": 0, "hits": 0}}))
    Toolshed 't' (up 1 s): 0 sessions (0.0 MB), cache 0 entries (0.0 MB), 0 hits
    tool      actors  queued  calls  errors  cache hits  p50 ms  p95 ms
    echo         2/2       0      5       1           0     1.5     2.0
    """
    summary = (
        f"Toolshed {status['name']!r} (up {status['uptime_s']:.0f} s): {status['sessions']['count']} "
        f"sessions ({status['sessions']['bytes'] / 1e6:.1f} MB), cache {status['cache']['entries']} entries "
        f"({status['cache']['bytes'] / 1e6:.1f} MB), {status['cache']['hits']} hits"
    )
    header = (
        f"{'tool':<8}  {'actors':>6}  {'queued':>6}  {'calls':>5}  {'errors':>6}  {'cache hits':>10}  "
        f"{'p50 ms':>6}  {'p95 ms':>6}"
    )
    lines = [summary, header]
    for name, tool in status["tools"].items():
        p50 = "-" if tool["p50_ms"] is None else f"{tool['p50_ms']:.1f}"
        p95 = "-" if tool["p95_ms"] is None else f"{tool['p95_ms']:.1f}"
        lines.append(
            f"{name:<8}  {str(tool['num_actors']) + '/' + str(tool['target']):>6}  {tool['queued']:>6}  "
            f"{tool['calls']:>5}  {tool['errors']:>6}  {tool['cache_hits']:>10}  {p50:>6}  {p95:>6}"
        )
    return "\n".join(lines)


def status_command(args: argparse.Namespace) -> int:
    from spacetools.toolshed.client import connect

    try:
        status = connect(args.name, address=args.address, log_to_driver=False).status()
    except (LookupError, ConnectionError) as error:
        print(error, file=sys.stderr)
        return 1
    print(json.dumps(status, indent=2, default=str) if args.json else format_status(status))
    return 0


def stop_command(args: argparse.Namespace) -> int:
    from spacetools.toolshed.client import ensure_ray, stop

    ensure_ray(args.address, log_to_driver=False)
    if not stop(args.name):
        print(f"no Toolshed named {args.name!r} is running", file=sys.stderr)
        return 1
    print(f"stopped Toolshed {args.name!r}")
    return 0


def _specs_from_config(path: str) -> tuple[list, str]:
    from spacetools.toolshed.config import load_config, method_specs

    config = load_config(path)
    return method_specs(config), config.name


def _select(specs: list, tools: list[str] | None) -> list:
    from spacetools.toolshed.schema import select_specs

    return select_specs(specs, tools)


def export_schemas(
    specs: list,
    format: str,
    *,
    toolshed_name: str,
    address: str | None = "auto",
    identifier_names: bool = False,
) -> str:
    """Render schemas as text in one of the export formats."""
    import yaml

    from spacetools.toolshed.schema import anthropic_schema, hermes_tools_block, openai_schema

    if format == "verl":
        from spacetools.toolshed.adapters.verl import verl_tool_entries

        entries = verl_tool_entries(
            specs, toolshed_name=toolshed_name, address=address, identifier_names=identifier_names
        )
        return yaml.safe_dump({"tools": entries}, sort_keys=False)
    if format == "openai":
        return json.dumps([openai_schema(s) for s in specs], indent=2)
    if format == "anthropic":
        return json.dumps([anthropic_schema(s) for s in specs], indent=2)
    if format == "hermes":
        return hermes_tools_block(specs) + "\n"
    raise ValueError(f"unknown export format {format!r}")


def export_command(args: argparse.Namespace) -> int:
    if args.config:
        specs, name = _specs_from_config(args.config)
        name = args.name or name
    elif args.name:
        from spacetools.toolshed.client import connect

        toolshed = connect(args.name, address=args.address, log_to_driver=False)
        specs, name = list(toolshed.specs().values()), args.name
    else:
        print("export needs --config (a tool config) or --name (a running Toolshed)", file=sys.stderr)
        return 2
    specs = _select(specs, args.tools)
    text = export_schemas(
        specs, args.format, toolshed_name=name, address=args.address, identifier_names=args.identifier_names
    )
    if args.output == "-":
        sys.stdout.write(text)
    else:
        with open(args.output, "w") as handle:
            handle.write(text)
        print(f"wrote {len(specs)} tool schemas ({args.format}) to {args.output}")
    return 0


def bench_command(args: argparse.Namespace) -> int:
    from spacetools.toolshed.bench import run_benchmark

    logging.getLogger("httpx").setLevel(logging.WARNING)
    run_benchmark(args.config, args.output_dir, address=args.address, quick=args.quick, only=args.only)
    return 0
