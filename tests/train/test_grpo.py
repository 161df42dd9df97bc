"""GRPO: live tool calls of different samples overlap, tool tokens carry no loss, advantages, a reward that rises,
resume."""

from __future__ import annotations

import time

import pytest
import torch

from spacetools.train.grpo import GRPOConfig, GRPOTrainer, group_advantages
from spacetools.train.rollout import TokenPolicy
from spacetools.train.sequences import IM_END

SQUARE = [[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]]
CALL = '<think>look</think><tool_call>{"name": "slow_pointer.detect_one", "arguments": {"image": 0, "obj_name": "mug"}}</tool_call>'


class ScriptedTokenPolicy(TokenPolicy):
    """TokenPolicy whose sampler is a script (turn 0: a slow tool call; then an answer right or wrong by rollout).

    The context handling and id recording are TokenPolicy's own; only the sampled ids come from the script.
    """

    def _generate_batch(self, keys, contexts, limit):
        from spacetools.agent.policies import PolicyOutput

        outputs = []
        for key, context in zip(keys, contexts):
            turn = self.turns.get(key, 0)
            self.turns[key] = turn + 1
            right = int(key.rsplit("r", 1)[1]) % 2 == 0
            text = CALL if turn == 0 else f"<think>ok</think><answer>[({0.5 if right else 0.95}, 0.5)]</answer>"
            ids = self.processor.tokenizer(text, add_special_tokens=False)["input_ids"] + [self.im_end_id]
            context.extend_ids(ids, text + IM_END, trainable=True)
            outputs.append(PolicyOutput(text=text, num_tokens=len(ids), metadata={"token_ids": ids}))
        return outputs


def _prompts(image, count=2):
    from spacetools.agent import RolloutTask
    from spacetools.train.data import PromptSet

    def build(index):
        return RolloutTask.from_question(f"Point at the mug {index}.", [image], "Use tools.", id=f"p{index}",
                                         task_type="point", ground_truth={"polygon": SQUARE})

    return PromptSet(count, build)


def test_group_advantages_normalise_within_groups():
    advantages, degenerate = group_advantages([1.0, 0.0, 1.0, 0.0, 0.3, 0.3, 0.3, 0.3], 4)
    assert advantages[:4] == pytest.approx([1.0, -1.0, 1.0, -1.0], abs=1e-3)
    assert advantages[4:] == [0.0] * 4 and degenerate == [False, True]
    centred, _ = group_advantages([1.0, 0.0], 2, scale=False)
    assert centred == [0.5, -0.5]


def test_tool_calls_of_different_samples_overlap_and_tool_tokens_are_masked(tiny_policy, toolshed, scene_image,
                                                                            tmp_path):
    model, processor = tiny_policy
    config = GRPOConfig(batch_size=2, num_rollouts=2, max_steps=1, max_turns=3, max_new_tokens=32, kl_coef=0.1,
                        learning_rate=1e-3, keep_rollouts=0)
    trainer = GRPOTrainer(model, processor, _prompts(scene_image), config, tmp_path, toolshed=toolshed,
                          tools=["slow_pointer"], policy_factory=ScriptedTokenPolicy)
    started = time.perf_counter()
    batch = trainer.rollout(0)
    wall = time.perf_counter() - started
    trajectories = batch["trajectories"]
    assert [t.num_tool_calls for t in trajectories] == [1, 1, 1, 1]
    assert not any(t.num_tool_errors for t in trajectories)
    latencies = [t.turns[0].calls[0].latency_s for t in trajectories]
    assert min(latencies) >= 0.9  # every call really waited on the slow tool ...
    assert wall < sum(latencies) * 0.75  # ... yet the four waits overlapped (serialised: >= 4 s)
    rewards = [r.value for r in batch["rewards"]]
    assert rewards[0] == rewards[2] == 1.0 and rewards[1] == rewards[3] < 0.5  # inside vs far outside the region

    tokenizer = processor.tokenizer
    for task in batch["tasks"]:
        sequence = batch["policy"].sequences[task.id]
        targets = tokenizer.decode([i for i, m in zip(sequence.ids, sequence.loss_mask) if m])
        context = tokenizer.decode([i for i, m in zip(sequence.ids, sequence.loss_mask) if not m])
        assert "<tool_response>" in context and "<tool_response>" not in targets
        assert "slow_pointer.detect_one" in targets and "<answer>" in targets
        assert len(sequence.image_grid_thw) >= 1

    samples, _ = trainer._samples(batch)

    def answer_logprobs():  # summed log-probability of each sample's own tokens under the current policy
        from spacetools.train.grpo import sequence_logprobs

        with torch.no_grad():
            tensors = trainer._batch_tensors(samples)
            logprobs, _ = sequence_logprobs(trainer.unwrapped, tensors)
            return (logprobs * tensors["loss_mask"][:, 1:]).sum(1)

    before = answer_logprobs()
    figures = trainer.optimise(samples)
    change = answer_logprobs() - before
    assert figures["trained_sequences"] == 4 and figures["grad_norm"] > 0
    # the rewarded answers gain probability relative to the unrewarded ones (shared tokens move both alike)
    assert change[0] - change[1] > 0.05 and change[2] - change[3] > 0.05
    vision = trainer.unwrapped.model.visual
    assert not any(p.requires_grad for p in vision.parameters())  # LLM-only training


