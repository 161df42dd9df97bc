"""Interactive GRPO: rollouts with live Toolshed tools, group-normalised advantages, clipped ratio and KL.

Design: our own loop around the :class:`~spacetools.agent.RolloutEngine` rather than TRL's ``GRPOTrainer``.
TRL 1.16 runs the tool calls of a batch sample by sample (one slow call stalls every later sample of the turn)
and its ``rollout_func`` path drops images, while the engine already dispatches every conversation's calls
concurrently to Toolshed and feeds tool images back. Generation is a :class:`~spacetools.train.rollout.TokenPolicy`
that records the exact ids it conditioned on and sampled, so the loss scores those ids (tool outputs, user and
system text are masked: only sampled tokens carry loss). The objective is TRL's/the paper's GRPO: per-token
``-min(rho A, clip(rho, 1-eps, 1+eps) A) + beta KL(pi || pi_ref)`` (k3 estimator) with the reference policy
frozen at the phase's starting checkpoint. Data parallel: every rank rolls out its own prompts (whole groups
stay on one rank, so advantages need no communication); gradients are averaged by accelerate/DDP.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import os
import random
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from spacetools.policy.precision import autocast, describe
from spacetools.policy.scoring import target_logprobs
from spacetools.train.rewards import RewardConfig, RewardResult, nirl_reward, trajectory_reward
from spacetools.train.rollout import ROLLOUT_KEY, TokenPolicy
from spacetools.train.sequences import TokenSequence, collate_sequences, encode_conversation

__all__ = ["GRPOConfig", "GRPOTrainer", "group_advantages", "sequence_logprobs"]

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class GRPOConfig:
    """Everything one GRPO phase needs (built from a profile section by :meth:`from_phase`)."""

    batch_size: int = 8  # prompts per optimiser step (all ranks together)
    num_rollouts: int = 4
    learning_rate: float = 1e-6
    max_steps: int = 10
    kl_coef: float = 1e-4
    entropy_coef: float = 0.0
    clip_epsilon: float = 0.2
    temperature: float = 1.0
    grpo_iterations: int = 1
    scale_rewards: bool = True
    loss_aggregation: str = "sequence"
    skip_degenerate_groups: bool = False
    resample_degenerate_attempts: int = 0
    max_turns: int = 4
    max_new_tokens: int = 256
    max_sequence_length: int = 4096
    micro_batch_size: int = 8
    generation_batch_size: int = 32
    warmup_ratio: float = 0.0
    lr_scheduler: str = "constant"
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0
    trainable: str = "llm"
    save_every: int = 50
    log_every: int = 1
    keep_rollouts: int = 4
    tool_timeout_s: float | None = 60.0
    seed: int = 0
    #: "task" (final-answer reward) or "nirl" (per-turn reference-call reward).
    reward: str = "task"
    #: A fixed probe batch (see :meth:`GRPOTrainer.probe`): prompts (0: off), rollouts each, every N steps (0:
    #: only at the start and the end).
    probe_prompts: int = 0
    probe_rollouts: int = 2
    probe_every: int = 0
    #: Scoring forwards (reference, old and trained log-probabilities) under autocast to this dtype ("none": float32;
    #: :mod:`spacetools.policy.precision`). All three use it, so the ratio and the KL compare like with like.
    autocast: str = "none"

    @classmethod
    def from_phase(cls, phase: Any, prompts: int, seed: int = 0, **overrides: Any) -> GRPOConfig:
        """From a :class:`spacetools.config.TrainPhaseConfig`; ``prompts`` sizes the epochs."""
        per_epoch = max(1, math.ceil(min(phase.samples, max(prompts, 1)) / phase.batch_size))
        steps = phase.max_steps if phase.max_steps > 0 else per_epoch * phase.epochs
        values = dict(
            batch_size=phase.batch_size, num_rollouts=phase.num_rollouts, learning_rate=phase.learning_rate,
            max_steps=steps, kl_coef=phase.kl_coef, entropy_coef=phase.entropy_coef, clip_epsilon=phase.clip_epsilon,
            temperature=phase.temperature, grpo_iterations=phase.grpo_iterations, scale_rewards=phase.scale_rewards,
            loss_aggregation=phase.loss_aggregation, skip_degenerate_groups=phase.skip_degenerate_groups,
            resample_degenerate_attempts=phase.resample_degenerate_attempts, max_turns=phase.max_turns,
            max_new_tokens=phase.max_response_length,
            max_sequence_length=phase.max_prompt_length + phase.max_response_length * phase.max_turns,
            micro_batch_size=phase.micro_batch_size, generation_batch_size=phase.generation_batch_size,
            warmup_ratio=phase.warmup_ratio, lr_scheduler=phase.lr_scheduler, weight_decay=phase.weight_decay,
            max_grad_norm=phase.max_grad_norm, trainable=phase.trainable, save_every=phase.save_every,
            log_every=phase.log_every, keep_rollouts=phase.keep_rollouts, seed=seed,
            probe_prompts=phase.probe_prompts, probe_rollouts=phase.probe_rollouts, probe_every=phase.probe_every,
            autocast=phase.autocast)
        values.update(overrides)
        return cls(**values)


def group_advantages(rewards: Sequence[float], group_size: int, scale: bool = True, eps: float = 1e-4
                     ) -> tuple[list[float], list[bool]]:
    """Group-normalised advantages ``(r - mean) / (std + eps)`` and, per group, whether it is degenerate.

    A degenerate group (all rewards equal) has zero advantages: it teaches nothing but the KL term.

    >>> advantages, degenerate = group_advantages([1.0, 0.0, 0.5, 0.5], 2)
    >>> [round(a, 3) for a in advantages], degenerate
    ([1.0, -1.0, 0.0, 0.0], [False, True])
    """
    values = torch.tensor(rewards, dtype=torch.float64).view(-1, group_size)
    centred = values - values.mean(dim=1, keepdim=True)
    std = values.std(dim=1, unbiased=False, keepdim=True)
    degenerate = (values.max(dim=1).values - values.min(dim=1).values) < 1e-9
    advantages = centred / (std + eps) if scale else centred
    return advantages.flatten().tolist(), degenerate.tolist()


def sequence_logprobs(model: Any, batch: dict, temperature: float = 1.0, with_entropy: bool = False
                      ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Per-token log-probabilities of ``batch["input_ids"][:, 1:]`` (and entropies) at ``temperature``.

    With a ``loss_mask`` only the trained tokens are scored (0 elsewhere; the LM head projects only those positions,
    :func:`spacetools.policy.scoring.target_logprobs`); without one, every token.
    """
    inputs = {k: v for k, v in batch.items() if k != "loss_mask"}
    mask = batch.get("loss_mask")
    return target_logprobs(model, inputs, torch.ones_like(batch["input_ids"]) if mask is None else mask,
                           temperature, with_entropy)


