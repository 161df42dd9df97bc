"""The IRL teacher end to end: a phase-1 checkpoint (here a tiny random-init policy saved as one) collects on
real served tools through ``collect_irl``; the teaching set then copes with the few traces it keeps."""

from __future__ import annotations

import dataclasses
import json
import shutil

import pytest

from .conftest import write_tool_config


@pytest.fixture(scope="module")
def irl_checkpoint(tmp_path_factory):
    """A tiny random-init Qwen2.5-VL saved with ``save_policy``, laid out like ``{R}/teacher_irl/final/``."""
    from spacetools.policy import save_policy
    from spacetools.policy.testing import tiny_policy

    model, processor = tiny_policy(max_length=4096)
    final = tmp_path_factory.mktemp("teacher_irl") / "final"
    save_policy(model, processor, final)
    return final


@pytest.fixture(scope="module")
def irl_collected(irl_checkpoint, split, tool_models, profile, ray_cluster, tmp_path_factory):
    """``collect_irl`` on the tiny split: one attempt per task, two turns of 24 tokens each."""
    from spacetools.teachers.runs import collect_irl

    tools = write_tool_config(tool_models, tmp_path_factory.mktemp("irl_tools") / "tools.yaml", "test-teachers-irl")
    small = dataclasses.replace(profile, traces=dataclasses.replace(profile.traces, max_attempts_factor=1.0, workers=6),
                                phase1_irl=dataclasses.replace(profile.phase1_irl, max_turns=2,
                                                               max_response_length=24))
    out = tmp_path_factory.mktemp("traces") / "irl_teacher"
    stats = collect_irl(small, irl_checkpoint / "config.json", split, out, target=11, tool_config=tools,
                        progress=False)
    return out, stats, small, tools


def test_irl_teacher_collection_runs_scores_and_keeps_only_valid_traces(irl_collected, split):
    from spacetools.agent.trajectory import read_trajectories
    from spacetools.benchmarks import read_records
    from spacetools.rewards import score
    from spacetools.teachers.collect import read_kept, threshold_for

    out, stats, profile, _ = irl_collected
    records = {r.id: r for r in read_records(split)}
    attempts = read_trajectories(out / "attempts")
    assert stats["attempts"] == len(attempts) >= len({r.qa_type for r in records.values()})
    assert len({t.id for t in attempts}) == len(attempts) and {t.id for t in attempts} <= set(records)
    phase1_tools = set(profile.phase1_irl.tools)
    for trajectory in attempts:
        assert trajectory.policy == "irl_teacher" and 1 <= len(trajectory.turns) <= profile.phase1_irl.max_turns
        assert trajectory.stop_reason in ("answer", "max_turns", "no_action", "max_tokens", "error"), \
            trajectory.stop_reason
        assert trajectory.reward is not None and 0.0 <= trajectory.reward <= 1.0  # every attempt was scored
        assert "point1.detect_one" in trajectory.system_prompt and "sam2." not in trajectory.system_prompt
        for turn in trajectory.turns:  # whatever it wrote went through the parser; unknown tools were refused
            assert all(c.name.split(".")[0] in phase1_tools or c.error for c in turn.calls)
    collection = json.loads((out / "collection.json").read_text())
    assert collection["teacher"] == "irl_teacher" and collection["attempts"] == len(attempts)
    assert sum(e["attempts"] for e in collection["per_task"].values()) == len(attempts)
    kept = read_kept(out)
    assert len(kept) == collection["kept"] <= collection["correct"]
    for trajectory in kept:  # a random policy rarely answers right; what it keeps must still be a real success
        record = records[trajectory.id]
        value = score(record.task_type, trajectory.final_text, record.scoring_ground_truth()).value
        assert trajectory.stop_reason == "answer" and value >= threshold_for(record.task_type, profile.traces) - 1e-9


def test_teaching_set_reports_an_irl_shortfall(irl_collected, collected, tmp_path):
    from spacetools.teachers.collect import read_kept
    from spacetools.teachers.runs import make_teaching_set

    irl_out, irl_stats, profile, _ = irl_collected
    universal_out = collected[0]
    traces = tmp_path / "traces"
    shutil.copytree(universal_out, traces / "universal")
    shutil.copytree(irl_out, traces / "irl_teacher")
    card = make_teaching_set(profile, traces, tmp_path / "teaching_set")
    irl_kept, universal_kept = len(read_kept(irl_out)), len(read_kept(universal_out))
    mix = card["mix"]
    wanted = profile.traces.irl_teacher_samples
    assert mix["available"]["irl_teacher"] == irl_kept and mix["wanted"]["irl_teacher"] == wanted
    assert mix["shortfall"]["irl_teacher"] == max(0, wanted - irl_kept)
    assert card["teachers"]["irl_teacher"]["attempts"] == irl_stats["attempts"]
    assert card["conversations"] == mix["irl_teacher"] + mix["universal"] + mix["mock_robot"] > 0
    if mix["ratio_kept"]:  # only when the IRL share keeps most of the universal one
        assert mix["universal"] * profile.traces.mix_ratio[0] == mix["irl_teacher"] * profile.traces.mix_ratio[1]
    else:
        assert mix["universal"] == min(universal_kept, profile.traces.universal_teacher_samples
                                       + profile.traces.mock_robot_samples)
        assert "ratio is not kept" in mix["note"] or "universal only" in mix["note"]
    text = (tmp_path / "teaching_set" / "data_card.md").read_text()
    if mix["shortfall"]["irl_teacher"]:
        assert f"IRL teacher short by {mix['shortfall']['irl_teacher']}" in text
    assert "| irl_teacher |" in text and (tmp_path / "teaching_set" / "data_card.png").stat().st_size > 5000


def test_sampled_collection_is_seeded_and_a_new_temperature_starts_afresh(irl_collected, irl_checkpoint, split,
                                                                           tmp_path):
    """``traces.irl_temperature`` > 0 samples the teacher (rejection sampling): attempts made greedily are moved
    aside, not resumed, when the temperature changes, the samples differ from the greedy turns, and the same seed
    gives the same samples."""
    from spacetools.agent.trajectory import read_trajectories
    from spacetools.teachers.runs import collect_irl

    greedy_out, _, profile, tools = irl_collected
    greedy = {t.id: t.turns[0].text for t in read_trajectories(greedy_out / "attempts")}
    sampled_profile = dataclasses.replace(profile, traces=dataclasses.replace(profile.traces, irl_temperature=1.0))

    def run(out):
        collect_irl(sampled_profile, irl_checkpoint, split, out, target=11, tool_config=tools, progress=False)
        return {t.id: t.turns[0].text for t in read_trajectories(out / "attempts")}

    shutil.copytree(greedy_out, tmp_path / "a")  # a greedy collection, to be resumed under another temperature
    sampled = run(tmp_path / "a")
    aside = [p for p in (tmp_path / "a").iterdir() if p.name.startswith("attempts.stale-")]
    assert len(aside) == 1 and {t.id for t in read_trajectories(aside[0])} == set(greedy)
    assert json.loads((tmp_path / "a" / "collection.json").read_text())["decoding"] == "sampled, T=1"
    shared = set(greedy) & set(sampled)
    assert shared and any(greedy[i] != sampled[i] for i in shared)
    assert run(tmp_path / "b") == sampled
