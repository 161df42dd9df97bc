"""notebooks/robot_table.ipynb executes headless (papermill) on a robot table that the real runner wrote.

The runner serves the robot study's tools on Ray (pybullet robot, classical SAM2, grasp generator; the pointer is
Toolshed's test double) and judges three scripted-teacher episodes, one per category; the notebook must render
those rows beside the paper's Table 3 and write the CSV and the bar-chart PNG that tables.smk expects.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def robot_results(episodes, study_tools, tmp_path_factory):
    """``{R}/robot/`` as ``spacetools robot run`` writes it, for three judged scripted-teacher episodes."""
    import ray

    from spacetools.robot_study.runner import make_policy, run_episodes, study_tool_config
    from spacetools.robot_study.table import policy_table, task_table, write_csv
    from spacetools.toolshed import serve
    from spacetools.toolshed.testing import start_test_cluster

    out = tmp_path_factory.mktemp("robot")
    started_here = start_test_cluster()
    toolshed = serve(study_tool_config(study_tools, name="test-robot-notebook"), detached=False, replace=True)
    try:
        chosen = [episodes["pick_red_box"], episodes["rel_left_yellow_can"], episodes["pp_red_ball_black_bin"]]
        rows = run_episodes(make_policy("scripted_teacher"), toolshed, chosen, out, progress=False)
    finally:
        toolshed.stop()
        if started_here:
            ray.shutdown()
    write_csv(policy_table(rows), out / "robot_table.csv")
    write_csv(task_table(rows), out / "robot_tasks.csv")
    return out


@pytest.mark.slow
def test_robot_table_notebook_renders_measured_beside_published(robot_results, tmp_path):
    import papermill

    from spacetools.eval.tables import published_table

    csv_path, png_path = tmp_path / "tables" / "robot_table.csv", tmp_path / "tables" / "robot_table.png"
    executed = tmp_path / "robot_table.ipynb"
    # The parameters tables.smk passes (robot_csv, csv_path, png_path); tasks_csv defaults to the sibling file.
    papermill.execute_notebook(str(ROOT / "notebooks" / "robot_table.ipynb"), str(executed),
                               parameters={"robot_csv": str(robot_results / "robot_table.csv"),
                                           "csv_path": str(csv_path), "png_path": str(png_path)},
                               kernel_name="python3", cwd=str(ROOT), progress_bar=False)
    with open(robot_results / "robot_table.csv") as handle:
        source = list(csv.DictReader(handle))
    with open(csv_path) as handle:
        written = list(csv.DictReader(handle))
    assert [r["model"] for r in written] == [r["Model"] for r in source] == ["scripted_teacher"]
    for column in ("Pick", "Rel. Pick", "Pick & Place", "TTFM (s)"):
        ours, theirs = float(written[0][column]), float(source[0][column])
        assert (math.isnan(ours) and math.isnan(theirs)) or ours == theirs
    assert written[0]["Pick (n)"] == source[0]["Pick (n)"] and written[0]["Pick (n)"].endswith("/1")
    assert written[0]["Pick & Place (n)"].endswith("/2")
    assert png_path.stat().st_size > 20_000
    notebook = json.loads(executed.read_text())
    assert "parameters" in notebook["cells"][1]["metadata"]["tags"]
    shown = json.dumps([c.get("outputs", []) for c in notebook["cells"]])
    for label in published_table("robot_table")["label"]:  # the paper's rows are shown beside ours
        assert label in shown
    assert "Pick up the red box." in shown  # the per-task table was found beside robot_csv
