"""Training: teaching SFT, interactive GRPO with live tools, the baselines and ablations (one registry).

Modules: ``sequences`` (conversations as ids + loss masks), ``rollout`` (token-exact sampling policy for the
rollout engine), ``rewards`` (task and NIRL rewards), ``sft`` (TRL SFTTrainer + our collator), ``grpo`` (the
GRPO loop), ``variants`` (recipes), ``runner`` (run a variant), ``checkpoint``, ``metrics``, ``data``, ``cli``.
"""

from __future__ import annotations

from .._lazy import lazy_exports

_EXPORTS = {
    "TokenSequence": "sequences", "encode_conversation": "sequences", "collate_sequences": "sequences",
    "TokenPolicy": "rollout", "GumbelSampler": "rollout",
    "RewardConfig": "rewards", "task_reward": "rewards", "trajectory_reward": "rewards", "nirl_reward": "rewards",
    "GRPOConfig": "grpo", "GRPOTrainer": "grpo", "group_advantages": "grpo",
    "ConversationCollator": "sft", "SFTRunConfig": "sft", "train_sft": "sft",
    "VARIANTS": "variants", "Recipe": "variants", "Stage": "variants", "get_variant": "variants",
    "run_variant": "runner", "run_stage": "runner", "base_checkpoint": "runner",
    "TrainingLog": "metrics", "plot_curves": "metrics",
}

__all__ = sorted(_EXPORTS)

__getattr__ = lazy_exports(__name__, _EXPORTS)
