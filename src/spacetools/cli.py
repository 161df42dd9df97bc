"""The ``spacetools`` command: one entry point whose subcommands live next to the code they drive.

Each subpackage with a command exposes ``add_subparsers(subparsers)`` in its ``cli`` module; this file
only assembles them and handles ``--version`` and ``config``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

#: The environment this process started with (before any import could add to it, as cv2 does to LD_LIBRARY_PATH).
STARTUP_ENVIRONMENT = dict(os.environ)

from . import __version__
from .config import ConfigError, load_profile, profile_schema

# Subpackages whose ``cli`` module adds subcommands, in the order they appear in ``--help``.
SUBCOMMAND_MODULES = (
    "spacetools.toolshed.cli",
    "spacetools.scenes.cli",
    "spacetools.tools.cli",
    "spacetools.policy.cli",
    "spacetools.agent.cli",
    "spacetools.eval.cli",
    "spacetools.robot_study.cli",
    "spacetools.teachers.cli",
    "spacetools.demo.cli",
    "spacetools.train.cli",
)
# Modules that add a benchmark under ``spacetools bench`` with ``add_bench_subparser``.
BENCH_MODULES = ("spacetools.toolshed.cli", "spacetools.train.cli")


def _config_check(args: argparse.Namespace) -> int:
    status = 0
    for path in args.files:
        try:
            profile = load_profile(path)
        except ConfigError as error:
            print(f"error: {error}", file=sys.stderr)
            status = 1
        else:
            print(f"{path}: ok (profile {profile.profile!r})")
    return status


def _config_schema(args: argparse.Namespace) -> int:
    print(profile_schema())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="spacetools", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"spacetools {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")

    config = subparsers.add_parser("config", help="check profiles against the schema")
    config_commands = config.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    check = config_commands.add_parser("check", help="validate profile YAML files")
    check.add_argument("files", nargs="+", metavar="FILE")
    check.set_defaults(handler=_config_check)
    schema = config_commands.add_parser("schema", help="print the profile JSON Schema")
    schema.set_defaults(handler=_config_schema)

    for module in _command_modules(SUBCOMMAND_MODULES):
        module.add_subparsers(subparsers)
    add_launcher_subparsers(subparsers)
    bench = subparsers.add_parser("bench", help="performance benchmarks that print measured ratios")
    bench_commands = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK", required=True)
    for module in _command_modules(BENCH_MODULES):
        module.add_bench_subparser(bench_commands)
    return parser


def _command_modules(names: tuple[str, ...]) -> list:
    modules = []
    for module_name in names:
        try:
            modules.append(importlib.import_module(module_name))
        except ModuleNotFoundError as error:
            if error.name and module_name.startswith(error.name):
                continue  # that subpackage has no command yet
            raise
    return modules


def _launcher_serve(args: argparse.Namespace) -> int:
    from .launcher import PRELOAD, serve

    preload = PRELOAD if args.preload is None else tuple(m for m in args.preload.split(",") if m)
    return serve(args.socket, watch_pid=args.watch_pid, usage_path=args.usage, preload=preload,
                 startup_environment=STARTUP_ENVIRONMENT)


def add_launcher_subparsers(subparsers: argparse._SubParsersAction) -> None:
    launcher = subparsers.add_parser("launcher", help="a warm process that spacetools commands fork from")
    commands = launcher.add_subparsers(dest="launcher_command", metavar="ACTION", required=True)
    serve = commands.add_parser("serve", help="import torch & co once, then run each forwarded command in a fork")
    serve.add_argument("--socket", required=True, help="Unix socket to listen on")
    serve.add_argument("--watch-pid", type=int, default=None, help="stop when this process exits")
    serve.add_argument("--usage", default=None, help="append each job's wall/CPU seconds and peak RSS here (JSONL)")
    serve.add_argument("--preload", default=None,
                       help="comma-separated modules to import before serving (default: torch, transformers & co)")
    serve.set_defaults(handler=_launcher_serve)


def main(argv: list[str] | None = None, forward_to_launcher: bool = True) -> int:
    if forward_to_launcher:  # under a workflow's warm launcher ($SPACETOOLS_LAUNCHER) the command runs in its fork
        from .launcher import forward

        code = forward(list(sys.argv[1:] if argv is None else argv))
        if code is not None:
            return code
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 0
    return int(handler(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
