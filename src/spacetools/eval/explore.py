"""Helpers behind the two researcher notebooks: a tour of every served tool on one scene, and trajectory replay.

The tour is a fixed plan of calls in the order a model would chain them (point, segment, depth, crops, 3D
box, grasp, code), each argument built from the scene file or from the session variables earlier calls
stored; methods the served config has but the plan does not know are listed, not guessed. Replay draws a
trajectory turn by turn with the images the model saw.
"""

from __future__ import annotations

import json
import math
import textwrap
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["filter_trajectories", "plot_tool_tour", "replay_figure", "run_tool_tour", "scene_target",
           "trajectory_summary"]


def scene_target(scene_file: str | Path) -> dict:
    """The first visible object of a scene file: its referring expression, category and 2D box centre."""
    scene = json.loads(Path(scene_file).read_text())
    objects = [o for o in scene["objects"] if o.get("in_frame", True) and o.get("visible_pixels", 1) > 0]
    target = max(objects, key=lambda o: o.get("visible_pixels", 0))
    x1, y1, x2, y2 = target["bbox_2d"]
    return {"expression": target.get("referring_expression") or target["name"], "category": target["category"],
            "bbox_2d": [x1, y1, x2, y2], "centre": [(x1 + x2) / 2, (y1 + y2) / 2]}


def _normalised_centre(target: dict, image_size: tuple[int, int]) -> tuple[float, float]:
    x, y = target["centre"]
    if max(x, y) > 1.0:  # pixel box
        x, y = x / image_size[0], y / image_size[1]
    return float(min(max(x, 0.0), 1.0)), float(min(max(y, 0.0), 1.0))


#: (method, arguments from (target, context)) in the order a model would chain them.
PlanStep = tuple[str, Callable[[dict, dict], dict]]


def _plan() -> list[PlanStep]:
    def point(context: dict) -> tuple[float, float]:
        return context.get("point") or context["centre"]

    return [
        ("point1.detect_one", lambda t, c: {"image": 0, "obj_name": t["expression"]}),
        ("point1.detect_all", lambda t, c: {"image": 0, "obj_name": t["category"]}),
        ("point2.detect_one", lambda t, c: {"image": 0, "obj_name": t["expression"]}),
        ("point2.detect_all", lambda t, c: {"image": 0, "obj_name": t["category"]}),
        ("sam2.segment_from_point", lambda t, c: {"image": 0, "x": point(c)[0], "y": point(c)[1]}),
        ("sam2.segment_from_points", lambda t, c: {"image": 0, "points": [list(point(c)), list(c["centre"])]}),
        ("depth_estimator.estimate_depth", lambda t, c: {"image": 0}),
        ("depth_estimator.estimate_depth_with_pointcloud", lambda t, c: {"image": 0}),
        ("image_ops.point_crop", lambda t, c: {"data": "$depth_map", "x": point(c)[0], "y": point(c)[1]}),
        ("image_ops.mask_crop", lambda t, c: {"image": 0, "mask": "$segmentation_mask"}),
        ("image_ops.point_to_3d", lambda t, c: {"x": point(c)[0], "y": point(c)[1], "depth_map": "$depth_map",
                                                "focal_length_px": "$focal_length_px"}),
        ("image_ops.project_to_2d", lambda t, c: {"points_3d": "$point_3d", "focal_length_px": "$focal_length_px",
                                                  "width": c["size"][0], "height": c["size"][1]}),
        ("bbox3d.compute_bbox", lambda t, c: {"point_cloud": "$point_cloud", "mask": "$segmentation_mask",
                                              "focal_length_px": "$focal_length_px", "table_aligned": True}),
        ("grasp_generator.compute_grasp", lambda t, c: {"point_cloud": "$point_cloud", "mask": "$segmentation_mask",
                                                        "image": 0, "focal_length_px": "$focal_length_px"}),
        ("code_executor.eval", lambda t, c: {"expression": "round(math.hypot(x - 0.5, y - 0.5), 3)",
                                             "variables": {"x": point(c)[0], "y": point(c)[1]}}),
        ("code_executor.exec", lambda t, c: {"code": "print(sorted([3, 1, 2]))"}),
    ]


def run_tool_tour(toolshed: Any, image: Any, target: dict) -> tuple[list[dict], list[str]]:
    """Call every planned method the Toolshed serves on ``image``; returns (results, methods not exercised).

    Each result: ``name, arguments, error, error_kind, text, images (PIL), variables, latency_s``. One
    session holds the image and the variables the calls store, and is released at the end.
    """
    import time

    served = set(toolshed.specs())
    size = tuple(image.size)
    context: dict = {"centre": _normalised_centre(target, size), "size": size}
    results = []
    session = toolshed.create_session_sync(images=[image])
    try:
        for name, arguments_of in _plan():
            if name not in served:
                continue
            arguments = arguments_of(target, context)
            started = time.perf_counter()
            output = toolshed.call_with_sync(name, arguments, session=session)
            latency = time.perf_counter() - started
            if name.endswith("detect_one") and not output.error and output.get_value():
                context.setdefault("point", tuple(float(v) for v in output.get_value()[:2]))
            results.append({"name": name, "arguments": arguments, "error": output.error,
                            "error_kind": output.error_kind, "text": output.render_text(),
                            "images": list(output.images), "variables": sorted(output.variables or {}),
                            "latency_s": latency})
    finally:
        toolshed.release_session_sync(session)
    planned = {name for name, _ in _plan()}
    return results, sorted(served - planned)


