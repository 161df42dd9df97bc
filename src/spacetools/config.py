"""Profiles (default, smoke, paper) share one schema of dataclasses; loading validates every key.

A profile is YAML; :func:`load_profile` turns it into a :class:`Profile` and raises
:class:`ConfigError` naming the file and the dotted key of the first unknown, missing or mistyped
value, so a typo fails before any work starts. Sections owned by a subpackage (``data``, ``policy``,
``base_model``) are plain mappings here, validated by that subpackage's own dataclass.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from .validation import ConfigError, build_dataclass, json_schema


@dataclass
class TrainPhaseConfig:
    """Hyper-parameters of one training phase (the columns of the paper's Table 6)."""

    samples: int
    batch_size: int
    learning_rate: float
    epochs: int
    algorithm: Literal["grpo", "sft"] = "grpo"
    warmup_ratio: float = 0.0
    lr_scheduler: Literal["constant", "cosine", "linear"] = "constant"
    kl_coef: float = 0.0
    entropy_coef: float = 0.0
    temperature: float = 1.0
    num_rollouts: int = 1
    max_prompt_length: int = 8192
    max_response_length: int = 8192
    max_turns: int = 8
    trainable: Literal["llm", "all"] = "llm"
    tools: list[str] = field(default_factory=list)
    gradient_accumulation_steps: int = 1
    skip_degenerate_groups: bool = False
    max_steps: int = -1  # caps the run on CPU profiles; -1 means epochs decide
    save_every: int = 100
    # ---- fields used by spacetools.train (defaults reproduce the paper's recipe) ----
    #: qa_types of the training split this phase draws prompts from (empty: every task).
    qa_types: list[str] = field(default_factory=list)
    #: GRPO clip range epsilon of the ratio (PPO-style clipped surrogate).
    clip_epsilon: float = 0.2
    #: Optimisation passes over one batch of rollouts (1: on-policy; the ratio is then 1 at the first pass).
    grpo_iterations: int = 1
    #: Divide group-centred rewards by the group's std (GRPO); False keeps centred rewards (Dr. GRPO).
    scale_rewards: bool = True
    #: "sequence": mean over each sequence's tokens, then over sequences (GRPO); "token": one mean over all tokens.
    loss_aggregation: Literal["sequence", "token"] = "sequence"
    #: With skip_degenerate_groups, up to this many re-draws of fresh prompts replace groups whose rewards are equal.
    resample_degenerate_attempts: int = 0
    #: Sequences per forward/backward micro-batch (memory knob; gradients are accumulated over the step).
    micro_batch_size: int = 8
    #: Conversations per generation call of the rollout engine.
    generation_batch_size: int = 32
    max_grad_norm: float = 1.0
    weight_decay: float = 0.0
    #: Recompute activations in the backward pass (memory for compute: for billion-parameter models on GPUs;
    #: TRL turns it on by default, which costs a tiny CPU policy a third more time a step for nothing).
    gradient_checkpointing: bool = False
    #: Training forwards under ``torch.autocast`` to this dtype, float32 weights and optimiser
    #: (:mod:`spacetools.policy.precision`): "bfloat16" is ~1.3-1.4x an SFT step on a CPU with AVX512-BF16 and the
    #: norm on GPUs; "none" keeps float32; "auto" is bfloat16 where the device has it natively, float32 elsewhere
    #: (emulated bfloat16 is slower). Generation stays float32.
    autocast: Literal["none", "bfloat16", "auto"] = "none"
    #: Write a row to log.csv every this many optimiser steps.
    log_every: int = 1
    #: Keep this many rollouts of each step as trajectories (for inspection; 0: none).
    keep_rollouts: int = 4
    #: Data-composition variants (Table 14) draw round(scale x the paper's count) prompts per qa_type.
    composition_scale: float = 1.0
    #: GRPO: a fixed probe batch of this many training prompts (0: none), rolled out without training at the
    #: start, every ``probe_every`` steps (0: only) and at the end, with the same sampling noise every time, so
    #: its mean reward (``probe_reward`` in log.csv) follows the policy rather than the step's prompts.
    probe_prompts: int = 0
    probe_rollouts: int = 2
    probe_every: int = 0
    #: GRPO: overrides of the profile's ``rewards:`` for this phase's stages (keys of :class:`RewardsConfig`), e.g.
    #: phase 1's ``tool_success_bonus``; a stage's own reward variant (Table 13's rows) goes on top.
    rewards: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        build_dataclass(RewardsConfig, self.rewards, "rewards")  # keys and value types, as the profile's rewards:
        for name in ("samples", "batch_size", "epochs", "num_rollouts", "max_turns"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.warmup_ratio < 1.0:
            raise ValueError(f"warmup_ratio must be in [0, 1), got {self.warmup_ratio}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        for name in ("probe_prompts", "probe_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("grpo_iterations", "micro_batch_size", "generation_batch_size", "log_every", "probe_rollouts"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.composition_scale <= 0:
            raise ValueError(f"composition_scale must be > 0, got {self.composition_scale}")
        if not 0.0 < self.clip_epsilon < 1.0:
            raise ValueError(f"clip_epsilon must be in (0, 1), got {self.clip_epsilon}")


@dataclass
class TracesConfig:
    """Teaching-set collection: the IRL teacher's and the universal teacher's traces and their mix."""

    irl_teacher_samples: int = 2000
    universal_teacher_samples: int = 6000
    mix_ratio: list[int] = field(default_factory=lambda: [1, 3])  # IRL teacher : universal teacher
    reward_threshold: float = 1.0
    #: Per task type overrides of ``reward_threshold`` for continuous rewards (IoU, MACE).
    reward_thresholds: dict[str, float] = field(default_factory=lambda: {"boxes": 0.5, "pose": 0.5, "grasp": 0.4})
    universal_teacher: Literal["scripted", "anthropic", "openai"] = "scripted"
    api_model: str = ""
    api_base_url: str = ""  # OpenAI-compatible endpoint (vLLM, SGLang) for universal_teacher: openai
    #: Conversations rolled out at once (the batch the rollout loop keeps in flight).
    workers: int = 8
    #: Mock-robot pick / pick-and-place traces (part of the universal teacher's share; the paper has ~500).
    mock_robot_samples: int = 500
    balance_answers: bool = True  # equal yes/no (and A/B) answers per task among kept traces
    #: Keep a correct trace whose every tool call failed (it shows a guess after errors, not tool use; a trace
    #: with a failed call and a retry that ran is kept either way, and so is one that answers without calls).
    keep_failed_tool_use: bool = False
    max_turns: int = 6
    max_new_tokens: int = 256  # the IRL teacher's response limit
    #: Attempts stop after this many times the target per task (the teacher's failures are dropped).
    max_attempts_factor: float = 4.0
    #: The same for the IRL teacher (a tiny phase-1 checkpoint succeeds rarely: bound the time spent trying).
    irl_attempts_factor: float = 2.0
    #: The IRL teacher's decoding for collection: 0 is greedy; above 0 it samples at this temperature (phase 1
    #: trains at its own ``temperature``), seeded by ``teacher_seed``, and only the correct samples are kept
    #: (rejection sampling). A greedy tiny teacher gives one answer class for most questions of a task, which the
    #: answer balance then drops.
    irl_temperature: float = 0.0
    #: A task with fewer than one kept trace (correct, and left by the yes/no balance) in every this many attempts
    #: (once it has had that many) is given up, and its share of the target goes to the tasks the teacher does solve
    #: (0: every task keeps its equal share). A phase-1 teacher that answers RoboSpatial vacant with the object's own
    #: point never succeeds there; one that answers "yes" to every yes/no question is right half the time, and the
    #: balance keeps almost none of it.
    give_up_after_attempts: int = 32
    #: A task that has spent its attempt budget short of its share keeps what it has, and the rest of its share
    #: goes to the tasks still under their budgets (a budget is the attempts factor times the task's share, so it
    #: grows with the share). False: each task's share is a fixed cap. A phase-1 teacher that answers "yes" to
    #: every yes/no question leaves most of those tasks' shares unfilled, and RefSpatial location, which it solves
    #: ~40% of the time, takes them.
    reassign_unfilled_shares: bool = True
    teacher_seed: int = 0
    slip_rate: float = 0.1  # scripted teacher: traces that make, then fix, a calling mistake
    tool_images: bool = True  # teaching-set conversations keep the images tools returned

    def __post_init__(self) -> None:
        if not isinstance(self.irl_temperature, (int, float)) or self.irl_temperature < 0:
            raise ValueError(f"irl_temperature must be >= 0 (0: greedy), got {self.irl_temperature!r}")
        if not isinstance(self.give_up_after_attempts, int) or self.give_up_after_attempts < 0:
            raise ValueError(f"give_up_after_attempts must be an integer >= 0, got {self.give_up_after_attempts!r}")
        for name in ("max_attempts_factor", "irl_attempts_factor"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


@dataclass
class RewardsConfig:
    """Reward choices: the pointing metric, the optional format score and its weight (lambda)."""

    point_metric: Literal["nndc", "binary", "nsdh", "nac"] = "nndc"
    point_clip: bool = True
    #: False: the raw geometric quantity (e.g. minus the distance in pixels) instead of the [0, 1] reward.
    point_normalise: bool = True
    format_weight: float = 0.0
    require_tool_call: bool = False
    #: RL only (an extension, not in the paper): minus this times the share of a rollout's tool calls that
    #: failed (bad arguments, unknown tools, malformed calls), a signal a tiny policy's own skill decides.
    tool_error_penalty: float = 0.0
    #: RL only (an extension, not in the paper): plus this times the share of a rollout's tool calls that ran. With
    #: the task reward alone, a call that ran scores no better than a direct answer until the policy can read its
    #: output, so a teacher that cannot yet read points has no reason to keep calling (phase 1 on the tiny base).
    tool_success_bonus: float = 0.0
    #: What a rollout's final answer needs for the bonus: ``run`` nothing (the calls ran); ``answer`` to be in the
    #: task's form (a yes/no, a choice, a point), since with any answer phase 1 on a base that answers a question
    #: about two objects with one object's point kept doing so; ``correct`` to be right (the bonus scaled by the
    #: answer's accuracy), since with ``run`` a wrong answer after a call earns as much as the bonus, and phase 1
    #: carried the yes/no tasks' "yes"/"no" over to the point tasks, where it scores 0 like a wrong point.
    tool_success_bonus_needs: Literal["run", "answer", "correct"] = "run"


@dataclass
class ToolsConfig:
    """Where the Toolshed tool profile lives and how rollouts reach it."""

    config: str = "configs/tools/default.yaml"
    address: str = ""  # empty: start a local Ray cluster
    #: A workflow run holds one Ray cluster whose Toolsheds its jobs share (spacetools.toolshed.host), instead of
    #: each job starting Ray and every tool actor (~11 s a job on 2 cores). Ignored when ``address`` is set.
    #: It changes no result, so editing it reruns nothing.
    share_across_jobs: bool = field(default=True, metadata={"rerun": False})
    namespace: str = "spacetools"
    call_timeout_s: float = 60.0
    #: System prompt style (spacetools.agent.prompts.PROMPT_STYLES): "full" = the paper's instructions with JSON
    #: schemas; "compact" = one signature + description line per method; "brief" = short instructions and bare
    #: signatures, for tiny CPU policies whose context and compute cannot afford ~1.8k prompt tokens; "names" = short
    #: instructions and the method names (a from-scratch policy learns the arguments from its teaching traces).
    prompt_style: Literal["full", "compact", "brief", "names"] = "brief"
    #: Overrides of the learned tool models' training knobs (spacetools.tools.training.settings): ``depth`` for the
    #: depth model, ``pointer`` for both pointers, e.g. ``{pointer: {steps: 20}}``. Empty: the trainers' own
    #: defaults, which are the embedded default's sizes. Checked when the profile loads. The tool rules rerun on an
    #: edit (their own params); the rules downstream follow the retrained models' files, not this section.
    training: dict[str, dict[str, Any]] = field(default_factory=dict, metadata={"rerun": False})
    #: Freshly generated scenes on which ``tools accuracy`` measures the classical backends (segmentation, 3D boxes,
    #: grasps); 0 skips them. Only that rule reads it.
    accuracy_scenes: int = field(default=20, metadata={"rerun": False})

    def __post_init__(self) -> None:
        from spacetools.tools.training.settings import TRAINING_CONFIGS

        if self.accuracy_scenes < 0:
            raise ValueError(f"tools.accuracy_scenes must be >= 0, got {self.accuracy_scenes}")

        for key, overrides in self.training.items():
            if key not in TRAINING_CONFIGS:
                raise ValueError(f"tools.training.{key}: unknown key (expected one of: {', '.join(TRAINING_CONFIGS)})")
            build_dataclass(TRAINING_CONFIGS[key], overrides, f"tools.training.{key}")


@dataclass
class EvalConfig:
    """Evaluation: which splits, how many samples per task, decoding and turn limits."""

    splits: list[str] = field(default_factory=lambda: ["test"])
    max_samples_per_task: int = 0  # 0: all
    temperature: float = 0.0
    max_turns: int = 8
    max_new_tokens: int = 256
    batch_size: int = 16
    benchmarks_dir: str = ""  # where real benchmarks live on disk (empty: synthetic only)
    #: API models to evaluate when their key is set: table row name -> "anthropic:<model>" / "openai:<model>".
    api_models: dict[str, str] = field(default_factory=dict)
    #: Cores an evaluation job reserves (and its torch threads). Evaluation is generation-bound: on 2 cores a
    #: 1-thread evaluation alone took 86 s where a 2-thread one took 85 s, and two 1-thread ones at once did the work
    #: of two 2-thread ones in turn in 109 s against 169 s, with identical greedy outputs. It changes no result.
    job_threads: int = field(default=1, metadata={"rerun": False})

    def __post_init__(self) -> None:
        if self.job_threads < 1:
            raise ValueError(f"job_threads must be >= 1, got {self.job_threads}")


@dataclass
class RobotConfig:
    """The simulated robot study (``spacetools robot``): tasks, seeds, policies and the episode loop."""

    #: Seeds per task (each seed re-draws camera, jitter and distractors); 20 tasks per seed.
    seeds: int = 3
    #: Task categories to run (pick, relational_pick, pick_and_place); empty: all 20 tasks.
    categories: list[str] = field(default_factory=list)
    #: Task ids to run (spacetools.robot_study.tasks.TASKS); empty: every task of ``categories``.
    tasks: list[str] = field(default_factory=list)
    #: Policies: "scripted_teacher", "hf:<checkpoint dir>", "openai:<model>", "anthropic:<model>".
    policies: list[str] = field(default_factory=lambda: ["scripted_teacher"])
    image_size: int = 128
    max_turns: int = 12
    max_new_tokens: int = 512
    #: Episodes rolled out together (1 keeps the time to first movement free of queueing).
    concurrency: int = 1

    def __post_init__(self) -> None:
        for name in ("seeds", "image_size", "max_turns", "max_new_tokens", "concurrency"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@dataclass
class Profile:
    """One profile of the whole pipeline; ``configs/*.yaml`` files are instances of this schema."""

    profile: str
    seed: int = 0
    results_dir: str = "results"
    #: Cores each workflow job reserves (Snakemake's ``threads``, which also sets the job's OMP/BLAS and so torch
    #: threads): 2 on a 2-core machine runs one job at a time; the smoke profile's jobs are mostly single-threaded
    #: start-up, so at 1 two of them run at once.
    job_threads: int = 2
    #: A workflow run keeps one warm process that has imported torch and transformers, and every ``spacetools`` job
    #: forks from it (spacetools.launcher) instead of spending ~6 s on imports. It changes no result.
    warm_launcher: bool = True
    data: dict[str, Any] = field(default_factory=dict)  # spacetools.benchmarks.config.DataConfig
    policy: dict[str, Any] = field(default_factory=dict)  # spacetools.policy.PolicyConfig
    base_model: dict[str, Any] = field(default_factory=dict)  # spacetools.policy.base_config.BaseModelConfig
    tools: ToolsConfig = field(default_factory=ToolsConfig)
    rewards: RewardsConfig = field(default_factory=RewardsConfig)
    phase1_irl: TrainPhaseConfig | None = None
    traces: TracesConfig = field(default_factory=TracesConfig)
    sft: TrainPhaseConfig | None = None
    stage2_irl: TrainPhaseConfig | None = None
    #: The small phase-1-style Tool-IRL studies (reward design, Table 13; data composition, Table 14).
    ablation_irl: TrainPhaseConfig | None = None
    eval: EvalConfig = field(default_factory=EvalConfig)
    variants: list[str] = field(default_factory=list)
    robot: RobotConfig = field(default_factory=RobotConfig)

    def __post_init__(self) -> None:
        if self.job_threads < 1:
            raise ValueError(f"job_threads must be >= 1, got {self.job_threads}")


def _validate_owned_sections(profile: Profile) -> None:
    """Sections whose schema lives in their subpackage are checked by that subpackage's dataclass."""
    from .benchmarks.config import DataConfig
    from .policy.configuration_policy import PolicyConfig
    from .policy.base_config import BaseModelConfig

    for section, schema in (("data", DataConfig), ("policy", PolicyConfig), ("base_model", BaseModelConfig)):
        try:
            schema.from_dict(getattr(profile, section))
        except (TypeError, ValueError) as error:
            message = str(error)
            raise ConfigError(message if message.startswith(section) else f"{section}: {message}") from None


def validate_profile(mapping: Any, source: str = "<config>") -> Profile:
    """Validate an already-parsed profile mapping (e.g. snakemake's ``config``); raise ConfigError."""
    try:
        profile = build_dataclass(Profile, mapping)
        _validate_owned_sections(profile)
        return profile
    except ConfigError as error:
        raise ConfigError(f"{source}: {error}") from None


def load_profile(path: str | Path) -> Profile:
    """Read and validate a profile YAML file; errors name the file and the dotted key."""
    path = Path(path)
    try:
        mapping = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML: {error}") from None
    return validate_profile(mapping, str(path))


def profile_schema() -> str:
    """The profile's JSON Schema as text."""
    return json.dumps(json_schema(Profile), indent=2)


__all__ = [
    "ConfigError", "Profile", "TrainPhaseConfig", "TracesConfig", "RewardsConfig", "ToolsConfig",
    "EvalConfig", "RobotConfig", "build_dataclass", "json_schema", "load_profile", "validate_profile",
    "profile_schema",
]


def sections_json(profile: Profile, *names: str) -> str:
    """Profile sections ``names`` as one sorted JSON string: a workflow rule's ``params``, so that editing one of
    them reruns the rule (Snakemake compares params with the last run's).

    >>> profile = validate_profile({"profile": "x", "eval": {"batch_size": 4}})
    >>> sections_json(profile, "eval", "seed") == sections_json(profile, "eval", "seed")
    True
    >>> '"batch_size": 4' in sections_json(profile, "eval")
    True
    """
    import json

    return json.dumps({name: section_values(getattr(profile, name)) for name in names}, sort_keys=True, default=str)


def section_values(section: Any) -> Any:
    """A profile section as plain values: a dataclass section as a dict, a dict section as is (``None``: ``{}``).

    >>> section_values(RewardsConfig())["point_metric"], section_values(None), section_values(3)
    ('nndc', {}, 3)
    >>> "share_across_jobs" in section_values(ToolsConfig())  # changes no result: no rerun when edited
    False
    """
    import dataclasses

    if dataclasses.is_dataclass(section):
        values = dataclasses.asdict(section)
        for item in dataclasses.fields(section):  # run-environment settings that change no result
            if not item.metadata.get("rerun", True):
                values.pop(item.name, None)
        return values
    return {} if section is None else section
