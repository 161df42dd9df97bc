"""The paper's tables from score files: rows per definition, published numbers apart, and the CI check."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from spacetools.agent.trajectory import ToolCallRecord, Trajectory, Turn
from spacetools.eval.evaluate import score_outputs, write_evaluation
from spacetools.eval.reference_policies import chance_answer, oracle_answer
from spacetools.eval.tables import (
    ABLATION_TABLE,
    ablation_table,
    check_tables,
    classify_failure,
    copy_paper_reference,
    data_composition,
    failure_breakdown,
    interactive_rl_table,
    main_table,
    paper_reference,
    published_table,
    toolshed_tables,
)

BIN = Path(sys.executable).parent


def _oracle(record):
    return oracle_answer(record.task_type, record.ground_truth, record.id, record.answer)


def _chance(record):
    return chance_answer(record.task_type, record.ground_truth, record.id)


ANSWERERS = {  # real answers scored by the rewards library, differing per model
    "dirl": _oracle,
    "wo_stage2_irl": _chance,
    "tool_sft": lambda r: _oracle(r) if r.task_type in ("yes_no", "multiple_choice") else _chance(r),
    "base": lambda r: "<answer>I do not know</answer>",
    "base_cot": lambda r: _oracle(r) if r.qa_type.startswith("robospatial") else "",
}


@pytest.fixture(scope="module")
def results_dir(records, tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    for model, answer in ANSWERERS.items():
        write_evaluation(score_outputs(records, answer), root / "eval" / model / "test", model=model, split="test")
    return root


def _files(root, models):
    return [root / "eval" / model / "test" / "scores.json" for model in models]


def test_published_main_table_is_consistent_with_the_papers_own_arithmetic():
    published = published_table("main_table")
    assert len(published) == 15 and published.label.is_unique
    # RoboSpatial Overall is the sample-weighted mean of 228 VQA and 122 vacant questions.
    # Two printed rows do not satisfy it (GPT-5: 57.56 vs 58.39; Qwen2.5-VL-3B: 34.57 vs 35.71, also in Table 11):
    # transcribed as printed, and pinned here so that a transcription error elsewhere shows up.
    overall = (228 * published["RoboSpatial VQA"] + 122 * published["RoboSpatial Vacant"]) / 350
    off = published.label[(overall - published["RoboSpatial Overall"]).abs() > 0.01].tolist()
    assert off == ["GPT-5", "Qwen2.5-VL-3B"]
    ablation = published_table("ablation_table")
    assert ((ablation[["RoboSpatial", "RefSpatial", "Pose"]].mean(axis=1) - ablation.Mean).abs() < 0.011).all()
    assert set(paper_reference().table) == {"main_table", "robot_table", "ablation_table", "toolshed_comparison",
                                            "toolshed_tables", "interactive_rl_table", "reward_ablation",
                                            "data_composition", "failure_breakdown"}


def test_main_table_orders_rows_and_notes_missing_files(results_dir, tmp_path):
    result = main_table(_files(results_dir, ["base", "dirl", "not_run"]))
    assert list(result.measured.model) == ["dirl", "base"]  # canonical order, not the order given
    assert result.measured.loc[0, "RoboSpatial Overall"] == 100.0 and result.measured.loc[1, "BLINK Depth"] == 0.0
    assert any("not_run" in note for note in result.notes)
    result.write(tmp_path / "main_table.csv", tmp_path / "main_table.png")
    assert (tmp_path / "main_table.png").stat().st_size > 10_000
    assert "Claude Sonnet 4.5" not in (tmp_path / "main_table.csv").read_text()  # published rows stay apart


def test_ablation_rows_follow_the_definition_and_the_mean_is_computed(results_dir):
    result = ablation_table(_files(results_dir, ["dirl", "wo_stage2_irl", "tool_sft"]), split="test")
    table = result.measured.set_index(["paper_table", "label"])
    assert table.loc[("Table 4", "w/o Stage 2 IRL"), ["IRL-T", "Univ-T", "S2-IRL"]].tolist() == [1, 1, 0]
    dirl = table.loc[("Table 4", "SpaceTools (DIRL)")]
    assert dirl.Mean == 100.0 and ("Table 12", "SpaceTools (DIRL)") in table.index
    chance = table.loc[("Table 4", "w/o Stage 2 IRL")]
    assert math.isclose(chance.Mean, round((chance.RoboSpatial + chance.RefSpatial + chance.Pose) / 3, 2))
    missing = {row.label for row in ABLATION_TABLE.rows} - set(result.measured.label)
    assert missing == {"w/o IRL Teacher", "w/o Univ. Teacher", "Tool NIRL", "Direct IRL All."}
    assert sum("no score file" in note for note in result.notes) == 4


def test_training_logs_and_compositions_fill_their_columns(results_dir, tmp_path):
    train = tmp_path / "train"
    (train / "base_cot").mkdir(parents=True)
    pd.DataFrame({"step": range(1, 21), "reward": [0.1] * 10 + [0.5] * 10, "loss": 1.0}).to_csv(
        train / "base_cot" / "log.csv", index=False)
    (train / "base").mkdir()
    (train / "base" / "log.csv").write_text("step,loss\n1,2.0\n")  # no reward column: left empty
    result = interactive_rl_table(_files(results_dir, ["base", "base_cot"]),
                                  [train / "base" / "log.csv", train / "base_cot" / "log.csv"], split="test")
    rows = result.measured.set_index("model")
    assert rows.loc["base_cot", "train_reward_first"] == 0.1 and rows.loc["base_cot", "train_reward_last"] == 0.5
    assert math.isnan(rows.loc["base", "train_reward_last"]) and list(result.curves) == ["base_cot"]
    assert rows.loc["base_cot", "RoboSpatial Overall"] == 100.0 and rows.loc["base_cot", "RefSpatial"] == 0.0

    (train / "data_all_v1").mkdir()
    (train / "data_all_v1" / "composition.json").write_text(json.dumps({"qa_types": {"grounding": 7}}))
    write_evaluation(score_outputs([], _oracle), tmp_path / "eval" / "data_all_v1" / "test", "data_all_v1", "test")
    composition = data_composition([tmp_path / "eval" / "data_all_v1" / "test" / "scores.json"],
                                   [train / "data_all_v1" / "composition.json"], split="test")
    assert composition.measured.loc[0, "Ground."] == 7 and math.isnan(composition.measured.loc[0, "Vacant"])


def _trajectory(calls, stop="answer"):
    return Trajectory(id="t", question="q", stop_reason=stop, turns=[Turn(index=0, text="", calls=calls)])


def test_failures_are_attributed_to_their_most_direct_cause():
    failed = ToolCallRecord("grasp_generator.compute_grasp", {}, error=True, error_kind="tool_exception")
    fixed_later = ToolCallRecord("grasp_generator.compute_grasp", {}, error=False)
    bad_args = ToolCallRecord("sam2.segment_from_point", {}, error=True, error_kind="bad_arguments")
    assert classify_failure(_trajectory([failed]), {}) == "tool_error"
    assert classify_failure(_trajectory([failed, fixed_later]), {}) == "reasoning_error"
    assert classify_failure(_trajectory([bad_args]), {}) == "planning_error"
    assert classify_failure(_trajectory([], stop="max_turns"), {}) == "planning_error"
    assert classify_failure(_trajectory([], stop="error"), {}) == "other_error"
    assert classify_failure(None, {}) == "other_error"


def test_failure_breakdown_counts_add_up(results_dir, records):
    result = failure_breakdown([results_dir / "eval" / "wo_stage2_irl" / "test", results_dir / "eval" / "gone" / "test"])
    table = result.measured
    total = table[table.setting == "All"].iloc[0]
    assert total.samples == len(records) and table[table.setting != "All"].samples.sum() == len(records)
    assert total.failures == total.other_error > 0  # no trajectories were written for these samples
    assert (table[["tool_error", "planning_error", "reasoning_error", "other_error"]].sum(axis=1) == table.failures).all()
    assert any("gone" in note for note in result.notes)


def test_toolshed_tables_read_the_benchmark_csvs(tmp_path):
    pd.DataFrame({"system": ["naive HTTP", "Toolshed"], "instances": [1, 3], "calls": 8, "tool_latency_s": 0.3,
                  "wall_clock_s": [2.9, 0.95], "wall_clock_std_s": 0.0, "speedup_vs_http": [1.0, 3.07],
                  "repeats": 1}).to_csv(tmp_path / "table8_scaling.csv", index=False)
    result = toolshed_tables(tmp_path)
    speedup = result.measured[(result.measured.metric == "speedup_vs_http")]
    assert speedup.value.tolist() == [1.0, 3.07] and speedup.row.tolist() == ["naive HTTP 1 inst", "Toolshed 3 inst"]
    assert any("Table 9" in note for note in result.notes) and any("Table 10" in note for note in result.notes)
    assert set(result.published.paper_table) == {"Table 8", "Table 9", "Table 10"}


def test_check_passes_real_tables_and_catches_edits(results_dir):
    main_table(_files(results_dir, ANSWERERS)).write(results_dir / "main_table.csv")
    ablation_table(_files(results_dir, ["dirl", "wo_stage2_irl"])).write(results_dir / "tables" / "ablation_table.csv")
    failure_breakdown([results_dir / "eval" / "dirl" / "test"]).write(results_dir / "tables" / "failure_breakdown.csv")
    copy_paper_reference(results_dir / "paper_reference.csv")
    problems, checked = check_tables(results_dir)
    assert problems == [] and checked == ["main_table", "ablation_table", "failure_breakdown"]

    command = [str(BIN / "spacetools"), "tables", "check", str(results_dir), "--require", "main_table", "reward_ablation"]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    assert result.returncode == 1 and "reward_ablation" in result.stderr

    table = pd.read_csv(results_dir / "main_table.csv")
    table.loc[table.model == "wo_stage2_irl", "BLINK Depth"] = 99.0  # a hand-edited cell
    table.to_csv(results_dir / "main_table.csv", index=False)
    problems, _ = check_tables(results_dir)
    assert len(problems) == 1 and "wo_stage2_irl BLINK Depth = 99.0" in problems[0]
    table.loc[table.model == "wo_stage2_irl", "BLINK Depth"] = 140.0
    table.to_csv(results_dir / "main_table.csv", index=False)
    assert any("outside [0, 100]" in p for p in check_tables(results_dir)[0])