def plot_tool_tour(image: Any, results: Sequence[dict], path: str | Path | None = None, columns: int = 4) -> Any:
    """A grid: the input image, then each call's first returned image (or its text) titled by the method."""
    import matplotlib.pyplot as plt  # no backend forced: inline in notebooks, Agg when headless

    cells = [("input", image, "")] + [(r["name"], r["images"][0] if r["images"] else None, r["text"])
                                      for r in results]
    rows = math.ceil(len(cells) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.0 * rows), squeeze=False)
    for axis in axes.ravel():
        axis.axis("off")
    for axis, (title, picture, text), result in zip(axes.ravel(), cells, [None, *results]):
        colour = "firebrick" if result and result["error"] else "black"
        axis.set_title(title, fontsize=8, color=colour)
        if picture is not None:
            axis.imshow(picture)
        else:
            axis.text(0.0, 1.0, _wrap(text, 300), fontsize=6, va="top", transform=axis.transAxes,
                      family="monospace", color=colour)
    figure.tight_layout()
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path, dpi=110)
    return figure


def trajectory_summary(trajectories: Iterable[Any]):
    """One row per trajectory: id, task, reward, stop reason, turns, tool calls / errors and the tools used."""
    import pandas as pd

    rows = []
    for t in trajectories:
        rows.append({"id": t.id, "qa_type": t.metadata.get("qa_type", ""), "task_type": t.task_type,
                     "reward": t.reward, "stop_reason": t.stop_reason, "turns": len(t.turns),
                     "tool_calls": t.num_tool_calls, "tool_errors": t.num_tool_errors,
                     "tools": ",".join(sorted({c.name for turn in t.turns for c in turn.calls if c.name}))})
    return pd.DataFrame(rows, columns=["id", "qa_type", "task_type", "reward", "stop_reason", "turns", "tool_calls",
                                       "tool_errors", "tools"])


def filter_trajectories(trajectories: Iterable[Any], *, qa_type: str | None = None, task_type: str | None = None,
                        stop_reason: str | None = None, tool: str | None = None, min_reward: float | None = None,
                        max_reward: float | None = None, with_errors: bool | None = None) -> list[Any]:
    """Trajectories matching every given condition (``tool``: a tool or ``tool.method`` that was called)."""
    kept = []
    for t in trajectories:
        called = {c.name for turn in t.turns for c in turn.calls if c.name}
        reward = t.reward if t.reward is not None else 0.0
        if qa_type and t.metadata.get("qa_type") != qa_type or task_type and t.task_type != task_type:
            continue
        if stop_reason and t.stop_reason != stop_reason:
            continue
        if tool and not any(name == tool or name.split(".")[0] == tool for name in called):
            continue
        if min_reward is not None and reward < min_reward or max_reward is not None and reward > max_reward:
            continue
        if with_errors is not None and (t.num_tool_errors > 0) != with_errors:
            continue
        kept.append(t)
    return kept


def _wrap(text: str, limit: int, width: int = 52) -> str:
    """Text cut to ``limit`` characters and wrapped to fit one figure cell."""
    return "\n".join(textwrap.fill(line, width) for line in text[:limit].splitlines())


def _open(path: str, root: Path) -> Any:
    from PIL import Image

    resolved = Path(path) if Path(path).is_absolute() else root / path
    return Image.open(resolved).convert("RGB") if resolved.exists() else None


def replay_figure(trajectory: Any, root: str | Path, max_width: int = 4) -> Any:
    """One figure row per turn: the model's text, then each call with its output and returned image.

    Row 0 shows the question and the input images. Image paths are resolved against ``root`` (the folder of
    the trajectories file).
    """
    import matplotlib.pyplot as plt  # no backend forced: inline in notebooks, Agg when headless

    root = Path(root)
    rows: list[list[tuple[str, Any, str]]] = [[("question", None, trajectory.question)] +
                                              [(f"input {k}", _open(p, root), "") for k, p in
                                               enumerate(trajectory.image_paths)]]
    for turn in trajectory.turns:
        row = [(f"turn {turn.index}", None, turn.text)]
        for call in turn.calls:
            picture = _open(call.image_paths[0], root) if call.image_paths else None
            label = f"{call.name}{' (error)' if call.error else ''}"
            row.append((label, picture, f"{json.dumps(call.arguments)[:120]}\n-> {call.output_text[:220]}"))
        rows.append(row)
    width = min(max(len(r) for r in rows), max_width + 1)
    figure, axes = plt.subplots(len(rows), width, figsize=(3.4 * width, 2.6 * len(rows)), squeeze=False)
    for axis in axes.ravel():
        axis.axis("off")
    for r, row in enumerate(rows):
        for c, (title, picture, text) in enumerate(row[:width]):
            axis = axes[r, c]
            axis.set_title(title, fontsize=8, color="firebrick" if "(error)" in title else "black")
            if picture is not None:
                axis.imshow(picture)
            if text:
                axis.text(0.0, 1.0 if picture is None else -0.05, _wrap(text, 400), fontsize=6, va="top",
                          family="monospace", transform=axis.transAxes)
    reward = "–" if trajectory.reward is None else f"{trajectory.reward:.2f}"
    figure.suptitle(f"{trajectory.id} · reward {reward} · {trajectory.stop_reason} · answer "
                    f"{trajectory.final_answer!r}"[:160], fontsize=9)
    figure.tight_layout()
    return figure
