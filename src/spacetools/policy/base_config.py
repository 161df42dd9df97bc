"""The base-model stage's settings (a profile's ``base_model:`` section), importable without torch.

Profile validation (:func:`spacetools.config.load_profile`) checks this section; keeping it apart from
:mod:`spacetools.policy.pretrain` keeps ``spacetools config check`` free of torch and transformers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ..validation import build_dataclass


@dataclass
class BaseModelConfig:
    """Knobs of the base-model stage (a profile's ``base_model:`` section).

    >>> BaseModelConfig.from_dict({"steps": 10}).steps
    10
    >>> BaseModelConfig.from_dict({"step": 10})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    spacetools.validation.ConfigError: base_model.step: unknown key (did you mean 'steps'? expected one of: ...
    """

    steps: int = 1500
    batch_size: int = 16
    learning_rate: float = 2e-3
    min_learning_rate_ratio: float = 0.1
    warmup_steps: int = 50
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    max_length: int = 384
    seed: int = 0
    log_every: int = 25
    checkpoint_every: int = 250
    probe_items: int = 64
    #: Stop early (and still save and probe) once training has run this many wall-clock seconds.
    time_budget_s: float | None = None
    #: Same, in CPU seconds of this process (all threads): a fair budget on a shared machine (15 min x 2 cores = 1800).
    cpu_budget_s: float | None = None
    num_threads: int | None = None
    tokenizer_corpus_items: int = 6000
    task_weights: dict[str, float] | None = field(default=None)
    #: Token budget per batch (items x longest item, padding included): batches of many short items or few long
    #: ones, so a step costs about the same whatever the mix. ``None``: ``batch_size`` items a batch.
    batch_tokens: int | None = None
    #: Curriculum: for the first ``curriculum_steps`` steps items are drawn with ``curriculum_task_weights``
    #: (e.g. mostly copying and comparing, the skills every later task builds on), then with ``task_weights``.
    curriculum_steps: int = 0
    curriculum_task_weights: dict[str, float] | None = field(default=None)
    #: Probe (free generation, ``probe_every_items`` items per group) every this many steps into ``probe_log.jsonl``
    #: (0: only at the end); its time is not counted in the training budget.
    probe_every: int = 0
    probe_every_items: int = 32
    #: Share of question-answer items that start a conversation in the real prompt layout: one of the profile's
    #: system prompts (the tools prompts of its phases, the tool-free modes), an image, then up to
    #: ``context_turns`` questions. 0: bare questions only.
    context_rate: float = 0.0
    context_turns: int = 3
    #: Layout items only in pools from this step on. Measured: from step 0 (rate 0.15) they took most steps (a batch
    #: holds 2-4 of them against ~30 bare items) and nothing was copied by step 1750, where the base without them
    #: copied numbers at 1.0; continued from a base that copies, 600 steps at rate 0.2 took in-prompt copies from
    #: 0.00 to 0.72.
    context_from_step: int = 0
    #: How the toy-tool items show their tools (``spacetools.policy.base_corpus.TOOL_PROMPTS``): ``names``, the
    #: layout of the default profile's later stages (brief instructions and tool names: a system turn of ~85
    #: tokens), or ``schema`` (the chat template's JSON schemas: ~190).
    tool_prompt: str = "names"
    #: Share of ``tool_example``'s made-up tool names whose parts (prefix, method) are drawn from the served tools'
    #: names (``point1.detect_one``: ``point``, ``detect_one``) instead of its own words: the base then knows the
    #: served names as words, as an instruct model does, and copies the one its examples show (it never copied a
    #: prefix it had not seen in the first slot of a tool name). As often, the argument key is the served pointers'
    #: (``obj_name``, :func:`spacetools.policy.base_corpus.served_argument_keys`) instead of one of its own eight.
    #: 0: its own words only.
    served_tool_words: float = 0.0
    #: Share of ``tool_example`` items asked under the profile's own prompts with in-prompt examples (phase 1's:
    #: the served pointer, its key, its two examples) instead of a made-up tool's: the corpus's questions (never a
    #: benchmark's), so the base has called the served pointer from its real prompt before phase 1. 0: made-up
    #: tools only.
    served_examples: float = 0.0
    #: Share of ``tool_example`` questions framed in longer, multi-line text (a sentence before, an instruction on
    #: the answer's form after: ``spacetools.policy.base_corpus._framed_question``), as benchmark questions come.
    #: 0: the corpus's short questions only.
    question_frames: float = 0.0
    #: Training forwards under autocast to this dtype, float32 weights (:mod:`spacetools.policy.precision`):
    #: "bfloat16" runs a base-corpus step ~1.2x on a CPU with AVX512-BF16, so the CPU budget buys more steps; "none";
    #: "auto" (bfloat16 where the device has it natively).
    autocast: str = "none"
    #: How the comparison items reason before answering (``spacetools.policy.base_corpus.COMPARE_SCRATCHPADS``):
    #: ``sign`` (``0.094 < 0.285``: the sign decided in one token) or ``aligned`` (both numbers zero-padded to one
    #: width, compared column by column up to the first differing digit) or ``planned`` (``aligned``, and a
    #: ``tool_example`` relation names its axis, sign and answer form in the turn that calls the tool, next to the
    #: question) or ``axes`` (``aligned``; a ``tool_example`` relation plans in its calling turn, then compares both
    #: axes after the responses, copies its plan and picks the asked axis's sign: no far-back choice).
    #: ``tool_example``'s relations compare the two points the same way.
    compare_scratchpad: str = "sign"

    def __post_init__(self) -> None:
        for key in ("steps", "batch_size", "max_length", "log_every", "checkpoint_every", "tokenizer_corpus_items"):
            value = getattr(self, key)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"base_model config key {key!r} must be a positive integer, got {value!r}")
        for key in ("warmup_steps", "probe_items", "curriculum_steps", "probe_every", "probe_every_items",
                    "context_from_step"):
            if not isinstance(getattr(self, key), int) or getattr(self, key) < 0:
                raise ValueError(f"base_model config key {key!r} must be a non-negative integer")
        if self.batch_tokens is not None and (not isinstance(self.batch_tokens, int) or self.batch_tokens <= 0):
            raise ValueError(f"base_model config key 'batch_tokens' must be a positive integer, got {self.batch_tokens!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"base_model config key 'learning_rate' must be > 0, got {self.learning_rate!r}")
        if not 0 <= self.min_learning_rate_ratio <= 1:
            raise ValueError("base_model config key 'min_learning_rate_ratio' must lie in [0, 1]")
        if not isinstance(self.context_rate, (int, float)) or not 0 <= self.context_rate <= 1:
            raise ValueError(f"base_model config key 'context_rate' must lie in [0, 1], got {self.context_rate!r}")
        if not isinstance(self.context_turns, int) or self.context_turns <= 0:
            raise ValueError(f"base_model config key 'context_turns' must be a positive integer, got {self.context_turns!r}")

        if not isinstance(self.served_tool_words, (int, float)) or not 0 <= self.served_tool_words <= 1:
            raise ValueError("base_model config key 'served_tool_words' must lie in [0, 1], "
                             f"got {self.served_tool_words!r}")
        from .precision import AUTOCAST_CHOICES

        if self.autocast not in AUTOCAST_CHOICES:
            raise ValueError(f"base_model config key 'autocast' must be one of {', '.join(AUTOCAST_CHOICES)}, "
                             f"got {self.autocast!r}")
        from .base_corpus import COMPARE_SCRATCHPADS

        for key in ("served_examples", "question_frames"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
                raise ValueError(f"base_model config key {key!r} must lie in [0, 1], got {value!r}")
        if self.compare_scratchpad not in COMPARE_SCRATCHPADS:
            raise ValueError("base_model config key 'compare_scratchpad' must be one of "
                             f"{', '.join(COMPARE_SCRATCHPADS)}, got {self.compare_scratchpad!r}")
        if self.tool_prompt not in ("names", "schema"):
            raise ValueError(f"base_model config key 'tool_prompt' must be 'names' or 'schema', got {self.tool_prompt!r}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> BaseModelConfig:
        return build_dataclass(cls, dict(values or {}), "base_model")
