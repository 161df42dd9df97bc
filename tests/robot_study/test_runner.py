"""The episode runner on real serving: Ray, Toolshed, the pybullet robot, SAM2 and the grasp tool.

The pointer here is Toolshed's test double (it points at the pixel nearest a colour hashed from the
name), so these tests check the loop, the judge, the files and resume, not the success rates; the
measured rates come from ``spacetools robot run`` with the trained pointers (see the slow test).
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import pytest

from spacetools.robot_study.judge import FAILURE_CAUSES


@pytest.fixture(scope="module")
def shed(study_tools):
    import ray

    from spacetools.robot_study.runner import study_tool_config
    from spacetools.toolshed import serve
    from spacetools.toolshed.testing import start_test_cluster

    started_here = start_test_cluster()
    toolshed = serve(study_tool_config(study_tools, name="test-robot-study"), detached=False, replace=True)
    yield toolshed
    if ray.is_initialized():
        toolshed.stop()
        if started_here:
            ray.shutdown()


def _check_rows(rows, episodes):
    assert [r["episode_id"] for r in rows] == [e.episode_id for e in episodes]
    for row in rows:
        assert 0 <= row["points"] <= row["max_points"] == (2 if row["category"] == "pick_and_place" else 1)
        assert row["success"] == (row["points"] == row["max_points"])
        assert (row["failure"] in FAILURE_CAUSES) != row["success"], row


def test_tiny_checkpoint_policy_is_scored_not_crashed(shed, tmp_path, episodes):
    """A random tiny Qwen2.5-VL checkpoint through make_policy("hf:<dir>"): it fails, and is scored."""
    from spacetools.policy import save_policy
    from spacetools.policy.testing import tiny_policy
    from spacetools.robot_study.runner import RunnerConfig, make_policy, run_episodes

    model, processor = tiny_policy(max_length=4096)
    save_policy(model, processor, tmp_path / "tiny" / "final")
    policy = make_policy(f"hf:{tmp_path / 'tiny' / 'final'}")
    assert policy.name == "tiny"
    chosen = [episodes["pp_red_ball_black_bin"]]
    rows = run_episodes(policy, shed, chosen, tmp_path / "out",
                        RunnerConfig(max_turns=2, max_new_tokens=16, prompt_style="brief"), progress=False)
    _check_rows(rows, chosen)
    assert all(r["points"] == 0 and r["failure"] in ("reasoning_error", "tool_error") for r in rows)
    assert all(math.isnan(r["ttfm_s"]) for r in rows)  # it never moved the arm


def test_scripted_teacher_episodes_tables_strips_and_resume(shed, tmp_path, episodes):
    from spacetools.agent.trajectory import read_trajectories
    from spacetools.robot_study.runner import make_policy, run_episodes
    from spacetools.robot_study.table import policy_table, task_table, write_csv, write_strips

    chosen = [episodes["pick_red_box"], episodes["rel_left_yellow_can"], episodes["pp_red_ball_black_bin"]]
    policy = make_policy("scripted_teacher")
    rows = run_episodes(policy, shed, chosen, tmp_path, progress=False)
    _check_rows(rows, chosen)
    trajectories = read_trajectories(tmp_path / "episodes.jsonl")
    assert [t.id for t in trajectories] == [f"scripted_teacher/{e.episode_id}" for e in chosen]
    for trajectory in trajectories:
        names = [c.name for turn in trajectory.turns for c in turn.calls]
        assert names[:2] == ["robot.capture_image", "robot.get_depth_with_pointcloud"]
        assert not any(n in ("robot.load_scene", "robot.inspect_world") for n in names)
        assert trajectory.metadata["robot"]["task_id"] in trajectory.id
        if "robot.execute_grasp" in names:  # it moved: the time to first movement is measured
            assert trajectory.metadata["robot"]["ttfm_s"] > 0
    table = policy_table(rows)
    assert table[0]["Model"] == "scripted_teacher" and table[0]["Pick (n)"].endswith("/1")
    assert sum(table[0][c] for c in FAILURE_CAUSES) == sum(not r["success"] for r in rows)
    write_csv(table, tmp_path / "robot_table.csv")
    write_csv(task_table(rows), tmp_path / "robot_tasks.csv")
    with open(tmp_path / "robot_tasks.csv") as handle:
        assert len(list(csv.DictReader(handle))) == 3
    strips = write_strips(tmp_path / "episodes.jsonl", tmp_path)
    assert [p.name for p in strips] == ["strip_pick.png", "strip_relational_pick.png", "strip_pick_and_place.png"]
    # Resume: a second run reads the episodes back instead of rolling them out again.
    again = make_policy("scripted_teacher")
    calls = []
    again.respond = lambda conversation: calls.append(1) or ""
    assert [r["points"] for r in run_episodes(again, shed, chosen, tmp_path, progress=False)] == \
        [r["points"] for r in rows]
    assert not calls


@pytest.mark.slow
@pytest.mark.skipif(not Path("results/tools/models/point1/model.safetensors").exists(),
                    reason="needs the default profile's trained pointers (snakemake results/tools/accuracy.csv)")
def test_scripted_teacher_completes_most_picks_with_the_trained_tools(tmp_path):
    """The measured claim of the study, on 7 pick tasks x 1 seed with the default tool profile."""
    import ray

    from spacetools.robot_study.runner import make_policy, run_episodes, study_tool_config
    from spacetools.robot_study.tasks import iter_episodes, task_ids
    from spacetools.toolshed import serve
    from spacetools.toolshed.testing import start_test_cluster

    os.environ.setdefault("SPACETOOLS_RESULTS", "results")
    start_test_cluster()
    toolshed = serve(study_tool_config("configs/tools/default.yaml", name="test-robot-study-slow"),
                     detached=False, replace=True)
    try:
        rows = run_episodes(make_policy("scripted_teacher"), toolshed, list(iter_episodes(task_ids(["pick"]), [0])),
                            tmp_path, progress=False)
    finally:
        toolshed.stop()
    assert sum(r["success"] for r in rows) >= 5, [(r["task_id"], r["failure_detail"]) for r in rows]
    assert ray.is_initialized()
