"""SFT with TRL's SFTTrainer: multi-turn tool dialogues, frozen vision tower, logs, curves and resume."""

from __future__ import annotations

import importlib.util
import shutil

import pytest
import torch

from spacetools.config import TrainPhaseConfig


def _phase(**values):
    base = dict(samples=16, batch_size=4, learning_rate=3e-3, epochs=1, algorithm="sft", max_steps=6,
                max_prompt_length=512, max_response_length=128, save_every=3, lr_scheduler="constant")
    base.update(values)
    return TrainPhaseConfig(**base)


def test_sft_learns_the_dialogues_and_freezes_the_vision_tower(tiny_policy, scene_image, tool_dialogue, tmp_path):
    from spacetools.policy import load_policy
    from spacetools.train.metrics import read_log
    from spacetools.train.sft import SFTRunConfig, train_sft

    model, processor = tiny_policy
    image = tmp_path / "scene.png"
    scene_image.save(image)
    conversations = [tool_dialogue(str(image), answer=f"({0.1 * k:.1f}, 0.5)") for k in range(8)]
    vision_before = [p.detach().clone() for p in model.model.visual.parameters()]
    final = train_sft(model, processor, conversations, SFTRunConfig(_phase()), tmp_path / "run", progress=False)
    rows = read_log(tmp_path / "run" / "log.csv")
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert rows[-1]["loss"] < rows[0]["loss"] * 0.8
    trained, _ = load_policy(final)
    assert all(torch.equal(a, b) for a, b in zip(vision_before, trained.model.visual.parameters()))
    assert (tmp_path / "run" / "curves.png").stat().st_size > 1000
    if importlib.util.find_spec("tensorboard"):  # the dev extra: scalars under run/tensorboard/, as GRPO's
        assert list((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))
    # a second run finds the checkpoint of step 6 and has nothing left to do; the log keeps its rows
    model2, processor2 = load_policy(final)
    train_sft(model2, processor2, conversations, SFTRunConfig(_phase()), tmp_path / "run", progress=False)
    assert [r["step"] for r in read_log(tmp_path / "run" / "log.csv")] == [1, 2, 3, 4, 5, 6]
    # Snakemake deletes a rerun job's log.csv first: the checkpoint's trainer state gives the rows back
    (tmp_path / "run" / "log.csv").unlink()
    train_sft(model2, processor2, conversations, SFTRunConfig(_phase()), tmp_path / "run", progress=False)
    restored = read_log(tmp_path / "run" / "log.csv")
    assert [r["step"] for r in restored] == [1, 2, 3, 4, 5, 6]
    assert [r["loss"] for r in restored] == [r["loss"] for r in rows]


def test_a_killed_sft_resumes_from_its_checkpoints_weights(tiny_policy_dir, scene_image, tool_dialogue, tmp_path):
    """Stopped after its step-3 checkpoint, a run goes on from that checkpoint's weights to the uninterrupted run's
    steps 4-6 (the Trainer's own resume loaded no tensor of a Qwen2.5-VL checkpoint: it went on from the start)."""
    from spacetools.policy import load_policy
    from spacetools.train.metrics import read_log
    from spacetools.train.sft import SFTRunConfig, train_sft

    image = tmp_path / "scene.png"
    scene_image.save(image)
    conversations = [tool_dialogue(str(image), answer=f"({0.1 * k:.1f}, 0.5)") for k in range(8)]

    def run(out, **phase):
        model, processor = load_policy(tiny_policy_dir)
        train_sft(model, processor, conversations, SFTRunConfig(_phase(**phase)), out, progress=False)
        return read_log(out / "log.csv")

    straight = run(tmp_path / "straight")
    run(tmp_path / "killed", max_steps=3)  # ends at its step-3 checkpoint, as a run killed after it does
    checkpoints = tmp_path / "killed" / "checkpoints"
    cut_off = checkpoints / "checkpoint-5"  # a save killed after the weights, before trainer_state.json
    cut_off.mkdir()
    shutil.copy(checkpoints / "checkpoint-3" / "model.safetensors", cut_off)
    resumed = run(tmp_path / "killed")
    assert [r["step"] for r in resumed] == [1, 2, 3, 4, 5, 6]
    assert [p.name for p in checkpoints.glob("stale-*/*")] == ["checkpoint-5"]  # set aside, not resumed from
    losses = [r["loss"] for r in straight]
    assert losses[3] < losses[0] - 0.5  # by step 4 the uninterrupted run has learnt: a restart would not match it
    for got, wanted in zip(resumed[3:], straight[3:]):
        assert got["loss"] == pytest.approx(wanted["loss"], rel=1e-3)
    final_straight, _ = load_policy(tmp_path / "straight" / "final")
    final_resumed, _ = load_policy(tmp_path / "killed" / "final")
    initial, _ = load_policy(tiny_policy_dir)

    def distance(model_a, model_b):
        return sum(float((a - b).pow(2).sum()) for a, b in zip(model_a.parameters(), model_b.parameters())) ** 0.5

    # the same weights up to float noise (Adam's normalised steps turn the sign of a near-zero gradient into a whole
    # step): far nearer the uninterrupted run's than the training moved them
    assert distance(final_resumed, final_straight) < 0.1 * distance(final_straight, initial)


