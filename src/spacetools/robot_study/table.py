"""The robot study's tables (the paper's Table 3 and its per-task appendix table) and episode strips.

Pick and Rel. Pick are success rates over episodes; Pick & Place is the partial success rate (points
over 2 per episode: 1 for the pick, 1 for the place), as in the paper; TTFM is the median time to first
movement. Failure causes are counted per policy (the paper's failure breakdown).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from pathlib import Path

from spacetools.robot_study.judge import FAILURE_CAUSES
from spacetools.robot_study.tasks import CATEGORIES, CATEGORY_LABELS, TASKS

__all__ = ["policy_table", "task_table", "write_csv", "write_strips"]


def _rate(rows: Sequence[dict], category: str) -> tuple[float, int, int]:
    chosen = [r for r in rows if r["category"] == category]
    points = sum(int(r["points"]) for r in chosen)
    total = sum(int(r["max_points"]) for r in chosen)
    return (100.0 * points / total if total else math.nan), points, total


def policy_table(rows: Sequence[dict]) -> list[dict]:
    """One row per policy: the three task categories (percent and counts), TTFM and failure causes.

    >>> rows = [{"policy": "p", "category": "pick", "points": 1, "max_points": 1, "ttfm_s": 2.0, "failure": ""},
    ...         {"policy": "p", "category": "pick", "points": 0, "max_points": 1, "ttfm_s": 4.0, "failure": "tool_error"}]
    >>> table = policy_table(rows)[0]
    >>> table["Pick"], table["Pick (n)"], table["TTFM (s)"], table["tool_error"]
    (50.0, '1/2', 3.0, 1)
    """
    table = []
    for policy in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == policy]
        row: dict = {"Model": policy}
        for category in CATEGORIES:
            rate, points, total = _rate(mine, category)
            label = CATEGORY_LABELS[category]
            row[label] = round(rate, 1) if not math.isnan(rate) else math.nan
            row[f"{label} (n)"] = f"{points}/{total}"
        times = [float(r["ttfm_s"]) for r in mine if r.get("ttfm_s") is not None and math.isfinite(float(r["ttfm_s"]))]
        row["TTFM (s)"] = round(statistics.median(times), 2) if times else math.nan
        row["episodes"] = len(mine)
        row["moved (%)"] = round(100.0 * len(times) / len(mine), 1) if mine else math.nan
        for cause in FAILURE_CAUSES:
            row[cause] = sum(r.get("failure") == cause for r in mine)
        table.append(row)
    return table


def task_table(rows: Sequence[dict]) -> list[dict]:
    """One row per (task, policy): successes or points over the seeds, like the paper's appendix table."""
    table = []
    for task_id, task in TASKS.items():
        for policy in dict.fromkeys(r["policy"] for r in rows):
            mine = [r for r in rows if r["task_id"] == task_id and r["policy"] == policy]
            if not mine:
                continue
            points = sum(int(r["points"]) for r in mine)
            total = sum(int(r["max_points"]) for r in mine)
            causes = {cause: sum(r.get("failure") == cause for r in mine) for cause in FAILURE_CAUSES}
            table.append({"category": CATEGORY_LABELS[task.category], "task": task.instruction,
                          "paper_task": task.paper_instruction, "task_id": task_id, "policy": policy,
                          "episodes": len(mine), "successes": sum(bool(r["success"]) for r in mine),
                          "points": points, "max_points": total,
                          "score": round(100.0 * points / total, 1) if total else math.nan, **causes,
                          "mapping_note": task.note})
    return table


def write_csv(rows: Sequence[dict], path: str | Path) -> Path:
    """Rows to CSV, atomically."""
    import csv
    import io

    from spacetools.io import write_text_atomic

    buffer = io.StringIO()
    fields = list(dict.fromkeys(key for row in rows for key in row)) or ["Model"]
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()})
    return write_text_atomic(Path(path), buffer.getvalue())


def _episode_frames(trajectory, root: Path) -> list[tuple[str, Path]]:
    frames = [("camera", root / trajectory.image_paths[0])] if trajectory.image_paths else []
    for turn in trajectory.turns:
        for call in turn.calls:
            method = call.name.split(".")[-1]
            if not call.image_paths:
                continue
            if method in ("detect_one", "detect_all") and len(frames) < 2:
                frames.append((f"{call.name.split('.')[0]}: {call.arguments.get('obj_name', '')}",
                               root / call.image_paths[0]))
            elif method == "compute_grasp":
                frames.append(("grasp pose", root / call.image_paths[0]))
            elif method in ("execute_grasp", "place_object_at_2d_location", "place_object_at_3d_location"):
                label = "after grasp" if method == "execute_grasp" else "after place"
                frames.append((label + ("" if "failed" not in call.output_text else " (failed)"),
                               root / call.image_paths[0]))
    return frames


def write_strips(episodes_path: str | Path, out_dir: str | Path, policy: str | None = None) -> list[Path]:
    """One PNG strip per category (``strip_<category>.png``): a successful episode if there is one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from spacetools.agent.trajectory import read_trajectories
    from spacetools.io import atomic_path

    episodes_path = Path(episodes_path)
    trajectories = read_trajectories(episodes_path)
    root = episodes_path.parent
    written = []
    for category in CATEGORIES:
        pool = [t for t in trajectories if t.metadata.get("robot", {}).get("category") == category
                and (policy is None or t.policy == policy)]
        if not pool:
            continue
        chosen = next((t for t in pool if t.metadata["robot"].get("success")), pool[0])
        frames = [(label, path) for label, path in _episode_frames(chosen, root) if path.exists()][:7]
        if not frames:
            continue
        figure, axes = plt.subplots(1, len(frames), figsize=(2.2 * len(frames), 2.6), squeeze=False)
        for axis, (label, path) in zip(axes[0], frames):
            axis.imshow(Image.open(path).convert("RGB"))
            axis.set_title(label, fontsize=7)
            axis.axis("off")
        outcome = chosen.metadata["robot"]
        figure.suptitle(f"{CATEGORY_LABELS[category]} - {chosen.policy}: \"{chosen.question}\" -> "
                        f"{outcome['points']}/{outcome['max_points']} points", fontsize=8)
        figure.tight_layout()
        target = Path(out_dir) / f"strip_{category}.png"
        with atomic_path(target) as temporary:
            figure.savefig(temporary, dpi=130, format="png")
        plt.close(figure)
        written.append(target)
    return written
