"""``spacetools train …``: run a registered variant, or one SFT / GRPO stage, from a profile."""

from __future__ import annotations

import argparse
import logging
import os

logger = logging.getLogger(__name__)


def _profile(path: str):
    from spacetools.config import load_profile

    return load_profile(path)


def _run(args: argparse.Namespace) -> int:
    from spacetools.train.runner import run_variant

    os.environ.setdefault("HF_HUB_OFFLINE", "0" if args.online else "1")
    final = run_variant(_profile(args.profile), args.variant, args.out, init=args.init, data_path=args.data,
                        max_steps=args.max_steps, progress=not args.no_progress)
    print(f"{args.variant}: {final}")
    return 0


def _stage(args: argparse.Namespace, kind: str) -> int:
    from spacetools.train.runner import base_checkpoint, run_stage
    from spacetools.train.variants import Stage

    profile = _profile(args.profile)
    if kind == "sft":
        stage = Stage("sft", "sft", args.data_kind, prompt="direct" if args.data_kind == "direct_answers" else "tools")
    else:
        tools = None if args.tools is None else tuple(t for t in args.tools.split(",") if t)
        stage = Stage("grpo", args.phase, "nirl" if args.reward == "nirl" else "records", prompt=args.prompt,
                      prompt_phase=args.phase, tools=tools, reward=args.reward)
    final = run_stage(profile, stage, args.init or base_checkpoint(profile), args.out, args.data,
                      max_steps=args.max_steps, progress=not args.no_progress)
    print(f"{kind}: {final}")
    return 0


def _variants(args: argparse.Namespace) -> int:
    from spacetools.train.runner import describe_variants

    print(describe_variants())
    return 0


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", required=True, help="profile YAML (configs/default.yaml, …)")
    parser.add_argument("--out", required=True, help="run directory (final/, log.csv, curves.png, checkpoints/)")
    parser.add_argument("--init", help="starting checkpoint (default: the recipe's; base = {R}/base_model)")
    parser.add_argument("--data", help="replace the (first) stage's data file")
    parser.add_argument("--max-steps", type=int, default=None, help="cap the optimiser steps (quick runs)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars (log files)")
    parser.add_argument("--online", action="store_true", help="allow hub downloads (paper profile)")


def add_subparsers(subparsers) -> None:
    """``train run|sft|grpo|variants``."""
    train = subparsers.add_parser("train", help="SFT, interactive GRPO, baselines and ablations")
    actions = train.add_subparsers(dest="train_command", metavar="ACTION", required=True)

    run = actions.add_parser("run", help="train one registered variant (see `train variants`)")
    _common(run)
    run.add_argument("--variant", required=True)
    run.set_defaults(handler=_run)

    sft = actions.add_parser("sft", help="one SFT stage on a data kind")
    _common(sft)
    sft.add_argument("--data-kind", default="teaching_set",
                     choices=["teaching_set", "universal", "irl_teacher", "direct_answers"])
    sft.set_defaults(handler=lambda args: _stage(args, "sft"))

    grpo = actions.add_parser("grpo", help="one interactive GRPO stage")
    _common(grpo)
    grpo.add_argument("--phase", default="stage2_irl", choices=["phase1_irl", "stage2_irl"])
    grpo.add_argument("--prompt", default="tools", choices=["tools", "direct", "cot"])
    grpo.add_argument("--tools", default=None, help="comma-separated tools (default: the phase's; '' for none)")
    grpo.add_argument("--reward", default="task", choices=["task", "nirl"])
    grpo.set_defaults(handler=lambda args: _stage(args, "grpo"))

    variants = actions.add_parser("variants", help="list the registered variants")
    variants.set_defaults(handler=_variants)


def add_bench_subparser(bench_commands) -> None:
    """``spacetools bench grpo``: one GRPO step's time split (generation, tool wait, scoring, optimisation)."""
    parser = bench_commands.add_parser("grpo", help="time split of GRPO steps with live tools")
    parser.add_argument("--profile", default="configs/default.yaml")
    parser.add_argument("--init", default=None, help="policy checkpoint (default: the profile's base model)")
    parser.add_argument("--records", default=None, help="records.parquet (default: {R}/data/train)")
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--phase", default="stage2_irl")
    parser.add_argument("--out", default=None)

    def handler(args: argparse.Namespace) -> int:
        from spacetools.train.bench import bench_grpo

        bench_grpo(args.profile, init=args.init, records=args.records, steps=args.steps, phase=args.phase,
                   out=args.out)
        return 0

    parser.set_defaults(handler=handler)
