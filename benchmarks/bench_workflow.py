"""Time per stage of a workflow run, from the ``benchmark:`` files every Snakemake rule writes.

Every rule writes ``{R}/benchmarks/<stage>/<rule>[-<wildcards>].tsv`` (Snakemake's benchmark directive: wall
seconds, CPU seconds, max RSS). This script sums them per stage and prints a table plus the total, so a run's
cost is measured, not guessed:

    python benchmarks/bench_workflow.py results            # the default profile's run
    python benchmarks/bench_workflow.py results/smoke --csv results/smoke/benchmarks/stages.csv
    python benchmarks/bench_workflow.py results --timeline results/benchmarks/timeline.png  # one bar per job

Wall seconds add up across stages only when jobs ran one at a time (``--cores 2`` with two-thread training
rules). The "elapsed" line is the span from the first job start to the last job end of the latest Snakemake run
(the newest ``.snakemake/log/<time>.snakemake.log``, or ``--since``): files of earlier runs, such as jobs that
did not need a rerun or rules no longer in the DAG, are in the table but not in that span. Jobs forked from the
warm launcher (``spacetools.launcher``) get their CPU seconds and peak RSS from its ``logs/launcher.jsonl``.
"""

from __future__ import annotations

import argparse
import csv
import sys
from datetime import datetime
from pathlib import Path


def latest_run_start(log_dir: Path = Path(".snakemake/log")) -> float | None:
    """Start (epoch s) of the newest Snakemake run, from its log's name (``2026-12-12T154241.564965.snakemake.log``)."""
    starts = []
    for path in log_dir.glob("*.snakemake.log"):
        try:
            starts.append(datetime.strptime(path.name.split(".snakemake")[0], "%Y-%m-%dT%H%M%S.%f").timestamp())
        except ValueError:
            continue
    return max(starts) if starts else None


def read_benchmarks(results: Path) -> list[dict]:
    """One row per benchmark TSV under ``results/benchmarks``: stage, job, wall s, CPU s, max RSS MiB, mtime."""
    rows = []
    for path in sorted((results / "benchmarks").rglob("*.tsv")):
        with path.open() as handle:
            records = list(csv.DictReader(handle, delimiter="\t"))
        if not records:
            continue
        last = records[-1]

        def number(key: str) -> float:
            try:
                return float(last.get(key) or 0.0)
            except ValueError:  # "NA" when psutil could not measure
                return 0.0

        rows.append({"stage": path.parent.relative_to(results / "benchmarks").parts[0] if path.parent != results / "benchmarks" else "other",
                     "job": path.stem, "wall_s": number("s"), "cpu_s": number("cpu_time"),
                     "max_rss_mib": number("max_rss"), "mtime": path.stat().st_mtime})
    return rows


def merge_launcher_usage(rows: list[dict], records: list[dict], tolerance_s: float = 3.0) -> int:
    """Add the CPU seconds and peak RSS of jobs forked from the warm launcher to their benchmark rows.

    A forked job's work happens in a child of the launcher, outside the process tree Snakemake's benchmark
    measures (which then holds only the forwarding client). The launcher logs each child's usage
    (``logs/launcher.jsonl``); a record belongs to the row that ended at the same time after the same wall time.
    Returns how many rows were merged.

    >>> rows = [{"wall_s": 10.0, "cpu_s": 0.1, "max_rss_mib": 20.0, "mtime": 110.0}]
    >>> merge_launcher_usage(rows, [{"started": 100.2, "wall_s": 9.7, "cpu_s": 8.0, "max_rss_mib": 700.0}])
    1
    >>> rows[0]["cpu_s"], rows[0]["max_rss_mib"]
    (8.1, 700.0)
    """
    merged, used = 0, set()
    for row in rows:
        best, best_gap = None, tolerance_s
        for index, record in enumerate(records):
            if index in used:
                continue
            gap = abs(record["started"] + record["wall_s"] - row["mtime"]) + abs(record["wall_s"] - row["wall_s"])
            if gap < best_gap:
                best, best_gap = index, gap
        if best is not None:
            used.add(best)
            row["cpu_s"] = round(row["cpu_s"] + records[best]["cpu_s"], 3)
            row["max_rss_mib"] = max(row["max_rss_mib"], records[best]["max_rss_mib"])
            merged += 1
    return merged


def read_launcher_usage(results: Path) -> list[dict]:
    """The warm launcher's per-job records of a run under ``results`` (empty when it did not run)."""
    import json

    path = results / "logs" / "launcher.jsonl"
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if all(k in record for k in ("started", "wall_s", "cpu_s", "max_rss_mib")):
            records.append(record)
    return records


