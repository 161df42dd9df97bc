"""Policy configuration: model sizes for a random-init tiny Qwen2.5-VL, or a pretrained checkpoint.

One dataclass holds the few knobs a profile picks (nanochat-style); everything else (head dim,
M-RoPE sections, special-token ids, vision window) is derived when the model is built. Validation
happens at construction so a typo in a YAML profile fails before any work starts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any
from ..validation import build_dataclass


@dataclass
class PolicyConfig:
    """Sizes of the embedded policy, or ``pretrained`` (a local directory or a hub id) for a real model.

    >>> PolicyConfig().head_dim
    32
    >>> PolicyConfig.from_dict({"hidden_size": 128, "num_heads": 4}).hidden_size
    128
    >>> PolicyConfig.from_dict({"hiden_size": 128})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    spacetools.validation.ConfigError: policy.hiden_size: unknown key (did you mean 'hidden_size'? expected one of: ...
    """

    #: Local checkpoint directory or hub id (e.g. ``Qwen/Qwen2.5-VL-3B-Instruct``); when set, the sizes are unused.
    pretrained: str | None = None
    hidden_size: int = 192
    num_layers: int = 8
    num_heads: int = 6
    num_kv_heads: int = 2
    intermediate_size: int = 512
    vision_hidden_size: int = 64
    vision_depth: int = 2
    vision_num_heads: int = 4
    vision_patch_size: int = 14
    #: Side of the images the policy is fed (px); sets the processor's pixel budget.
    image_size: int = 112
    #: Target size of the BPE vocabulary (the model's embedding is padded to a multiple of 64).
    vocab_size: int = 2560
    #: Longest sequence (tokens) the tokenizer and model are configured for.
    max_length: int = 1024
    rope_theta: float = 1_000_000.0
    #: Std of the normal init of every weight (HF's default 0.02). Tiny widths need more: at 0.02 the attention
    #: logits start near zero and copying from the context takes thousands of steps to appear.
    initializer_range: float = 0.02
    tie_word_embeddings: bool = True
    #: Init only: a word's spaced token (``Ġred``, as in a question) starts as its bare token (``red``, as the
    #: first word after ``<answer>`` or a JSON quote) plus one shared "leading space" vector, so copying a word
    #: out of a sentence into an answer or an argument is one linear map for every word (the cosine of the
    #: two starts at ``spaced_word_similarity``), not a pair to learn per word. 0 turns it off.
    spaced_word_similarity: float = 0.0
    #: Init only ("mimetic" attention, after Trockman & Kolter 2023, with a copying sign): each text layer's key
    #: projection is mixed with its query projection and its output projection with the value projection's
    #: transpose, in this share, so that at step 0 tokens attend to similar tokens and a head passes on what it
    #: attends to (W_O W_V ~ a projection): the copy circuit is there before training finds it. 0 turns it off.
    mimetic_attention: float = 0.0
    #: Init only: the strength (rotary query/key bias) of one layer-0 head set to attend to the previous token, the
    #: first half of an induction (in-order copy) circuit; :func:`previous_token_head_init`. 0 turns it off.
    previous_token_head: float = 0.0
    #: How many layer-0 heads get that init, head ``i`` attending ``i + 1`` tokens back: with two, a later head can
    #: match the two tokens before it, not one (a span's ``' '`` before each number, or a common piece, recurs;
    #: the pair before it seldom does).
    previous_token_heads: int = 1
    #: Init only: the digit tokens ``0``-``9`` share one embedding direction, along which each sits by its value
    #: (this share of its norm), so that which of two digits is larger is one linear read-out, not a 10 x 10
    #: table to learn; :func:`ordered_digit_init`. 0 turns it off.
    ordered_digits: float = 0.0
    seed: int = 0
    dtype: str = "float32"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        positive = [
            "hidden_size", "num_layers", "num_heads", "num_kv_heads", "intermediate_size",
            "vision_hidden_size", "vision_depth", "vision_num_heads", "vision_patch_size",
            "image_size", "vocab_size", "max_length",
        ]
        for key in positive:
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"policy config key {key!r} must be a positive integer, got {value!r}")
        if self.hidden_size % self.num_heads:
            raise ValueError(
                f"policy config key 'hidden_size' ({self.hidden_size}) must be divisible by "
                f"'num_heads' ({self.num_heads})"
            )
        if self.num_heads % self.num_kv_heads:
            raise ValueError(
                f"policy config key 'num_kv_heads' ({self.num_kv_heads}) must divide 'num_heads' ({self.num_heads})"
            )
        if self.head_dim % 2 or self.head_dim < 8:
            raise ValueError(f"policy config key 'hidden_size'/'num_heads' gives head_dim {self.head_dim}; need an even value >= 8")
        if self.vision_hidden_size % self.vision_num_heads:
            raise ValueError(
                f"policy config key 'vision_hidden_size' ({self.vision_hidden_size}) must be divisible by "
                f"'vision_num_heads' ({self.vision_num_heads})"
            )
        if (self.vision_hidden_size // self.vision_num_heads) % 4:
            raise ValueError("policy config key 'vision_num_heads' must leave a vision head dim divisible by 4")
        merged_patch = self.vision_patch_size * 2
        if self.image_size < merged_patch:
            raise ValueError(f"policy config key 'image_size' ({self.image_size}) must be >= {merged_patch} px")
        if self.vocab_size < 512:
            raise ValueError(f"policy config key 'vocab_size' must be >= 512 (256 bytes + specials + merges), got {self.vocab_size}")
        if not isinstance(self.initializer_range, (int, float)) or not 0 < self.initializer_range < 1:
            raise ValueError(f"policy config key 'initializer_range' must lie in (0, 1), got {self.initializer_range!r}")
        if not isinstance(self.spaced_word_similarity, (int, float)) or not 0 <= self.spaced_word_similarity < 1:
            raise ValueError("policy config key 'spaced_word_similarity' must lie in [0, 1), got "
                             f"{self.spaced_word_similarity!r}")
        if not isinstance(self.mimetic_attention, (int, float)) or not 0 <= self.mimetic_attention <= 1:
            raise ValueError(f"policy config key 'mimetic_attention' must lie in [0, 1], got {self.mimetic_attention!r}")
        if not isinstance(self.ordered_digits, (int, float)) or not 0 <= self.ordered_digits < 1:
            raise ValueError(f"policy config key 'ordered_digits' must lie in [0, 1), got {self.ordered_digits!r}")
        if not isinstance(self.previous_token_heads, int) or not 1 <= self.previous_token_heads <= self.num_heads:
            raise ValueError("policy config key 'previous_token_heads' must be an integer from 1 to num_heads, got "
                             f"{self.previous_token_heads!r}")
        if not isinstance(self.previous_token_head, (int, float)) or self.previous_token_head < 0:
            raise ValueError("policy config key 'previous_token_head' must be a number >= 0, got "
                             f"{self.previous_token_head!r}")
        if self.dtype not in ("float32", "bfloat16", "float16"):
            raise ValueError(f"policy config key 'dtype' must be float32, bfloat16 or float16, got {self.dtype!r}")
        if self.pretrained is not None and not isinstance(self.pretrained, str):
            raise ValueError(f"policy config key 'pretrained' must be a path or hub id string, got {self.pretrained!r}")

    @property
    def head_dim(self) -> int:
        return self.hidden_size // self.num_heads

    @property
    def mrope_section(self) -> list[int]:
        """Temporal/height/width split of the rotary half-dimension; sums to ``head_dim // 2``.

        Mirrors Qwen2.5-VL's [16, 24, 24] for head_dim 128 (a quarter to time, the rest split evenly).

        >>> PolicyConfig(hidden_size=128, num_heads=1, num_kv_heads=1).mrope_section
        [16, 24, 24]
        >>> sum(PolicyConfig().mrope_section) == PolicyConfig().head_dim // 2
        True
        """
        half = self.head_dim // 2
        temporal = half // 4
        height = (half - temporal) // 2
        return [temporal, height, half - temporal - height]

    @property
    def min_pixels(self) -> int:
        """Smallest pixel budget: a 2x2 grid of merged patches (56x56 for 14 px patches)."""
        return (self.vision_patch_size * 2 * 2) ** 2

    @property
    def max_pixels(self) -> int:
        """Largest pixel budget: ``image_size**2``, so 112 px -> 16 tokens and 128 px is resized down to 112."""
        return self.image_size * self.image_size

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> PolicyConfig:
        """Build from a profile's ``policy:`` mapping, naming any key that is not a field."""
        return build_dataclass(cls, dict(values or {}), "policy")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
