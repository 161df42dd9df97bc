"""`spacetools eval run`: any policy through the rollout loop, tools or not, resumable, scored per sample."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from spacetools.agent.policies import ScriptedPolicy, question_of
from spacetools.agent.prompts import COT_INSTRUCTIONS, DIRECT_INSTRUCTIONS
from spacetools.eval.reference_policies import oracle_answer
from spacetools.eval.runner import (
    EvalSettings,
    PolicySkipped,
    parse_policy_spec,
    resolve_policy,
    run_evaluation,
    stratified_subsample,
)

BIN = Path(sys.executable).parent


def _answers(records):
    """The oracle's answer for each question text (questions are unique within the small split's tasks)."""
    return {r.question: oracle_answer(r.task_type, r.ground_truth, r.id, r.answer) for r in records}


def _pointing_then_answer(records):
    """Turn 0: point at something with point1 (a real served tool); turn 1: the correct answer."""
    answers = _answers(records)

    def respond(conversation):
        if sum(m["role"] == "assistant" for m in conversation) == 0:
            return ('<think>look first</think>\n<tool_call>\n{"name": "point1.detect_one", "arguments": '
                    '{"image": 0, "obj_name": "the mug"}}\n</tool_call>')
        return answers[question_of(conversation).strip()]

    return ScriptedPolicy(respond, name="scripted-tools")


def test_stratified_subsample_is_per_task_fixed_and_independent(records):
    picked = stratified_subsample(records, 1, seed=3)
    assert sorted(r.qa_type for r in picked) == sorted({r.qa_type for r in records})
    assert [r.id for r in picked] == [r.id for r in stratified_subsample(records, 1, seed=3)]
    others = [r for r in records if r.qa_type != "grounding"]  # dropping a task keeps the other draws
    assert [r.id for r in stratified_subsample(others, 1, seed=3)] == [r.id for r in picked if r.qa_type != "grounding"]
    assert stratified_subsample(records, 0) == list(records)


def test_policy_specs_are_parsed_and_bad_ones_named():
    assert parse_policy_spec("api:openai:gpt-5") == ("api", "openai:gpt-5")
    for bad in ("checkpoint:", "api:claude", "gpt5", "oracle:x"):
        with pytest.raises(ValueError, match="expected checkpoint:<dir>"):
            parse_policy_spec(bad)


def test_api_policy_without_key_is_skipped_with_a_message(profile, monkeypatch):
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    with pytest.raises(PolicySkipped, match="api:anthropic:claude-sonnet-4-5"):
        resolve_policy("api:anthropic:claude-sonnet-4-5", profile=profile, toolshed=None, mode="cot",
                       settings=EvalSettings())


def test_tool_mode_evaluation_scores_trajectories_and_resumes(records, split_dir, profile, eval_toolshed, tmp_path):
    settings = EvalSettings.from_profile(profile, max_samples_per_task=1, max_turns=3)
    policy = _pointing_then_answer(records)
    scores = run_evaluation(records, tmp_path, profile=profile, policy=policy, model_name="scripted", split="test",
                            toolshed=eval_toolshed, settings=settings, records_root=str(split_dir), progress=False)
    tasks = {r.qa_type for r in records}
    assert scores["n"] == len(tasks) and scores["mode"] == "tools"
    filled = {name: column for name, column in scores["columns"].items() if column["n"]}
    assert len(filled) == 10 and all(column["score"] == 100.0 for column in filled.values())
    assert scores["tool_use"]["mean_tool_calls"] == 1.0 and scores["tool_use"]["stop_reasons"] == {"answer": len(tasks)}
    system = policy.seen[0][0]["content"]
    assert "<tools>" in system and "point1.detect_one" in system and "sam2" in system  # the stage-2 prompt
    lines = [json.loads(line) for line in (tmp_path / "trajectories.jsonl").read_text().splitlines()]
    call = lines[0]["turns"][0]["calls"][0]
    assert call["name"] == "point1.detect_one" and not call["error"] and call["image_paths"]
    assert (tmp_path / call["image_paths"][0]).exists()  # the tool's overlay was saved
    samples = [json.loads(line) for line in (tmp_path / "samples.jsonl").read_text().splitlines()]
    assert {s["tool_calls"] for s in samples} == {1} and all(s["tools_used"] == ["point1"] for s in samples)
    # every call names "the mug": grounded exactly in the questions that mention a mug
    questions = {r.id: " ".join(r.question.lower().split()) for r in records}
    mentions = [s["id"] for s in samples if "mug" in questions[s["id"]]]
    assert [s["id"] for s in samples if s["name_arguments_in_question"]] == mentions
    assert 0 < len(mentions) < len(samples)
    assert scores["tool_use"]["name_arguments"] == len(samples)
    assert scores["tool_use"]["name_argument_grounding"] == pytest.approx(len(mentions) / len(samples))

    again = _pointing_then_answer(records)  # a rerun finds every trajectory on disk: no generation at all
    rerun = run_evaluation(records, tmp_path, profile=profile, policy=again, model_name="scripted", split="test",
                           toolshed=eval_toolshed, settings=settings, records_root=str(split_dir), progress=False)
    assert again.calls == [] and rerun["columns"] == scores["columns"]


@pytest.mark.parametrize("mode, instructions", [("direct", DIRECT_INSTRUCTIONS), ("cot", COT_INSTRUCTIONS)])
def test_tool_free_modes_use_their_prompt_and_no_toolshed(records, split_dir, profile, tmp_path, mode, instructions):
    answers = _answers(records)
    policy = ScriptedPolicy(lambda c: answers[question_of(c).strip()] if "mug" not in question_of(c) else "",
                            name="direct")
    settings = EvalSettings.from_profile(profile, max_samples_per_task=1)
    scores = run_evaluation(records, tmp_path, profile=profile, policy=policy, mode=mode, model_name="m",
                            settings=settings, records_root=str(split_dir), progress=False)
    assert policy.seen[0][0]["content"] == instructions and scores["mode"] == mode
    assert scores["tool_use"]["mean_tool_calls"] == 0.0
    assert max(policy.calls) <= settings.batch_size  # the profile's batch size bounds each generation call


def test_a_failing_policy_scores_zero_and_keeps_every_sample(records, split_dir, profile, tmp_path):
    def broken(conversation):
        raise RuntimeError("CUDA out of memory")

    settings = EvalSettings.from_profile(profile, max_samples_per_task=1)
    scores = run_evaluation(records, tmp_path, profile=profile, policy=ScriptedPolicy(broken), mode="direct",
                            settings=settings, records_root=str(split_dir), progress=False)
    samples = [json.loads(line) for line in (tmp_path / "samples.jsonl").read_text().splitlines()]
    assert len(samples) == scores["n"] == len({r.qa_type for r in records})
    assert all(s["value"] == 0.0 and "CUDA out of memory" in s["reason"] for s in samples)
    assert scores["tool_use"]["stop_reasons"] == {"error": len(samples)}


@pytest.mark.slow  # three CLI processes, each importing torch: ~30 s on a loaded machine
def test_cli_evaluates_a_saved_checkpoint_and_the_oracle(split_dir, tmp_path, tiny_checkpoint):
    common = ["--profile", "configs/smoke.yaml", "--records", str(split_dir / "records.parquet"), "--quiet"]
    out = tmp_path / "eval" / "tiny" / "test"
    result = subprocess.run([str(BIN / "spacetools"), "eval", "run", "--policy", f"checkpoint:{tiny_checkpoint}",
                             "--mode", "direct", "--limit-per-task", "1", "--max-new-tokens", "8", "--out", str(out),
                             *common], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    scores = json.loads((out / "scores.json").read_text())
    assert scores["model"] == "tiny" and scores["mode"] == "direct" and scores["n"] == 11
    assert scores["policy"] == f"checkpoint:{tiny_checkpoint}" and scores["settings"]["max_new_tokens"] == 8
    assert len((out / "trajectories.jsonl").read_text().splitlines()) == 11
    oracle = tmp_path / "eval" / "oracle" / "test"
    result = subprocess.run([str(BIN / "spacetools"), "eval", "run", "--policy", "oracle", "--out", str(oracle),
                             *common], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((oracle / "scores.json").read_text())["columns"]["BOP-ASK Grasp-SR"]["score"] == 100.0
    skipped = subprocess.run([str(BIN / "spacetools"), "eval", "run", "--policy", "api:openai:gpt-5", "--mode", "cot",
                              "--out", str(tmp_path / "api"), *common], capture_output=True, text=True, check=False,
                             env={"PATH": str(BIN), "HOME": str(tmp_path), "HF_HUB_OFFLINE": "1"})
    assert skipped.returncode == 0 and "skipping api:openai:gpt-5" in skipped.stderr


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A tiny random-init policy saved as an HF folder (what training writes to {R}/train/<variant>/final)."""
    from spacetools.policy import save_policy
    from spacetools.policy.testing import tiny_policy

    model, processor = tiny_policy(max_length=1024)
    path = tmp_path_factory.mktemp("tiny") / "final"
    save_policy(model, processor, path)
    return path


def test_a_checkpoint_is_evaluated_with_the_prompt_it_trained_with(tmp_path):
    """GRPO stages leave spacetools_prompt.json in final/: evaluation reads it back for that checkpoint only."""
    import json

    from spacetools.eval.runner import _trained_prompt
    from spacetools.train.runner import PROMPT_FILE

    final = tmp_path / "single_tool_irl" / "final"
    final.mkdir(parents=True)
    assert _trained_prompt(f"checkpoint:{final}") is None  # SFT checkpoints carry none: the profile's prompt
    (final / PROMPT_FILE).write_text(json.dumps({"system_prompt": "S", "tools": ["point1"]}))
    assert _trained_prompt(f"checkpoint:{final}") == {"system_prompt": "S", "tools": ["point1"]}
    assert _trained_prompt("scripted_teacher") is None