def per_stage(rows: list[dict]) -> list[dict]:
    """Jobs, wall seconds, CPU seconds and peak RSS per stage, in the order the stages finished."""
    stages: dict[str, dict] = {}
    for row in sorted(rows, key=lambda r: r["mtime"]):
        entry = stages.setdefault(row["stage"], {"stage": row["stage"], "jobs": 0, "wall_s": 0.0, "cpu_s": 0.0,
                                                 "max_rss_mib": 0.0})
        entry["jobs"] += 1
        entry["wall_s"] += row["wall_s"]
        entry["cpu_s"] += row["cpu_s"]
        entry["max_rss_mib"] = max(entry["max_rss_mib"], row["max_rss_mib"])
    return list(stages.values())


def plot_timeline(rows: list[dict], path: Path, title: str = "workflow run") -> None:
    """One bar per job from its start to its end (minutes since the first start), coloured by stage.

    Where the bars overlap two jobs shared the cores; a gap, or a single one-thread bar, is a core left idle.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    jobs = sorted(rows, key=lambda r: r["mtime"] - r["wall_s"])
    first = min(r["mtime"] - r["wall_s"] for r in jobs)
    stages = list(dict.fromkeys(r["stage"] for r in jobs))
    colours = {stage: plt.get_cmap("tab10")(k % 10) for k, stage in enumerate(stages)}
    figure, axis = plt.subplots(figsize=(11, max(3.0, 0.22 * len(jobs) + 1.2)))
    for k, row in enumerate(jobs):
        start = (row["mtime"] - row["wall_s"] - first) / 60
        axis.barh(k, row["wall_s"] / 60, left=start, color=colours[row["stage"]])
    axis.set_yticks(range(len(jobs)), [row["job"] for row in jobs], fontsize=7)
    axis.invert_yaxis()
    axis.set_xlabel("minutes since the first job started")
    axis.set_title(title)
    axis.legend(handles=[plt.Rectangle((0, 0), 1, 1, color=colours[s]) for s in stages], labels=stages,
                loc="lower right", fontsize=8)
    figure.tight_layout()
    from spacetools.io import atomic_path

    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=110)
    plt.close(figure)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="the profile's results_dir (e.g. results or results/smoke)")
    parser.add_argument("--csv", type=Path, help="also write the per-stage table here")
    parser.add_argument("--since", type=float, help="epoch seconds where the run began (default: the newest "
                                                    "Snakemake log's time)")
    parser.add_argument("--timeline", type=Path, help="also plot the latest run's jobs over time to this PNG")
    parser.add_argument("--longest", type=int, default=0, help="also list this many longest jobs")
    args = parser.parse_args(argv)
    rows = read_benchmarks(args.results)
    if not rows:
        print(f"no benchmark files under {args.results / 'benchmarks'}: run the workflow first", file=sys.stderr)
        return 1
    records = read_launcher_usage(args.results)
    merged = merge_launcher_usage(rows, records)
    stages = per_stage(rows)
    print(f"{'stage':<16}{'jobs':>6}{'wall s':>10}{'cpu s':>10}{'max RSS MiB':>13}")
    for entry in stages:
        print(f"{entry['stage']:<16}{entry['jobs']:>6}{entry['wall_s']:>10.1f}{entry['cpu_s']:>10.1f}"
              f"{entry['max_rss_mib']:>13.0f}")
    total_wall = sum(e["wall_s"] for e in stages)
    print(f"{'total':<16}{len(rows):>6}{total_wall:>10.1f}{sum(e['cpu_s'] for e in stages):>10.1f}")
    since = args.since if args.since is not None else latest_run_start()
    latest = [r for r in rows if since is None or r["mtime"] - r["wall_s"] >= since - 1]
    if latest:
        first = min(r["mtime"] - r["wall_s"] for r in latest)
        last = max(r["mtime"] for r in latest)
        print(f"elapsed of the latest run ({len(latest)} jobs, first job start to last job end): "
              f"{last - first:.1f} s = {(last - first) / 60:.1f} min")
    for row in sorted(latest, key=lambda r: -r["wall_s"])[:args.longest]:
        print(f"  {row['stage'] + '/' + row['job']:<40}{row['wall_s']:>10.1f} s wall{row['cpu_s']:>10.1f} s cpu")
    if args.timeline and latest:
        plot_timeline(latest, args.timeline, title=f"{args.results}: {len(latest)} jobs")
        print(f"timeline: {args.timeline}")
    if records:
        print(f"{merged} jobs ran forked from the warm launcher: their CPU seconds and peak RSS come from "
              f"{args.results / 'logs' / 'launcher.jsonl'}")
    if args.csv:
        from spacetools.io import atomic_path

        with atomic_path(args.csv) as temporary, open(temporary, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(stages[0]))
            writer.writeheader()
            writer.writerows(stages)
    return 0


if __name__ == "__main__":
    sys.exit(main())