def _direct_prompts(image, count=4):
    from spacetools.agent import RolloutTask
    from spacetools.train.data import PromptSet

    def build(index):
        return RolloutTask.from_question(f"Is there a mug {index}? Answer yes or no.", [image],
                                         "Answer inside <answer></answer>.", id=f"q{index}", task_type="yes_no",
                                         ground_truth={"answer": "yes"})

    return PromptSet(count, build)


def _letter_reward(trajectory, task):
    """A reward that varies between samples of a random policy: the share of letters in the response."""
    from spacetools.train.rewards import RewardResult

    text = trajectory.final_text or ""
    value = sum(ch.isalpha() for ch in text) / max(len(text), 1)
    return RewardResult(value, value)


def _non_letter_reward(trajectory, task):
    """Low for a random policy (~0.2), 1.0 for a response of digits and punctuation only."""
    from spacetools.train.rewards import RewardResult

    value = 1.0 - _letter_reward(trajectory, task).value
    return RewardResult(value, value)


def test_grpo_raises_a_learnable_reward(tiny_policy_dir, scene_image, tmp_path):
    """End to end (sampling, recorded ids, advantages, loss, optimiser), the policy moves toward higher reward.

    Measured: 0.22 -> 0.67, 0.24 -> 0.92, 0.18 -> 0.97 over 20 steps for seeds 0, 1, 2 (about 6 s each).
    """
    from spacetools.policy import load_policy

    model, processor = load_policy(tiny_policy_dir)
    config = GRPOConfig(batch_size=2, num_rollouts=8, max_steps=20, max_turns=1, max_new_tokens=8, kl_coef=0.0,
                        learning_rate=1e-2, save_every=1000, keep_rollouts=0, probe_prompts=4, probe_rollouts=4,
                        probe_every=10)
    trainer = GRPOTrainer(model, processor, _direct_prompts(scene_image), config, tmp_path,
                          rollout_overrides={"score": False}, reward_fn=_non_letter_reward)
    assert trainer.probe() == trainer.probe()  # the same prompts and sampling noise: the same policy scores the same
    trainer.train(progress=False)
    rewards = [row["reward_mean"] for row in trainer.log.rows if "reward_mean" in row]
    first, last = sum(rewards[:3]) / 3, sum(rewards[-3:]) / 3
    assert last > first + 0.2, rewards
    probes = {int(row["step"]): row["probe_reward"] for row in trainer.log.rows if "probe_reward" in row}
    assert sorted(probes) == [0, 10, 20] and probes[20] > probes[0] + 0.2, probes


@pytest.fixture
def leftover_bf16_accelerator(request):
    """accelerate's process-wide state left at bf16 by another trainer (TRL's GRPOTrainer defaults to it)."""
    from accelerate import Accelerator
    from accelerate.state import AcceleratorState

    if request.param:
        AcceleratorState._reset_state(reset_partial_state=False)
        Accelerator(cpu=True, mixed_precision="bf16")
    yield request.param
    if request.param:
        AcceleratorState._reset_state(reset_partial_state=False)


@pytest.mark.parametrize("leftover_bf16_accelerator", [False, True], indirect=True)
def test_bfloat16_autocast_scores_in_bfloat16_and_samples_in_float32(tiny_policy_dir, scene_image, tmp_path,
                                                                      leftover_bf16_accelerator):
    """``autocast: bfloat16``: the loss's forwards (gradients on) run their products in bfloat16, the rollouts'
    generation (no gradients) in float32, the reference's KL forward in bfloat16 too; the step trains. The same when
    an earlier trainer left accelerate's process state at bf16 (its autocast wrapper would reach generation)."""
    from spacetools.policy import load_policy

    model, processor = load_policy(tiny_policy_dir)
    config = GRPOConfig(batch_size=2, num_rollouts=4, max_steps=2, max_turns=1, max_new_tokens=8, kl_coef=0.05,
                        learning_rate=1e-2, save_every=1000, keep_rollouts=0, autocast="bfloat16")
    trainer = GRPOTrainer(model, processor, _direct_prompts(scene_image), config, tmp_path,
                          rollout_overrides={"score": False}, reward_fn=_letter_reward)
    seen = set()
    for network, name in ((trainer.unwrapped, "policy"), (trainer.reference, "reference")):
        network.model.language_model.layers[0].mlp.down_proj.register_forward_hook(
            lambda module, args, output, name=name: seen.add((name, torch.is_grad_enabled(), output.dtype)))
    trainer.train(progress=False)
    assert seen == {("policy", True, torch.bfloat16), ("policy", False, torch.float32),
                    ("reference", False, torch.bfloat16)}
    rows = [row for row in trainer.log.rows if "reward_mean" in row]
    assert len(rows) == 2 and all(row["grad_norm"] > 0 for row in rows)
    assert {p.dtype for p in trainer.unwrapped.parameters()} == {torch.float32}