def test_an_sft_stage_without_conversations_passes_its_start_on(tiny_policy_dir, tmp_path):
    """"w/o universal teacher" when the IRL teacher kept nothing: the stage says so instead of stopping the DAG."""
    import json

    from spacetools.config import load_profile
    from spacetools.train.runner import run_stage
    from spacetools.train.variants import get_variant

    empty = tmp_path / "irl_teacher" / "trajectories.jsonl"
    empty.parent.mkdir()
    empty.write_text("")
    stage = get_variant("wo_universal_teacher").stages[0]
    assert stage.kind == "sft" and stage.data == "irl_teacher"
    final = run_stage(load_profile("configs/smoke.yaml"), stage, tiny_policy_dir, tmp_path / "out", str(empty),
                      progress=False)
    assert (final / "config.json").exists()
    assert json.loads((tmp_path / "out" / "skipped.json").read_text())["init"] == str(tiny_policy_dir)


def test_a_stage_resumes_only_a_run_of_the_same_start_data_and_config(tiny_policy_dir, tmp_path):
    """A stage rerun after its input changed (a retrained base) sets the old checkpoints aside instead of
    resuming them; an unchanged rerun keeps them."""
    import json
    import shutil

    from spacetools.config import load_profile
    from spacetools.train.runner import guard_run_state, run_matches, stage_fingerprint
    from spacetools.train.variants import get_variant

    profile = load_profile("configs/smoke.yaml")
    stage = get_variant("tool_sft").stages[0]
    init = tmp_path / "base"
    shutil.copytree(tiny_policy_dir, init)
    data = tmp_path / "trajectories.jsonl"
    data.write_text("{}\n")
    out = tmp_path / "stage"
    (out / "checkpoints" / "checkpoint-2").mkdir(parents=True)
    (out / "log.csv").write_text("step,loss\n1,2.0\n")

    first = stage_fingerprint(profile, stage, str(init), data)
    assert guard_run_state(out, first) is not None  # state without a run.json is not trusted
    assert not (out / "checkpoints").exists() and run_matches(out, first)
    (out / "checkpoints" / "checkpoint-2").mkdir(parents=True)
    assert guard_run_state(out, stage_fingerprint(profile, stage, str(init), data)) is None  # same run: resume
    assert (out / "checkpoints" / "checkpoint-2").is_dir()

    weights = next(init.glob("*.safetensors"))
    weights.write_bytes(weights.read_bytes() + b"\0")  # the base was retrained in place
    changed = stage_fingerprint(profile, stage, str(init), data)
    assert changed != first and not run_matches(out, changed)
    aside = guard_run_state(out, changed)
    assert aside is not None and (aside / "checkpoints" / "checkpoint-2").is_dir()
    assert not (out / "checkpoints").exists() and json.loads((out / "run.json").read_text()) == json.loads(
        json.dumps(changed, default=str))
    # how often a run saves is bookkeeping; what it learns from is not
    saving = load_profile("configs/smoke.yaml")
    saving.sft.save_every, saving.sft.learning_rate = 99, profile.sft.learning_rate
    assert stage_fingerprint(saving, stage, str(init), data) == changed
    saving.sft.learning_rate = profile.sft.learning_rate * 2
    assert stage_fingerprint(saving, stage, str(init), data) != changed


@pytest.mark.parametrize("precision", ["bfloat16", "none"])
def test_sft_forwards_run_in_the_phases_autocast_and_learn(tiny_policy_dir, scene_image, tool_dialogue, tmp_path,
                                                            precision):
    """``autocast: bfloat16`` reaches the Trainer (accelerate's mixed precision): the products of every training
    forward run in bfloat16, the weights stay float32, and the loss falls as in float32."""
    from spacetools.policy import load_policy
    from spacetools.train.metrics import read_log
    from spacetools.train.sft import SFTRunConfig, train_sft

    image = tmp_path / "scene.png"
    scene_image.save(image)
    conversations = [tool_dialogue(str(image), answer=f"({0.1 * k:.1f}, 0.5)") for k in range(8)]
    model, processor = load_policy(tiny_policy_dir)
    seen = set()
    model.model.language_model.layers[0].mlp.down_proj.register_forward_hook(
        lambda module, args, output: seen.add(output.dtype))
    final = train_sft(model, processor, conversations, SFTRunConfig(_phase(autocast=precision)), tmp_path / "run",
                      progress=False)
    assert seen == ({torch.bfloat16} if precision == "bfloat16" else {torch.float32})
    rows = read_log(tmp_path / "run" / "log.csv")
    assert rows[-1]["loss"] < rows[0]["loss"] * 0.8
    trained, _ = load_policy(final)
    assert {p.dtype for p in trained.parameters()} == {torch.float32}
    from accelerate import Accelerator

    # accelerate's per-process state is left as it was: a later GRPO trainer's Accelerator does not inherit bf16
    assert Accelerator(cpu=True).mixed_precision == "no"
