"""``spacetools eval``: evaluate a policy on a split; ``spacetools tables``: assemble, reference and check tables."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

logger = logging.getLogger(__name__)


def _reference(args: argparse.Namespace) -> int:
    from ..benchmarks.schema import read_records
    from .evaluate import score_outputs, write_evaluation
    from .reference_policies import REFERENCE_POLICIES

    records = read_records(args.records)
    policy = REFERENCE_POLICIES[args.policy]
    logger.info("scoring the %s policy on %d records from %s", args.policy, len(records), args.records)
    samples = score_outputs(records, lambda r: policy(r.task_type, r.ground_truth, r.id, r.answer))
    scores = write_evaluation(samples, args.out, model=args.model_name or args.policy, split=args.split,
                              group=args.group)
    for name, column in scores["columns"].items():
        if column["n"]:
            logger.info("%-22s %6.2f  (n=%d)", name, column["score"], column["n"])
    return 0


def _load_eval_records(args: argparse.Namespace, profile) -> tuple[list, str | None]:
    """Records of a synthetic split (``--records``) or of a real benchmark on disk (``--benchmark``)."""
    from ..benchmarks import load_benchmark, read_records

    if args.benchmark:
        path = args.benchmark_path or profile.data.get("real_benchmarks", {}).get(args.benchmark)
        if not path and profile.eval.benchmarks_dir:
            path = str(Path(profile.eval.benchmarks_dir) / args.benchmark)
        if not path:
            raise SystemExit(f"error: no path for benchmark {args.benchmark!r}: pass --benchmark-path or set "
                             "data.real_benchmarks / eval.benchmarks_dir in the profile")
        return load_benchmark(args.benchmark, path), str(path)
    if not args.records:
        raise SystemExit("error: pass --records (a split's records.parquet) or --benchmark NAME")
    return read_records(args.records), str(Path(args.records).resolve().parent)


def _run(args: argparse.Namespace) -> int:
    import os

    from ..config import load_profile
    from .runner import EvalSettings, PolicySkipped, run_evaluation

    profile = load_profile(args.profile)
    os.environ.setdefault("SPACETOOLS_RESULTS", profile.results_dir)
    records, root = _load_eval_records(args, profile)
    settings = EvalSettings.from_profile(profile, max_samples_per_task=args.limit_per_task,
                                         max_turns=args.max_turns, max_new_tokens=args.max_new_tokens,
                                         batch_size=args.batch_size, temperature=args.temperature)
    model = args.model_name or Path(args.out).parent.name
    try:
        scores = run_evaluation(records, args.out, profile=profile, policy=args.policy, mode=args.mode,
                                model_name=model, split=args.split, group=args.group, tools=args.tools or None,
                                toolshed=args.toolshed or None, settings=settings, records_root=root,
                                cache_dir=args.cache_dir, progress=not args.quiet)
    except PolicySkipped as skipped:
        print(f"skipping {args.policy}: {skipped}", file=sys.stderr)
        return 0
    for name, column in scores["columns"].items():
        if column["n"]:
            logger.info("%-22s %6.2f  (n=%d)", name, column["score"], column["n"])
    print(json.dumps({"out": str(args.out), "model": model, "mode": args.mode, "n": scores["n"],
                      "tool_use": scores.get("tool_use")}))
    return 0


def _check(args: argparse.Namespace) -> int:
    from .tables import check_tables

    problems, checked = check_tables(args.results_dir, require=args.require)
    for problem in problems:
        print(f"error: {problem}", file=sys.stderr)
    print(json.dumps({"results_dir": str(args.results_dir), "checked": checked, "problems": len(problems)}))
    return 1 if problems else 0


def _reference_csv(args: argparse.Namespace) -> int:
    from .tables import copy_paper_reference

    print(json.dumps({"out": str(copy_paper_reference(args.out))}))
    return 0


def _main_table(args: argparse.Namespace) -> int:
    from ..io import atomic_path
    from .tables import build_table, load_scores, plot_table

    table = build_table(load_scores(args.scores))
    with atomic_path(args.csv) as temporary:
        table.to_csv(temporary, index=False)
    if args.png:
        plot_table(table, args.png, title=args.title)
    print(table.to_string(index=False))
    return 0


def add_subparsers(subparsers: argparse._SubParsersAction) -> None:
    evaluate = subparsers.add_parser("eval", help="evaluate a policy on a benchmark split")
    actions = evaluate.add_subparsers(dest="eval_command", metavar="ACTION", required=True)
    reference = actions.add_parser("reference", help="score a reference policy (oracle or chance)")
    reference.add_argument("--policy", choices=["oracle", "chance"], required=True)
    reference.add_argument("--records", type=Path, required=True, help="records parquet of the split")
    reference.add_argument("--split", default="test")
    reference.add_argument("--out", type=Path, required=True, help="output folder (samples.jsonl, scores.json)")
    reference.add_argument("--model-name", default="")
    reference.add_argument("--group", default="reference")
    reference.set_defaults(handler=_reference)

    run = actions.add_parser("run", help="evaluate any policy, with or without tools, through the rollout loop")
    run.add_argument("--profile", type=Path, required=True, help="profile YAML (eval settings, tool config)")
    run.add_argument("--policy", required=True,
                     help="checkpoint:<dir> | scripted_teacher | api:anthropic:<model> | api:openai:<model> | "
                          "oracle | chance")
    run.add_argument("--records", type=Path, help="records parquet of a synthetic split")
    run.add_argument("--benchmark", help="a real benchmark by name (robospatial_home, blink, cvbench, ...)")
    run.add_argument("--benchmark-path", help="its folder or file (default: the profile's data.real_benchmarks)")
    run.add_argument("--split", default="test", help="split name written into scores.json")
    run.add_argument("--out", type=Path, required=True,
                     help="output folder (samples.jsonl, scores.json, trajectories.jsonl, images/)")
    run.add_argument("--mode", choices=["tools", "direct", "cot"], default="tools",
                     help="tools: Toolshed + the stage-2 prompt; direct / cot: tool-free prompts (Table 11)")
    run.add_argument("--model-name", default="", help="row name in the tables (default: the folder above --out)")
    run.add_argument("--group", default="")
    run.add_argument("--tools", nargs="*", help="restrict to these tools (names or tool.method)")
    run.add_argument("--toolshed", default="", help="attach to this running Toolshed instead of serving the "
                                                    "profile's tool config in this process")
    run.add_argument("--limit-per-task", type=int, help="records per qa_type (default: eval.max_samples_per_task)")
    run.add_argument("--max-turns", type=int)
    run.add_argument("--max-new-tokens", type=int)
    run.add_argument("--batch-size", type=int)
    run.add_argument("--temperature", type=float)
    run.add_argument("--cache-dir", help="on-disk response cache of API models")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(handler=_run)

    tables = subparsers.add_parser("tables", help="assemble score files into the paper's tables")
    table_actions = tables.add_subparsers(dest="table_command", metavar="TABLE", required=True)
    main = table_actions.add_parser("main", help="the main table (Table 2)")
    main.add_argument("--scores", nargs="+", type=Path, required=True)
    main.add_argument("--csv", type=Path, required=True)
    main.add_argument("--png", type=Path)
    main.add_argument("--title", default="")
    main.set_defaults(handler=_main_table)
    check = table_actions.add_parser("check", help="check every table CSV under a results folder (CI)")
    check.add_argument("results_dir", type=Path)
    check.add_argument("--require", nargs="*", default=["main_table"], help="tables that must exist")
    check.set_defaults(handler=_check)
    reference_csv = table_actions.add_parser("reference", help="write the paper's published numbers as CSV")
    reference_csv.add_argument("--out", type=Path, required=True)
    reference_csv.set_defaults(handler=_reference_csv)