@pytest.mark.parametrize("log_deleted", [False, True])  # True: Snakemake removed the killed job's log.csv
def test_a_killed_run_resumes_to_the_same_state(tiny_policy_dir, scene_image, tmp_path, log_deleted):
    from spacetools.policy import load_policy
    from spacetools.train.checkpoint import latest_checkpoint, save_state

    def trainer_for(out, steps=2):
        model, processor = load_policy(tiny_policy_dir)
        config = GRPOConfig(batch_size=2, num_rollouts=3, max_steps=steps, max_turns=1, max_new_tokens=12,
                            kl_coef=0.05, learning_rate=5e-3, save_every=1, keep_rollouts=0)
        return GRPOTrainer(model, processor, _direct_prompts(scene_image), config, out,
                           rollout_overrides={"score": False}, reward_fn=_letter_reward)

    straight = trainer_for(tmp_path / "straight")
    straight.train(progress=False)
    interrupted = tmp_path / "interrupted"
    killed = trainer_for(interrupted)  # runs step 1, saves its checkpoint, then "dies" before step 2
    killed.log.append(killed.train_step(0))
    save_state(interrupted, 1, killed.unwrapped, killed.processor, killed.optimizer, killed.scheduler,
               log_rows=killed.log.rows)
    killed.log.append({"step": 2, "reward_mean": -1.0})  # a row the dead run wrote after its checkpoint
    del killed
    if log_deleted:
        (interrupted / "log.csv").unlink()
    assert latest_checkpoint(interrupted).name == "step-000001"
    resumed = trainer_for(interrupted)
    resumed.train(progress=False)
    assert [row["step"] for row in resumed.log.rows] == [1, 2]
    assert resumed.log.rows[0]["reward_mean"] == pytest.approx(straight.log.rows[0]["reward_mean"], abs=1e-6)
    assert any(row["grad_norm"] > 0 for row in straight.log.rows)  # the policy really moved
    for name in ("reward_mean", "response_tokens", "kl"):
        assert resumed.log.rows[1][name] == pytest.approx(straight.log.rows[1][name], rel=1e-4, abs=1e-6)
    for a, b in zip(straight.unwrapped.parameters(), resumed.unwrapped.parameters()):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
    assert (interrupted / "final" / "config.json").exists() and (interrupted / "curves.png").exists()


def test_sampling_does_not_depend_on_the_batch(tiny_policy, scene_image):
    model, processor = tiny_policy
    conversation = [{"role": "user", "rollout_id": "a", "content": [{"type": "image", "image": scene_image},
                                                                      {"type": "text", "text": "Where is it?"}]}]
    other = [{"role": "user", "rollout_id": "b", "content": [{"type": "text", "text": "Something much longer " * 5}]}]
    alone = TokenPolicy(model, processor, seed=3).generate([conversation], max_new_tokens=16)[0]
    together = TokenPolicy(model, processor, seed=3).generate([other, conversation], max_new_tokens=16)[1]
    reseeded = TokenPolicy(model, processor, seed=4).generate([conversation], max_new_tokens=16)[0]
    assert alone.metadata["token_ids"] == together.metadata["token_ids"]
    assert alone.metadata["token_ids"] != reseeded.metadata["token_ids"]


def test_a_rollout_over_the_context_limit_is_not_generated_for(tiny_policy, scene_image):
    model, processor = tiny_policy
    short = [{"role": "user", "rollout_id": "a", "content": [{"type": "image", "image": scene_image},
                                                               {"type": "text", "text": "Where is it?"}]}]
    long = [{"role": "user", "rollout_id": "b", "content": [{"type": "text", "text": "Something much longer " * 40}]}]
    policy = TokenPolicy(model, processor, seed=3)
    limit = len(policy._context("a", short)) + 10
    policy = TokenPolicy(model, processor, seed=3, max_context_tokens=limit)
    alone = TokenPolicy(model, processor, seed=3).generate([short], max_new_tokens=16)[0]
    stopped, generated = policy.generate([long, short], max_new_tokens=16)
    assert stopped.metadata["context_limit"] == len(policy.sequences["b"]) > limit and stopped.num_tokens == 0
    assert generated.metadata["token_ids"] == alone.metadata["token_ids"]  # the other row as if alone
    assert policy.sequences["b"].num_targets == 0 and policy.sequences["a"].num_targets > 0
