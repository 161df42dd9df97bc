"""The variant registry: every recipe is runnable from the profiles' sections; the CLI lists it."""

from __future__ import annotations

import pytest

from spacetools.config import load_profile
from spacetools.train.runner import base_checkpoint, resolve_init, stage_data_path
from spacetools.train.variants import VARIANTS, get_variant


@pytest.mark.parametrize("profile_name", ["default", "smoke", "paper"])
def test_every_variant_resolves_in_every_profile(profile_name):
    profile = load_profile(f"configs/{profile_name}.yaml")
    for name in profile.variants:
        assert name in VARIANTS
    for recipe in VARIANTS.values():
        for stage in recipe.stages:
            assert getattr(profile, stage.section) is not None, (recipe.name, stage.section)
            assert str(stage_data_path(profile, stage)).startswith(profile.results_dir)
    base = base_checkpoint(profile)
    assert base == ("Qwen/Qwen2.5-VL-3B-Instruct" if profile_name == "paper" else f"{profile.results_dir}/base_model")
    assert resolve_init(profile, get_variant("direct_irl")) == base
    assert resolve_init(profile, get_variant("dirl")) == f"{profile.results_dir}/train/sft/final"


def test_recipes_encode_the_papers_comparisons():
    assert get_variant("teacher_irl").stages[0].prompt_phase == "phase1_irl"  # the two in-prompt examples
    assert get_variant("tool_nirl").stages[0].reward == "nirl" and not get_variant("tool_nirl").stages[0].uses_tools
    assert not get_variant("tool_free_rl").stages[0].uses_tools
    assert [s.kind for s in get_variant("wo_irl_teacher").stages] == ["sft", "grpo"]
    assert get_variant("wo_universal_teacher").stages[0].data == "irl_teacher"
    assert get_variant("single_tool_irl").stages[0].tools == ("point1",)
    assert get_variant("wo_stage2_irl").alias_of == "sft"


def test_cli_lists_the_variants(capsys):
    from spacetools.cli import main

    assert main(["train", "variants"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in VARIANTS)


def test_workflow_params_follow_the_sections_a_variant_reads():
    import dataclasses
    import json

    from spacetools.train.runner import variant_params

    profile = load_profile("configs/smoke.yaml")
    before = {name: variant_params(profile, name) for name in ("sft", "dirl", "tool_free_sft", "teacher_irl")}
    assert json.loads(before["sft"])["sections"].keys() == {"sft"}
    assert json.loads(before["dirl"])["sections"].keys() == {"stage2_irl"}
    relogged = dataclasses.replace(profile, sft=dataclasses.replace(profile.sft, save_every=7, log_every=3))
    assert variant_params(relogged, "sft") == before["sft"]  # bookkeeping does not rerun a stage
    edited = dataclasses.replace(profile, sft=dataclasses.replace(profile.sft, learning_rate=3e-4))
    after = {name: variant_params(edited, name) for name in before}
    assert after["sft"] != before["sft"] and after["tool_free_sft"] != before["tool_free_sft"]
    assert after["dirl"] == before["dirl"] and after["teacher_irl"] == before["teacher_irl"]
    assert json.loads(variant_params(profile, "wo_stage2_irl")) == {"alias_of": "sft"}


def test_the_default_phase_1_trains_on_the_pointing_tasks_each_with_a_training_task():
    """Phase-1 IRL's tasks are the ones a 2D point answers or decides; depth tasks are left to stage 2's tools."""
    from spacetools.benchmarks.tasks import TASKS
    from spacetools.train.variants import POINTING_TASKS, ROBOSPATIAL_TASKS

    profile = load_profile("configs/default.yaml")
    assert tuple(profile.phase1_irl.qa_types) == POINTING_TASKS
    assert not {"blink_depth", "cvbench_3d_depth"} & set(POINTING_TASKS)
    assert set(POINTING_TASKS) <= set(TASKS) and set(ROBOSPATIAL_TASKS) < set(POINTING_TASKS)
