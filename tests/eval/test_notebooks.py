"""Every table notebook and the two researcher notebooks execute headless under papermill on real results."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd
import pytest

from spacetools.eval.tables import check_tables

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _papermill(notebook: str, out: Path, parameters: dict, cwd: Path = ROOT) -> None:
    import papermill

    papermill.execute_notebook(str(ROOT / "notebooks" / notebook), str(out), parameters=parameters,
                               kernel_name="python3", cwd=str(cwd), progress_bar=False)


@pytest.fixture(scope="module")
def evaluated(records, split_dir, profile, eval_toolshed, tmp_path_factory):
    """A results folder with a tool-using scripted evaluation (trajectories with tool images) and the oracle."""
    from spacetools.eval.runner import EvalSettings, run_evaluation

    from .test_runner import _pointing_then_answer

    root = tmp_path_factory.mktemp("results")
    settings = EvalSettings.from_profile(profile, max_samples_per_task=1, max_turns=3)
    for model, policy in (("scripted_teacher", _pointing_then_answer(records)), ("oracle", "oracle")):
        run_evaluation(records, root / "eval" / model / "test", profile=profile, policy=policy, model_name=model,
                       toolshed=eval_toolshed, settings=settings, records_root=str(split_dir), progress=False)
    return root


def test_explore_trajectories_replays_a_tool_run(evaluated, tmp_path):
    trajectories = evaluated / "eval" / "scripted_teacher" / "test" / "trajectories.jsonl"
    out = tmp_path / "explore_trajectories.ipynb"
    _papermill("explore_trajectories.ipynb", out, {"trajectories_path": str(trajectories), "tool": "point1",
                                                   "replay": 1, "html_path": str(tmp_path / "page.html")})
    executed = json.loads(out.read_text())
    outputs = [o for cell in executed["cells"] if cell["cell_type"] == "code" for o in cell.get("outputs", [])]
    assert any("image/png" in o.get("data", {}) for o in outputs)  # the replay figure was drawn
    assert any("11 selected" in "".join(o.get("text", "")) for o in outputs)
    assert "point1.detect_one" in (tmp_path / "page.html").read_text()


def test_table_notebooks_write_checked_csvs_and_figures(evaluated, tmp_path):
    scores = [str(evaluated / "eval" / m / "test" / "scores.json") for m in ("scripted_teacher", "oracle", "base")]
    _papermill("main_table.ipynb", tmp_path / "main.ipynb",
               {"score_files": scores, "csv_path": str(evaluated / "main_table.csv"),
                "png_path": str(evaluated / "main_table.png")})
    _papermill("failure_breakdown.ipynb", tmp_path / "failures.ipynb",
               {"eval_dirs": [str(evaluated / "eval" / "scripted_teacher" / "test")],
                "csv_path": str(evaluated / "tables" / "failure_breakdown.csv"),
                "png_path": str(evaluated / "tables" / "failure_breakdown.png")})
    table = pd.read_csv(evaluated / "main_table.csv")
    assert list(table.model) == ["scripted_teacher", "oracle"]
    assert (evaluated / "tables" / "failure_breakdown.png").stat().st_size > 5_000
    failures = pd.read_csv(evaluated / "tables" / "failure_breakdown.csv")
    assert failures[failures.setting == "All"].failures.iloc[0] == 0  # the scripted policy answered correctly
    problems, checked = check_tables(evaluated, require=["main_table", "failure_breakdown"])
    assert problems == [] and checked == ["main_table", "failure_breakdown"]


@pytest.mark.slow  # one kernel per notebook: ~40 s on a loaded machine
@pytest.mark.parametrize("notebook, parameters", [
    ("ablation_table.ipynb", {}), ("interactive_rl_table.ipynb", {"log_files": []}),
    ("reward_ablation.ipynb", {"log_files": []}), ("data_composition.ipynb", {"composition_files": []}),
    ("toolshed_comparison.ipynb", {"pairs": [["Scripted", "oracle", "scripted_teacher"]]}),
])
def test_every_score_table_notebook_runs(evaluated, tmp_path, notebook, parameters):
    name = notebook.removesuffix(".ipynb")
    scores = [str(evaluated / "eval" / m / "test" / "scores.json") for m in ("scripted_teacher", "oracle")]
    csv, png = evaluated / "tables" / f"{name}.csv", evaluated / "tables" / f"{name}.png"
    _papermill(notebook, tmp_path / notebook, {"score_files": scores, "split": "test", "csv_path": str(csv),
                                               "png_path": str(png), **parameters})
    assert png.stat().st_size > 5_000 and csv.exists()
    assert check_tables(evaluated, require=[name])[0] == ([] if name == "toolshed_comparison" else [f"{name}: no rows"])


@pytest.mark.slow  # serves the whole default tool profile (~30 s of Ray start-up and model loading)
def test_explore_tools_calls_every_served_tool(tmp_path_factory, tmp_path):
    """On a workflow-shaped results folder: a generated split and freshly trained tiny tool models."""
    from spacetools.benchmarks.config import DataConfig
    from spacetools.benchmarks.splits import generate_split
    from spacetools.tools.training.depth import train_depth_model
    from spacetools.tools.training.pointing import train_pointer

    results = tmp_path_factory.mktemp("smoke")
    config = DataConfig(image_size=64, splits={"train": 4, "test": 1}, tasks=["grounding"], shard_size=8)
    train = generate_split(config, "train", results / "data", progress=False)
    generate_split(config, "test", results / "data", progress=False)
    models = results / "tools" / "models"
    train_depth_model(train, models / "depth", {"steps": 4, "batch_size": 2, "image_size": 32, "base_channels": 8},
                      progress=False)
    for name, architecture in (("point1", "film"), ("point2", "xattn")):
        train_pointer(train, models / name, {"steps": 4, "batch_size": 4, "image_size": 32, "width": 16,
                                             "architecture": architecture}, name=name, progress=False)
    out, figure = tmp_path / "explore_tools.ipynb", tmp_path / "tour.png"
    _papermill("explore_tools.ipynb", out, {"results_dir": str(results), "figure_path": str(figure),
                                            "tool_config": str(ROOT / "configs" / "tools" / "default.yaml")})
    text = out.read_text()
    for method in ("point1.detect_one", "sam2.segment_from_point", "depth_estimator.estimate_depth_with_pointcloud",
                   "bbox3d.compute_bbox", "grasp_generator.compute_grasp", "code_executor.exec"):
        assert method in text
    assert "served methods this tour does not call: none" in text and figure.stat().st_size > 20_000
