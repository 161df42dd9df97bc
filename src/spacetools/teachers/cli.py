"""``spacetools traces collect|teaching-set|evaluate``: thin wrappers over :mod:`spacetools.teachers.runs`."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

logger = logging.getLogger(__name__)


def _profile(args):
    from spacetools.config import load_profile

    return load_profile(args.profile)


def _collect(args: argparse.Namespace) -> int:
    from spacetools.teachers import runs

    profile = _profile(args)
    if args.teacher == "universal":
        stats = runs.collect_universal(profile, args.records, args.out, args.target, args.tool_config)
    elif args.teacher == "irl_teacher":
        if not args.checkpoint:
            raise SystemExit("--checkpoint is required for --teacher irl_teacher")
        stats = runs.collect_irl(profile, args.checkpoint, args.records, args.out, args.target, args.tool_config)
    else:
        split_dir = args.split_dir or str(Path(args.records).parent)
        stats = runs.collect_robot(profile, split_dir, args.out, args.target, args.tool_config)
    for task, entry in stats["per_task"].items():
        logger.info("%-28s attempts %4d  correct %4d  kept %4d  success %s", task, entry["attempts"],
                    entry["correct"], entry["kept"], entry["success_rate"])
    print(json.dumps({k: stats[k] for k in ("teacher", "attempts", "kept", "success_rate", "wall_s",
                                            "attempts_per_s")}))
    return 0


def _teaching_set(args: argparse.Namespace) -> int:
    from spacetools.teachers.runs import make_teaching_set

    card = make_teaching_set(_profile(args), args.traces, args.out)
    print(json.dumps({"conversations": card["conversations"], "mix": card["mix"]["ratio_achieved"],
                      "out": args.out}))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from spacetools.teachers.runs import evaluate_teacher

    scores = evaluate_teacher(_profile(args), args.records, args.out, split=args.split,
                              max_per_task=args.max_per_task, tool_config=args.tool_config)
    print(json.dumps({k: v for k, v in scores.items() if k in ("model", "split", "overall", "columns")},
                     default=str)[:4000])
    return 0


def add_subparsers(subparsers: argparse._SubParsersAction) -> None:
    """Register ``traces`` and its actions on the main command."""
    traces = subparsers.add_parser("traces", help="teacher traces and the teaching set")
    actions = traces.add_subparsers(dest="traces_command", metavar="ACTION", required=True)

    collect = actions.add_parser("collect", help="roll a teacher out on training records (resumable)")
    collect.add_argument("--profile", required=True, help="profile YAML (its traces: section)")
    collect.add_argument("--teacher", choices=["universal", "irl_teacher", "mock_robot"], default="universal")
    collect.add_argument("--records", required=True, help="train records parquet")
    collect.add_argument("--out", required=True, help="e.g. results/traces/universal")
    collect.add_argument("--checkpoint", help="phase-1 IRL checkpoint dir (or its config.json)")
    collect.add_argument("--split-dir", help="mock_robot: the split folder with scenes/ (default: the records')")
    collect.add_argument("--target", type=int, help="kept traces wanted (default: the profile's)")
    collect.add_argument("--tool-config", help="tool profile (default: the profile's tools.config)")
    collect.set_defaults(handler=_collect)

    teaching = actions.add_parser("teaching-set", help="mix the teachers' kept traces and export them")
    teaching.add_argument("--profile", required=True)
    teaching.add_argument("--traces", required=True, help="folder with universal/ irl_teacher/ mock_robot/")
    teaching.add_argument("--out", required=True, help="e.g. results/traces/teaching_set")
    teaching.set_defaults(handler=_teaching_set)

    evaluate = actions.add_parser("evaluate", help="the scripted teacher as a policy through the evaluation")
    evaluate.add_argument("--profile", required=True)
    evaluate.add_argument("--records", required=True)
    evaluate.add_argument("--out", required=True)
    evaluate.add_argument("--split", default="test")
    evaluate.add_argument("--max-per-task", type=int, help="default: the profile's eval.max_samples_per_task")
    evaluate.add_argument("--tool-config")
    evaluate.set_defaults(handler=_evaluate)
