"""The appendix studies: Table 13's pointing-reward variants and Table 14's data mixes, from registry to a run."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from types import SimpleNamespace

import pytest

from spacetools.config import load_profile
from spacetools.train.rewards import task_reward, trajectory_reward
from spacetools.train.runner import stage_records, stage_reward_config, stage_system_prompt
from spacetools.train.variants import (
    DATA_COMPOSITIONS,
    DATA_VARIANTS,
    FORMAT_WEIGHT,
    REWARD_ROWS,
    REWARD_VARIANTS,
    get_variant,
)

SQUARE = [[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]]
#: A point inside the square off its centre, one just outside (0.05 past the edge x = 0.6), one far outside.
INSIDE, NEAR, FAR = (0.55, 0.5), (0.65, 0.5), (0.9, 0.5)
F = math.exp(-5 * math.sqrt(2))


def _nndc(d):
    return (math.exp(-5 * d) - F) / (1 - F)


#: Hand-computed rewards at (INSIDE, NEAR, FAR) of a well-formed answer on a 128 x 128 image. Un-normalised
#: distances are in pixels: NNDC -d (d to the centroid (0.5, 0.5)), NSDH -s (s to the hull), NAC -dA/A0.
EXPECTED = {
    "reward_nndc": (1.0, _nndc(0.15), _nndc(0.4)),
    "reward_nndc_noclip": (_nndc(0.05), _nndc(0.15), _nndc(0.4)),
    "reward_nndc_nonorm": (1.0, -0.15 * 128, -0.4 * 128),
    "reward_nndc_format": (1.0 + FORMAT_WEIGHT, _nndc(0.15) + FORMAT_WEIGHT, _nndc(0.4) + FORMAT_WEIGHT),
    "reward_nndc_noexample": (1.0, _nndc(0.15), _nndc(0.4)),
    "reward_nsdh": (1.0, 0.5 * math.exp(-0.05), 0.5 * math.exp(-0.3)),
    "reward_nsdh_noclip": (0.5 + 0.5 * math.exp(-0.05), 0.5 * math.exp(-0.05), 0.5 * math.exp(-0.3)),
    "reward_nsdh_nonorm": (0.05 * 128, -0.05 * 128, -0.3 * 128),  # inside: max(6.4 px, 1)
    "reward_nac": (1.0, math.exp(-0.125), math.exp(-0.75)),  # the hull grows by 0.005 / 0.04 and 0.03 / 0.04
    "reward_nac_noclip": (1.0, math.exp(-0.125), math.exp(-0.75)),
    "reward_nac_nonorm": (1.0, -0.125, -0.75),
    "reward_binary": (1.0, 0.0, 0.0),
}


def test_registry_matches_the_papers_tables_and_the_eval_code():
    from spacetools.eval.tables import COMPOSITION_COLUMNS, DATA_COMPOSITION_TABLE, REWARD_ABLATION_TABLE

    assert [row.model for row in REWARD_ABLATION_TABLE.rows] == list(REWARD_VARIANTS) == list(EXPECTED)
    for row, (name, _, metric, norm, clip, format_, example) in zip(REWARD_ABLATION_TABLE.rows, REWARD_ROWS):
        assert row.flags == {"Norm.": int(norm), "Clip.": int(clip), "Format": int(format_),
                             "Example in Prompt": int(example)}, name
    assert [row.model for row in DATA_COMPOSITION_TABLE.rows] == list(DATA_VARIANTS)
    assert {qa for _, counts in DATA_COMPOSITIONS.values() for qa in counts} == set(COMPOSITION_COLUMNS.values())
    assert DATA_COMPOSITIONS["data_all_v3"][1] == {"robospatial_configuration": 2000, "robospatial_compatibility": 2000,
                                                   "grounding": 1000, "robospatial_vacant": 1000}
    eval_rules = Path("workflows/eval.smk").read_text()
    assert all(f'"{name}"' in eval_rules for name in REWARD_VARIANTS + DATA_VARIANTS)


@pytest.mark.parametrize("profile_name", ["default", "smoke", "paper"])
def test_each_study_recipe_builds_from_each_profile(profile_name):
    profile = load_profile(f"configs/{profile_name}.yaml")
    assert set(REWARD_VARIANTS + DATA_VARIANTS) <= set(profile.variants)  # eval.smk enables profile.variants
    for name, _, metric, norm, clip, format_, example in REWARD_ROWS:
        (stage,) = get_variant(name).stages
        assert stage.kind == "grpo" and stage.section == "ablation_irl" and stage.uses_tools
        assert stage.qa_types == ("robospatial_vacant",) and stage.tools == ("point2",)  # Molmo's slot
        config = stage_reward_config(profile, stage)
        assert (config.point_metric, config.point_normalise, config.point_clip) == (metric, norm, clip)
        assert config.format_weight == (FORMAT_WEIGHT if format_ else 0.0)
        prompt = stage_system_prompt(profile, stage, None)
        assert ("Example 2" in prompt) == example
        assert "point1.detect_one" not in prompt and ("point2.detect_one" in prompt) == example
    section = profile.ablation_irl
    for name in DATA_VARIANTS:
        (stage,) = get_variant(name).stages
        assert stage.tools == ("point1",) and "Example 2" in stage_system_prompt(profile, stage, None)
        assert dict(stage.composition) == DATA_COMPOSITIONS[name][1]
    if profile_name == "default":  # CPU cap: a few steps each, so all 16 runs take ~20-30 min on 2 cores
        assert 0 < section.max_steps <= 8 and section.max_steps * section.batch_size <= 64


def test_compositions_draw_the_asked_counts_with_balanced_yes_no():
    profile = load_profile("configs/default.yaml")
    path = "results/data_default/train/records.parquet"
    if not os.path.exists(path):
        pytest.skip("the default train split is not generated")
    section = dataclasses.replace(profile.ablation_irl, composition_scale=0.05)
    records, report = stage_records(profile, get_variant("data_no_grounding").stages[0], section, Path(path))
    assert report["qa_types"] == {"robospatial_configuration": 100, "robospatial_compatibility": 100,
                                  "grounding": 0, "robospatial_vacant": 100}
    answers = [r.answer for r in records if r.qa_type == "robospatial_compatibility"]
    assert answers.count("yes") == answers.count("no") == 50
    assert len({r.id for r in records}) == 300


def _answer(point, think=True):
    body = f"<answer>[({point[0]}, {point[1]})]</answer>"
    return ("<think>the free space is right of the can</think>" if think else "") + body


@pytest.mark.parametrize("name", REWARD_VARIANTS)
def test_reward_routing_gives_each_rows_reward(name):
    from PIL import Image

    from spacetools.agent import RolloutTask

    config = stage_reward_config(load_profile("configs/default.yaml"), get_variant(name).stages[0])
    task = RolloutTask.from_question("Point at the vacant space.", [Image.new("RGB", (128, 128))], "sys",
                                     task_type="point", ground_truth={"polygon": SQUARE})
    got = []
    for point in (INSIDE, NEAR, FAR):
        text = _answer(point)
        trajectory = SimpleNamespace(turns=[SimpleNamespace(text=text)], final_text=text)
        got.append(trajectory_reward(trajectory, task, config).value)
    assert got == pytest.approx(EXPECTED[name], rel=1e-6, abs=1e-9)
    # no point: 0 for every variant (above every un-normalised miss); no <think>: no format bonus
    assert task_reward("point", "<answer>somewhere</answer>", {"polygon": SQUARE}, config).value == 0.0
    unformatted = task_reward("point", _answer(INSIDE, think=False), {"polygon": SQUARE}, config, image_size=(128, 128))
    assert unformatted.value == pytest.approx(EXPECTED[name][0] - config.format_weight)


def test_tensorboard_events_are_written(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from spacetools.train.metrics import TrainingLog

    log = TrainingLog(tmp_path)
    for step, reward in ((1, 0.25), (2, 0.5), (3, -1.0)):
        log.append({"step": step, "reward_mean": reward, "note": "text is not a scalar"})
    log.truncate(2)  # a resume from step 2: TensorBoard drops step 3 as the CSV does
    log.append({"step": 3, "reward_mean": 0.75})
    log.close()
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    assert [(e.step, e.value) for e in events.Scalars("reward_mean")] == [(1, 0.25), (2, 0.5), (3, 0.75)]


@pytest.fixture(scope="module")
def study_profile(tmp_path_factory):
    """The smoke profile over a generated 4-scene train split in a temporary results dir."""
    from spacetools.benchmarks.config import DataConfig
    from spacetools.benchmarks.splits import generate_split

    root = tmp_path_factory.mktemp("results")
    config = DataConfig.from_dict({"image_size": 96, "splits": {"train": 4}, "shard_size": 4})
    generate_split(config, "train", root / "data", progress=False)
    return dataclasses.replace(load_profile("configs/smoke.yaml"), results_dir=str(root))


@pytest.mark.parametrize("name", ["reward_nndc_nonorm", "data_all_v1"])
def test_a_study_variant_runs_end_to_end(name, study_profile, tiny_policy_dir, toolshed, tmp_path):
    from spacetools.train.metrics import read_log
    from spacetools.train.runner import run_variant

    out = tmp_path / name
    final = run_variant(study_profile, name, out, init=tiny_policy_dir, toolshed=toolshed, progress=False)
    assert (final / "config.json").exists() and (out / "curves.png").exists()
    rows = read_log(out / "log.csv")
    assert [row["step"] for row in rows] == [1] and rows[0]["rollouts"] == 2 * 2  # smoke: 2 prompts x 2 rollouts
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))
    prompt = json.loads((final / "spacetools_prompt.json").read_text())  # evaluation reuses the training prompt
    assert prompt["tools"] == (["point2"] if name.startswith("reward_") else ["point1"])
    assert "# Tools" in prompt["system_prompt"]
    composition = json.loads((out / "composition.json").read_text())
    recipe = json.loads((out / "recipe.json").read_text())
    assert recipe["variant"] == name and recipe["init"] == tiny_policy_dir
    assert sum(composition["scheduled_qa_types"].values()) == 2
    if name == "data_all_v1":  # 0.004 x 500 = 2 per type; the 4 scenes have 2 yes and 2 no configurations
        assert composition["qa_types"] == {"robospatial_configuration": 2, "robospatial_compatibility": 2,
                                           "grounding": 2, "robospatial_vacant": 2}
        assert composition["paper_counts"]["grounding"] == 500
    else:
        assert composition["qa_types"] == {"robospatial_vacant": 4}
        assert composition["rewards"]["point_normalise"] is False
