"""Run by tests/train/test_distributed.py under torchrun: SFT then one GRPO step, 2 CPU processes (gloo)."""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main(policy_dir: str, image_path: str, out: str) -> None:
    import torch.distributed as dist
    from PIL import Image

    from spacetools.agent import RolloutTask
    from spacetools.config import TrainPhaseConfig
    from spacetools.policy import load_policy
    from spacetools.train.data import PromptSet
    from spacetools.train.grpo import GRPOConfig, GRPOTrainer
    from spacetools.train.rewards import RewardResult
    from spacetools.train.sft import SFTRunConfig, train_sft

    conversation = [{"role": "user", "content": [{"type": "image", "image": image_path},
                                                 {"type": "text", "text": "Is there a mug?"}]},
                    {"role": "assistant", "content": "<think>look</think><answer>yes</answer>"}]
    phase = TrainPhaseConfig(samples=8, batch_size=2, learning_rate=1e-3, epochs=1, algorithm="sft", max_steps=2,
                             max_prompt_length=512, max_response_length=64, save_every=100)
    model, processor = load_policy(policy_dir)
    train_sft(model, processor, [conversation] * 8, SFTRunConfig(phase), os.path.join(out, "sft"), progress=False)

    image = Image.open(image_path).convert("RGB")

    def build(index):
        return RolloutTask.from_question(f"Is there a mug {index}?", [image], "Answer.", id=f"q{index}",
                                         task_type="yes_no", ground_truth={"answer": "yes"})

    def reward(trajectory, task):
        text = trajectory.final_text or ""
        value = sum(ch.isalpha() for ch in text) / max(len(text), 1)
        return RewardResult(value, value)

    model, processor = load_policy(os.path.join(out, "sft", "final"))
    config = GRPOConfig(batch_size=4, num_rollouts=2, max_steps=1, max_turns=1, max_new_tokens=8, kl_coef=0.05,
                        learning_rate=1e-3, keep_rollouts=0)
    trainer = GRPOTrainer(model, processor, PromptSet(8, build), config, os.path.join(out, "grpo"),
                          rollout_overrides={"score": False}, reward_fn=reward)
    local_prompts = len(trainer._local(trainer._prompt_indices(0)))
    trainer.train(progress=False)
    first = next(p for p in trainer.unwrapped.parameters() if p.requires_grad).detach().flatten()[:64].tolist()
    report = {"rank": dist.get_rank(), "world": dist.get_world_size(), "backend": dist.get_backend(),
              "local_prompts": local_prompts, "rollouts_logged": trainer.log.rows[-1]["rollouts"]
              if trainer.log.rows else None, "weights": first}
    with open(os.path.join(out, f"rank{dist.get_rank()}.json"), "w") as handle:
        json.dump(report, handle)


if __name__ == "__main__":
    main(*sys.argv[1:4])
