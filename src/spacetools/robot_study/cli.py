"""``spacetools robot``: run the simulated robot study, render its tables, list its tasks.

``run`` serves the profile's tools plus the simulated robot on a local Ray cluster, rolls out every
policy of the profile's ``robot`` section over ``seeds`` x 20 tasks, and writes
``robot_table.csv``, ``robot_tasks.csv``, ``episodes.jsonl`` (+ ``images/``) and ``strip_*.png``.
A rerun resumes: episodes already in ``episodes.jsonl`` are scored, not run again.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

logger = logging.getLogger(__name__)


def run_study(profile_path: str | Path, out_dir: str | Path, policies: list[str] | None = None,
              seeds: int | None = None, tasks: list[str] | None = None, progress: bool = True) -> list[dict]:
    """The whole study for one profile; returns the per-policy table rows."""
    from spacetools.config import load_profile
    from spacetools.robot_study.runner import (
        RunnerConfig,
        make_policy,
        policy_tools,
        run_episodes,
        study_tool_config,
    )
    from spacetools.robot_study.table import policy_table, task_table, write_csv, write_strips
    from spacetools.robot_study.tasks import iter_episodes, task_ids
    from spacetools.toolshed import serve
    from spacetools.toolshed.host import host_address

    profile = load_profile(profile_path)
    section = profile.robot
    os.environ.setdefault("SPACETOOLS_RESULTS", profile.results_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ids = tasks or section.tasks or task_ids(section.categories or None)
    seed_count = seeds or section.seeds
    started = time.perf_counter()
    episodes = list(iter_episodes(ids, range(seed_count), section.image_size))
    logger.info("built %d episodes (%d tasks x %d seeds) in %.1f s", len(episodes), len(ids), seed_count,
                time.perf_counter() - started)
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    # In a workflow run its Toolshed goes on the run's Ray cluster (no Ray start of its own) and stops with the job:
    # no other job serves the simulated robot, so nothing would attach to a shared one. Alone, a local cluster starts.
    shed = serve(study_tool_config(profile.tools.config), address=host_address(), detached=False, replace=True,
                 num_cpus=4, log_to_driver=False)
    config = RunnerConfig(max_turns=section.max_turns, max_new_tokens=section.max_new_tokens,
                          concurrency=section.concurrency, prompt_style=profile.tools.prompt_style)
    rows: list[dict] = []
    try:
        for spec in policies or section.policies:
            try:
                policy = make_policy(spec, shed, policy_tools(shed))
            except Exception as error:  # noqa: BLE001 - a missing API key or checkpoint skips that row, logged
                logger.warning("policy %s is not available, skipped: %s", spec, error)
                continue
            logger.info("policy %s on %d episodes", getattr(policy, "name", spec), len(episodes))
            rows += run_episodes(policy, shed, episodes, out_dir, config, progress=progress)
    finally:
        shed.stop()
    table = policy_table(rows)
    write_csv(table, out_dir / "robot_table.csv")
    write_csv(task_table(rows), out_dir / "robot_tasks.csv")
    write_csv(rows, out_dir / "robot_episodes.csv")
    write_strips(out_dir / "episodes.jsonl", out_dir, policy=table[0]["Model"] if table else None)
    for row in table:
        logger.info("%-22s Pick %5.1f (%s)  Rel. Pick %5.1f (%s)  Pick & Place %5.1f (%s)  TTFM %.2f s  "
                    "failures: tool %d, planning %d, reasoning %d", row["Model"], row["Pick"], row["Pick (n)"],
                    row["Rel. Pick"], row["Rel. Pick (n)"], row["Pick & Place"], row["Pick & Place (n)"],
                    row["TTFM (s)"], row["tool_error"], row["planning_error"], row["reasoning_error"])
    logger.info("robot study done in %.1f s -> %s", time.perf_counter() - started, out_dir)
    return table


def _run(args: argparse.Namespace) -> int:
    run_study(args.profile, args.out, policies=args.policy or None, seeds=args.seeds, tasks=args.task or None,
              progress=not args.quiet)
    return 0


def _tasks(args: argparse.Namespace) -> int:
    from spacetools.robot_study.table import write_csv
    from spacetools.robot_study.tasks import PAPER_MAPPING

    if args.out:
        write_csv(PAPER_MAPPING, args.out)
    for row in PAPER_MAPPING:
        print(f"{row['category']:15s} {row['task_id']:34s} {row['ours']:70s} <- {row['paper']}")
    return 0


def add_subparsers(subparsers: argparse._SubParsersAction) -> None:
    robot = subparsers.add_parser("robot", help="the simulated robot manipulation study (Table 3)")
    actions = robot.add_subparsers(dest="robot_command", metavar="ACTION", required=True)
    run = actions.add_parser("run", help="roll out the profile's policies on the 20 tasks and write the tables")
    run.add_argument("--profile", type=Path, default=Path("configs/default.yaml"))
    run.add_argument("--out", type=Path, required=True, help="output folder ({R}/robot)")
    run.add_argument("--policy", action="append", help="override the profile's policies (repeatable)")
    run.add_argument("--seeds", type=int, help="override the profile's seeds per task")
    run.add_argument("--task", action="append", help="run only these task ids (repeatable)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(handler=_run)
    listing = actions.add_parser("tasks", help="list the 20 tasks and the paper's wording they mirror")
    listing.add_argument("--out", type=Path, help="also write the mapping as CSV")
    listing.set_defaults(handler=_tasks)