@dataclasses.dataclass
class _Sample:
    """One rollout ready for the loss."""

    sequence: TokenSequence
    advantage: float
    old_logprobs: torch.Tensor | None = None
    ref_logprobs: torch.Tensor | None = None


class GRPOTrainer:
    """Trains ``model`` (a Qwen2.5-VL) with interactive GRPO on ``prompts`` (a :class:`PromptSet`).

    ``toolshed`` (None: tool-free) serves the tools named in ``tools``; ``reward_config`` routes task rewards.
    ``out_dir`` receives ``log.csv``, ``curves.png``, ``rollouts/`` (a few trajectories per step),
    ``checkpoints/step-N/`` and, at the end, ``final/``. A run finds its latest checkpoint and resumes there.
    """

    def __init__(self, model: Any, processor: Any, prompts: Any, config: GRPOConfig, out_dir: str | os.PathLike,
                 toolshed: Any = None, tools: Sequence[str] | None = None, reward_config: RewardConfig | None = None,
                 accelerator: Any = None, rollout_overrides: dict | None = None, policy_factory: Any = None,
                 reward_fn: Any = None):
        from accelerate import Accelerator

        self.config, self.prompts = config, prompts
        self.processor, self.toolshed, self.tools = processor, toolshed, tools
        self.reward_config = reward_config or RewardConfig()
        self.out_dir = Path(out_dir)
        self.accelerator = accelerator or Accelerator(cpu=not torch.cuda.is_available())
        self.rollout_overrides = dict(rollout_overrides or {})
        #: Builds the rollout policy (``TokenPolicy`` or a subclass with the same recording contract).
        self.policy_factory = policy_factory or TokenPolicy
        #: ``f(trajectory, task) -> RewardResult`` replacing the config's reward (custom phases, tests).
        self.reward_fn = reward_fn
        if config.trainable == "llm":
            from spacetools.policy import freeze_vision_tower

            freeze_vision_tower(model)
        self.reference = None
        if config.kl_coef > 0:
            self.reference = copy.deepcopy(model).eval()
            for parameter in self.reference.parameters():
                parameter.requires_grad_(False)
        parameters = [p for p in model.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(parameters, lr=config.learning_rate, weight_decay=config.weight_decay)
        from transformers import get_scheduler

        scheduler = get_scheduler(config.lr_scheduler if config.lr_scheduler != "constant" else "constant_with_warmup",
                                  optimizer, num_warmup_steps=int(config.warmup_ratio * config.max_steps),
                                  num_training_steps=config.max_steps * config.grpo_iterations)
        self.model, self.optimizer, self.scheduler = self.accelerator.prepare(model, optimizer, scheduler)
        if self.accelerator.mixed_precision != "no":
            # accelerate keeps one state a process: another trainer in it (TRL's GRPOTrainer defaults to bf16)
            # leaves its mixed precision, and prepare() then wraps the forward in autocast, generation included.
            # GRPO casts its scoring forwards itself (config.autocast), so the wrapper comes off.
            logger.warning("accelerate's process state asks for %s mixed precision; GRPO ignores it and uses its "
                           "autocast setting (%s)", self.accelerator.mixed_precision, config.autocast)
            self.accelerator.unwrap_model(self.model, keep_fp32_wrapper=False)
        if self.reference is not None:
            self.reference = self.reference.to(self.accelerator.device)
        self.step = 0
        self.timings: dict[str, float] = {}
        from spacetools.train.metrics import TrainingLog

        self.log = TrainingLog(self.out_dir, enabled=self.accelerator.is_main_process)

    # ------------------------------------------------------------------ helpers
    @property
    def unwrapped(self) -> Any:
        return self.accelerator.unwrap_model(self.model)

    def _policy(self) -> TokenPolicy:
        """A fresh rollout policy (a prompt past the model's positions less a response is not generated for: the
        loop stops that rollout, "context_limit")."""
        config = self.config
        return self.policy_factory(self.unwrapped, self.processor, temperature=config.temperature,
                                   seed=config.seed, batch_size=config.generation_batch_size,
                                   max_new_tokens=config.max_new_tokens)

    def _engine(self, policy: TokenPolicy) -> Any:
        from spacetools.agent import RolloutConfig, RolloutEngine

        values = dict(max_turns=self.config.max_turns, max_new_tokens=self.config.max_new_tokens,
                      tool_timeout_s=self.config.tool_timeout_s, max_batch_size=self.config.generation_batch_size)
        values.update(self.rollout_overrides)
        return RolloutEngine(policy, self.toolshed, RolloutConfig(**values), tools=self.tools)

    def _prompt_indices(self, step: int) -> list[int]:
        """The global batch of prompt indices of ``step``: consecutive slices of per-epoch permutations."""
        size, batch = len(self.prompts), self.config.batch_size
        start = step * batch
        indices = []
        while len(indices) < batch:
            epoch, offset = divmod(start + len(indices), size)
            order = list(range(size))
            random.Random(self.config.seed * 1_000_003 + epoch).shuffle(order)
            indices += order[offset:offset + batch - len(indices)]
        return indices

    def _local(self, items: list) -> list:
        """This rank's share of a global list (whole groups per rank)."""
        world, rank = self.accelerator.num_processes, self.accelerator.process_index
        return items[rank::world]

    def _tasks(self, prompt_index: int, tag: str, count: int | None = None) -> list:
        base = self.prompts.task(prompt_index)
        tasks = []
        for k in range(self.config.num_rollouts if count is None else count):
            task = copy.copy(base)
            task.id = f"{base.id}#{tag}r{k}"
            task.messages = [dict(m) for m in base.messages]
            user = next((m for m in task.messages if m.get("role") == "user"), task.messages[0])
            user[ROLLOUT_KEY] = task.id
            task.metadata = dict(base.metadata)
            tasks.append(task)
        return tasks

    def _reward(self, trajectory: Any, task: Any) -> RewardResult:
        if self.reward_fn is not None:
            return self.reward_fn(trajectory, task)
        if self.config.reward == "nirl":
            text = trajectory.turns[0].text if trajectory.turns else ""
            return nirl_reward(text, task.metadata.get("reference_calls"), task.task_type, task.ground_truth,
                               self.reward_config)
        return trajectory_reward(trajectory, task, self.reward_config)

    # ------------------------------------------------------------------ rollouts
    def rollout(self, step: int) -> dict:
        """Roll out this rank's prompts of ``step`` (N each) and score them; resample degenerate groups."""
        config = self.config
        started = time.perf_counter()
        policy = self._policy()
        engine = self._engine(policy)
        groups = [self._tasks(i, f"s{step}") for i in self._local(self._prompt_indices(step))]
        tasks = [t for g in groups for t in g]
        trajectories = engine.run(tasks)
        stats = dict(engine.stats)
        rollout_s = time.perf_counter() - started
        scoring_started = time.perf_counter()
        rewards = [self._reward(t, task) for t, task in zip(trajectories, tasks)]
        scoring_s = time.perf_counter() - scoring_started
        _, degenerate = group_advantages([r.value for r in rewards], config.num_rollouts, config.scale_rewards)
        first_degenerate_rate = sum(degenerate) / max(len(degenerate), 1)
        attempts = 0
        while config.skip_degenerate_groups and any(degenerate) and attempts < config.resample_degenerate_attempts:
            attempts += 1
            rng = random.Random(config.seed * 7919 + step * 101 + attempts + 13 * self.accelerator.process_index)
            redo = [g for g, bad in enumerate(degenerate) if bad]
            fresh = [self._tasks(rng.randrange(len(self.prompts)), f"s{step}a{attempts}g{g}") for g in redo]
            again_started = time.perf_counter()
            fresh_trajectories = engine.run([t for f in fresh for t in f])
            rollout_s += time.perf_counter() - again_started
            for key in ("generation_s", "idle_waiting_on_tools_s"):
                stats[key] = stats.get(key, 0.0) + engine.stats.get(key, 0.0)
            scoring_started = time.perf_counter()
            fresh_rewards = [self._reward(t, task) for t, task in zip(fresh_trajectories, [t for f in fresh for t in f])]
            scoring_s += time.perf_counter() - scoring_started
            n = config.num_rollouts
            for position, g in enumerate(redo):
                span = slice(g * n, (g + 1) * n)
                groups[g] = fresh[position]
                tasks[span] = fresh[position]
                trajectories[span] = fresh_trajectories[position * n:(position + 1) * n]
                rewards[span] = fresh_rewards[position * n:(position + 1) * n]
            _, degenerate = group_advantages([r.value for r in rewards], n, config.scale_rewards)
        advantages, degenerate = group_advantages([r.value for r in rewards], config.num_rollouts,
                                                  config.scale_rewards)
        tool_wait = sum(t.timing.get("tool_wait_s", 0.0) for t in trajectories)
        if getattr(policy, "turn_cache", None) is not None:
            policy.turn_cache.clear()  # the rollouts are done: free their keys and values before training
        return {"tasks": tasks, "trajectories": trajectories, "rewards": rewards, "advantages": advantages,
                "degenerate": degenerate, "degenerate_rate_first": first_degenerate_rate, "policy": policy,
                "resample_attempts": attempts,
                "timing": {"rollout_s": rollout_s, "generation_s": stats.get("generation_s", 0.0),
                           "tool_wait_s": tool_wait, "model_idle_on_tools_s": stats.get("idle_waiting_on_tools_s", 0.0),
                           "scoring_s": scoring_s}}

    def probe_indices(self) -> list[int]:
        """The probe batch: ``probe_prompts`` prompt indices fixed by the seed (the same for the whole run)."""
        count = min(self.config.probe_prompts, len(self.prompts))
        return sorted(random.Random(self.config.seed * 1_000_003 + 99_991).sample(range(len(self.prompts)), count))

    def probe(self) -> dict:
        """Roll out the fixed probe batch with the current policy (no training) and return its mean figures.

        Every probe uses the same prompts and the same per-rollout sampling streams (the Gumbel noise is keyed by
        rollout id and turn), so two probes differ only where the policy did (common random numbers): the
        prompt mix, which moves a training step's mean, drops out. Sampling noise does not fully: once two
        policies' tokens part, their rollouts do too, so a 32-rollout probe still moves by about ±0.05.
        """
        config = self.config
        policy = self._policy()
        engine = self._engine(policy)
        tasks = []
        for index in self._local(self.probe_indices()):
            tasks += self._tasks(index, "probe", config.probe_rollouts)
        trajectories = engine.run(tasks) if tasks else []
        rewards = [self._reward(t, task) for t, task in zip(trajectories, tasks)]
        local = {"reward": sum(r.value for r in rewards), "accuracy": sum(r.accuracy for r in rewards),
                 "calls": sum(t.num_tool_calls for t in trajectories),
                 "errors": sum(t.num_tool_errors for t in trajectories), "n": len(rewards)}
        total = self._reduce_sums(local)
        n = max(total["n"], 1.0)
        return {"probe_reward": total["reward"] / n, "probe_accuracy": total["accuracy"] / n,
                "probe_tool_error_rate": total["errors"] / max(total["calls"], 1.0), "probe_rollouts": int(total["n"])}

    def _probe_due(self, step: int) -> bool:
        """Whether the probe runs after ``step`` steps (0: before the first)."""
        every = self.config.probe_every
        return self.config.probe_prompts > 0 and (
            step in (0, self.config.max_steps) or (every > 0 and step % every == 0))

    # ------------------------------------------------------------------ loss
    def _samples(self, batch: dict) -> tuple[list[_Sample], dict]:
        config = self.config
        samples, dropped_long, mismatch = [], 0, 0
        policy: TokenPolicy = batch["policy"]
        n = config.num_rollouts
        for index, (trajectory, task) in enumerate(zip(batch["trajectories"], batch["tasks"])):
            if config.skip_degenerate_groups and batch["degenerate"][index // n]:
                continue
            sequence = policy.sequences.get(task.id)
            if sequence is None or sequence.num_targets == 0:
                continue
            if len(sequence) > config.max_sequence_length:
                dropped_long += 1
                continue
            samples.append(_Sample(sequence, batch["advantages"][index]))
        checked = list(zip(batch["tasks"], batch["trajectories"]))[: max(1, len(batch["tasks"]) // 4)]
        for task, trajectory in checked:  # a spot check: would re-tokenising the text have given other ids?
            sequence = policy.sequences.get(task.id)
            if sequence is not None and task.id not in policy.mismatched:
                mismatch += int(_retokenised_differs(self.processor, sequence, conversation_of(task, trajectory)))
        return samples, {"dropped_long": dropped_long, "retokenization_drift": mismatch / max(len(checked), 1)}

    def _micro_batches(self, samples: list[_Sample]) -> list[list[_Sample]]:
        size = self.config.micro_batch_size
        local = [samples[i:i + size] for i in range(0, len(samples), size)]
        count = torch.tensor([len(local)], device=self.accelerator.device)
        most = int(self.accelerator.gather(count).max().item()) if self.accelerator.num_processes > 1 else len(local)
        return local + [[] for _ in range(most - len(local))]  # equal counts on every rank (DDP syncs each backward)

    def _batch_tensors(self, samples: list[_Sample]) -> dict:
        pad = self.processor.tokenizer.pad_token_id or 0
        batch = collate_sequences([s.sequence for s in samples], padding_side="right", pad_id=pad)
        return {k: v.to(self.accelerator.device) for k, v in batch.items()}

    @torch.no_grad()
    def _score_fixed(self, samples: list[_Sample], need_old: bool) -> None:
        for chunk in [samples[i:i + self.config.micro_batch_size]
                      for i in range(0, len(samples), self.config.micro_batch_size)]:
            batch = self._batch_tensors(chunk)
            if self.reference is not None:
                with autocast(self.reference, self.config.autocast):
                    ref, _ = sequence_logprobs(self.reference, batch, self.config.temperature)
                for row, sample in enumerate(chunk):
                    sample.ref_logprobs = ref[row]
            if need_old:
                with autocast(self.unwrapped, self.config.autocast):
                    old, _ = sequence_logprobs(self.unwrapped, batch, self.config.temperature)
                for row, sample in enumerate(chunk):
                    sample.old_logprobs = old[row]

    def _loss(self, chunk: list[_Sample], total_sequences: int, total_tokens: int) -> tuple[torch.Tensor, dict]:
        config = self.config
        batch = self._batch_tensors(chunk)
        with autocast(self.unwrapped, config.autocast):
            logprobs, entropy = sequence_logprobs(self.model, batch, config.temperature, with_entropy=True)
        mask = batch["loss_mask"][:, 1:].float()
        advantages = torch.tensor([s.advantage for s in chunk], device=logprobs.device).unsqueeze(1)
        old = (torch.nn.utils.rnn.pad_sequence([s.old_logprobs for s in chunk], batch_first=True)
               if chunk[0].old_logprobs is not None else logprobs.detach())
        old = old[:, : logprobs.shape[1]]
        ratio = torch.exp(logprobs - old)
        clipped = torch.clamp(ratio, 1 - config.clip_epsilon, 1 + config.clip_epsilon)
        per_token = -torch.minimum(ratio * advantages, clipped * advantages)
        kl = torch.zeros_like(per_token)
        if self.reference is not None:
            ref = torch.nn.utils.rnn.pad_sequence([s.ref_logprobs for s in chunk], batch_first=True)
            ref = ref[:, : logprobs.shape[1]]
            delta = ref - logprobs
            kl = torch.exp(delta) - delta - 1.0
            per_token = per_token + config.kl_coef * kl
        if config.entropy_coef:
            per_token = per_token - config.entropy_coef * entropy
        lengths = mask.sum(1).clamp(min=1.0)
        if config.loss_aggregation == "token":
            loss = (per_token * mask).sum() / max(total_tokens, 1)
        else:
            loss = ((per_token * mask).sum(1) / lengths).sum() / max(total_sequences, 1)
        with torch.no_grad():
            tokens = mask.sum()
            figures = {"kl": float((kl * mask).sum()), "entropy": float((entropy * mask).sum()),
                       "clipped": float((((ratio - clipped).abs() > 1e-8).float() * mask).sum()), "tokens": float(tokens)}
        return loss, figures

    def optimise(self, samples: list[_Sample]) -> dict:
        """``grpo_iterations`` optimiser steps on this batch of samples; returns loss/KL/entropy figures."""
        config = self.config
        self._score_fixed(samples, need_old=config.grpo_iterations > 1)
        counts = torch.tensor([len(samples), sum(s.sequence.num_targets for s in samples)],
                              device=self.accelerator.device, dtype=torch.float64)
        if self.accelerator.num_processes > 1:
            counts = self.accelerator.reduce(counts, reduction="sum")
        world = self.accelerator.num_processes
        # Each rank divides by the global count times world size: DDP's mean of gradients then gives the global mean.
        total_sequences, total_tokens = int(counts[0]) / world, int(counts[1]) / world
        figures = {"loss": 0.0, "kl": 0.0, "entropy": 0.0, "clipped": 0.0, "tokens": 0.0, "grad_norm": 0.0}
        for _ in range(config.grpo_iterations):
            chunks = self._micro_batches(samples)
            self.model.train()
            for position, chunk in enumerate(chunks):
                last = position == len(chunks) - 1
                context = self.accelerator.no_sync(self.model) if not last else _null_context()
                with context:
                    if chunk:
                        loss, part = self._loss(chunk, total_sequences, total_tokens)
                    else:  # this rank has fewer micro-batches than another: a zero loss keeps DDP in step
                        loss, part = _zero_loss(self.model), {}
                    self.accelerator.backward(loss)
                figures["loss"] += float(loss.detach())
                for key, value in part.items():
                    figures[key] += value
            if config.max_grad_norm and config.max_grad_norm > 0:
                norm = self.accelerator.clip_grad_norm_([p for p in self.model.parameters() if p.requires_grad],
                                                        config.max_grad_norm)
                figures["grad_norm"] = float(norm) if norm is not None else 0.0
            self.optimizer.step()
            self.scheduler.step()
            self.optimizer.zero_grad(set_to_none=True)
        tokens = max(figures["tokens"], 1.0)
        return {"loss": figures["loss"] / config.grpo_iterations, "kl": figures["kl"] / tokens,
                "entropy": figures["entropy"] / tokens, "clip_fraction": figures["clipped"] / tokens,
                "grad_norm": figures["grad_norm"], "trained_sequences": len(samples),
                "trained_tokens": figures["tokens"] / config.grpo_iterations}

    # ------------------------------------------------------------------ the loop
    def train_step(self, step: int) -> dict:
        """One GRPO step: rollouts, scoring, loss; returns the log row (already reduced over ranks)."""
        started = time.perf_counter()
        batch = self.rollout(step)
        samples, extra = self._samples(batch)
        optimisation_started = time.perf_counter()
        figures = self.optimise(samples)
        optimisation_s = time.perf_counter() - optimisation_started
        row = self._row(step, batch, figures, extra)
        row.update({f"time_{k}": v for k, v in batch["timing"].items()})
        row["time_optimisation_s"] = optimisation_s
        row["time_step_s"] = time.perf_counter() - started
        self._keep_rollouts(step, batch)
        return row

    def _row(self, step: int, batch: dict, figures: dict, extra: dict) -> dict:
        trajectories, rewards = batch["trajectories"], batch["rewards"]
        calls = sum(t.num_tool_calls for t in trajectories)
        local = {
            "reward_sum": sum(r.value for r in rewards), "accuracy_sum": sum(r.accuracy for r in rewards),
            "format_sum": sum(r.format for r in rewards), "rollouts": len(trajectories),
            "response_tokens_sum": sum(sum(turn.num_tokens or 0 for turn in t.turns) for t in trajectories),
            "turns_sum": sum(len(t.turns) for t in trajectories), "tool_calls_sum": calls,
            "tool_errors_sum": sum(t.num_tool_errors for t in trajectories),
            "answered_sum": sum(t.final_answer is not None for t in trajectories),
            "degenerate_sum": sum(batch["degenerate"]), "groups": len(batch["degenerate"]),
            "degenerate_first_sum": batch["degenerate_rate_first"] * len(batch["degenerate"]),
            "drift_sum": extra["retokenization_drift"], "reward_sq_sum": sum(r.value ** 2 for r in rewards),
        }
        total = self._reduce_sums(local)
        n = max(total["rollouts"], 1.0)
        mean = total["reward_sum"] / n
        return {
            "step": step + 1, "reward_mean": mean,
            "reward_std": math.sqrt(max(total["reward_sq_sum"] / n - mean ** 2, 0.0)),
            "accuracy_mean": total["accuracy_sum"] / n, "format_mean": total["format_sum"] / n,
            "loss": figures["loss"], "kl": figures["kl"], "entropy": figures["entropy"],
            "clip_fraction": figures["clip_fraction"], "grad_norm": figures["grad_norm"],
            "response_tokens": total["response_tokens_sum"] / n, "turns": total["turns_sum"] / n,
            "tool_calls": total["tool_calls_sum"] / n,
            "tool_error_rate": total["tool_errors_sum"] / max(total["tool_calls_sum"], 1.0),
            "answer_rate": total["answered_sum"] / n,
            "degenerate_rate": total["degenerate_first_sum"] / max(total["groups"], 1.0),
            "degenerate_after_resample": total["degenerate_sum"] / max(total["groups"], 1.0),
            "retokenization_drift": total["drift_sum"] / self.accelerator.num_processes,
            "trained_sequences": figures["trained_sequences"], "rollouts": int(total["rollouts"]),
            "learning_rate": self.scheduler.get_last_lr()[0],
        }

    def _reduce_sums(self, local: dict) -> dict:
        """``local`` sums of this rank, summed over every rank (the same dict of floats on each)."""
        keys = sorted(local)
        values = torch.tensor([float(local[k]) for k in keys], dtype=torch.float64, device=self.accelerator.device)
        if self.accelerator.num_processes > 1:
            values = self.accelerator.reduce(values, reduction="sum")
        return dict(zip(keys, values.tolist()))

    def _keep_rollouts(self, step: int, batch: dict) -> None:
        keep = self.config.keep_rollouts
        if keep <= 0 or not self.accelerator.is_main_process:
            return
        from spacetools.agent import TrajectoryWriter

        writer = TrajectoryWriter(self.out_dir / "rollouts")
        for trajectory, reward in list(zip(batch["trajectories"], batch["rewards"]))[:keep]:
            trajectory.metadata.update({"step": step + 1, "train_reward": reward.value})
            if trajectory.id not in writer.done_ids:
                writer.write(trajectory)

    def train(self, progress: bool = True) -> Path:
        """Run to ``max_steps`` (resuming from the latest checkpoint) and write ``final/``; returns its path."""
        from tqdm.auto import tqdm

        from spacetools.train.checkpoint import latest_checkpoint, load_state, save_state, saved_log_rows

        logger.info("GRPO scoring forwards in %s", describe(self.config.autocast, self.unwrapped))
        checkpoint = latest_checkpoint(self.out_dir)
        if checkpoint is not None:
            self.step = load_state(checkpoint, self.unwrapped, self.optimizer, self.scheduler)
            self.log.resume(self.step, saved_log_rows(checkpoint))
            logger.info("resumed from %s (step %d)", checkpoint, self.step)
        if self.step == 0 and self._probe_due(0) and not any(r.get("step") == 0 for r in self.log.rows):
            started = time.perf_counter()
            figures = self.probe()
            logger.info("probe before training: reward %.3f over %d rollouts (%.0f s)", figures["probe_reward"],
                        figures["probe_rollouts"], time.perf_counter() - started)
            self.log.append({"step": 0, **figures})
        bar = tqdm(total=self.config.max_steps, initial=self.step, desc="grpo", unit="step",
                   disable=not (progress and self.accelerator.is_main_process))
        while self.step < self.config.max_steps:
            row = self.train_step(self.step)
            self.step += 1
            if self._probe_due(self.step):
                row.update(self.probe())
                logger.info("probe after step %d: reward %.3f", self.step, row["probe_reward"])
            if (self.step % self.config.log_every == 0 or self.step == self.config.max_steps
                    or "probe_reward" in row):
                self.log.append(row)
            bar.set_postfix(reward=f"{row['reward_mean']:.3f}", kl=f"{row['kl']:.2g}", calls=f"{row['tool_calls']:.2f}")
            bar.update(1)
            if self.step % self.config.save_every == 0 and self.step < self.config.max_steps:
                self.accelerator.wait_for_everyone()
                if self.accelerator.is_main_process:
                    save_state(self.out_dir, self.step, self.unwrapped, self.processor, self.optimizer,
                               self.scheduler, log_rows=self.log.rows)
        bar.close()
        return self.finish()

    def finish(self) -> Path:
        """Write ``final/`` and ``curves.png`` (main process)."""
        from spacetools.policy import save_policy
        from spacetools.train.metrics import plot_curves

        self.accelerator.wait_for_everyone()
        final = self.out_dir / "final"
        if self.accelerator.is_main_process:
            temporary = self.out_dir / "final.partial"
            shutil.rmtree(temporary, ignore_errors=True)
            save_policy(self.unwrapped, self.processor, temporary)
            shutil.rmtree(final, ignore_errors=True)
            os.replace(temporary, final)
            plot_curves(self.log.rows, self.out_dir / "curves.png", title=f"GRPO {self.out_dir.name}")
            self.log.close()
        self.accelerator.wait_for_everyone()
        return final


class _null_context:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _zero_loss(model: Any) -> torch.Tensor:
    return sum(p.sum() * 0.0 for p in model.parameters() if p.requires_grad)


def conversation_of(task: Any, trajectory: Any) -> list[dict]:
    """Rebuild the engine's message list from the task's opening messages and the trajectory's turns."""
    messages = [dict(m) for m in task.messages]
    for turn in trajectory.turns:
        messages.append({"role": "assistant", "content": turn.text})
        for call in turn.calls:
            if call.error_kind == "turn_limit":
                continue
            content = [{"type": "text", "text": call.output_text}] + [{"type": "image", "image": i} for i in call.images]
            messages.append({"role": "tool", "name": call.name, "tool_call_id": call.id, "content": content})
        if turn.feedback:
            messages.append({"role": "user", "content": [{"type": "text", "text": turn.feedback}]})
    return messages


def _retokenised_differs(processor: Any, sequence: TokenSequence, messages: list[dict]) -> bool:
    """Whether re-encoding the rendered conversation gives other ids than the rollout recorded (drift)."""
    try:
        encoded = encode_conversation(processor, messages)
    except Exception:  # noqa: BLE001 (a conversation the template cannot split counts as drift)
        return True
    n = len(encoded.ids)
    return encoded.ids != sequence.ids[:n]
