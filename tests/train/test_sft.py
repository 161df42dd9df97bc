"""SFT with TRL's SFTTrainer: multi-turn tool dialogues, frozen vision tower, logs, curves and resume."""

from __future__ import annotations

import importlib.util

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
