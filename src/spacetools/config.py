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

    def __post_init__(self) -> None:
        for name in ("samples", "batch_size", "epochs", "num_rollouts", "max_turns"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.warmup_ratio < 1.0:
            raise ValueError(f"warmup_ratio must be in [0, 1), got {self.warmup_ratio}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")


@dataclass
class TracesConfig:
    """Teaching-set collection: the IRL teacher's and the universal teacher's traces and their mix."""

    irl_teacher_samples: int = 2000
    universal_teacher_samples: int = 6000
    mix_ratio: list[int] = field(default_factory=lambda: [1, 3])  # IRL teacher : universal teacher
    reward_threshold: float = 1.0
    universal_teacher: Literal["scripted", "anthropic", "openai"] = "scripted"
    api_model: str = ""
    workers: int = 8


@dataclass
class RewardsConfig:
    """Reward choices: the pointing metric, the optional format score and its weight (lambda)."""

    point_metric: Literal["nndc", "binary", "nsdh", "nac"] = "nndc"
    point_clip: bool = True
    format_weight: float = 0.0
    require_tool_call: bool = False


@dataclass
class ToolsConfig:
    """Where the Toolshed tool profile lives and how rollouts reach it."""

    config: str = "configs/tools/default.yaml"
    address: str = ""  # empty: start a local Ray cluster
    namespace: str = "spacetools"
    call_timeout_s: float = 60.0
    #: System prompt style (spacetools.agent.prompts.PROMPT_STYLES): "full" = the paper's instructions with JSON
    #: schemas; "compact" = one signature + description line per method; "brief" = short instructions and bare
    #: signatures, for tiny CPU policies whose context and compute cannot afford ~1.8k prompt tokens.
    prompt_style: Literal["full", "compact", "brief"] = "brief"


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


@dataclass
class Profile:
    """One profile of the whole pipeline; ``configs/*.yaml`` files are instances of this schema."""

    profile: str
    seed: int = 0
    results_dir: str = "results"
    data: dict[str, Any] = field(default_factory=dict)  # spacetools.benchmarks.config.DataConfig
    policy: dict[str, Any] = field(default_factory=dict)  # spacetools.policy.PolicyConfig
    base_model: dict[str, Any] = field(default_factory=dict)  # spacetools.policy.pretrain.BaseModelConfig
    tools: ToolsConfig = field(default_factory=ToolsConfig)
    rewards: RewardsConfig = field(default_factory=RewardsConfig)
    phase1_irl: TrainPhaseConfig | None = None
    traces: TracesConfig = field(default_factory=TracesConfig)
    sft: TrainPhaseConfig | None = None
    stage2_irl: TrainPhaseConfig | None = None
    eval: EvalConfig = field(default_factory=EvalConfig)
    variants: list[str] = field(default_factory=list)


def _validate_owned_sections(profile: Profile) -> None:
    """Sections whose schema lives in their subpackage are checked by that subpackage's dataclass."""
    from .benchmarks.config import DataConfig
    from .policy.configuration_policy import PolicyConfig
    from .policy.pretrain import BaseModelConfig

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
    "EvalConfig", "build_dataclass", "json_schema", "load_profile", "validate_profile",
    "profile_schema",
]
