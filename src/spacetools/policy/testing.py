"""The tiny random-init policy the test suites share (the same classes and code paths as the real policy).

>>> model, processor = tiny_policy(max_length=256)
>>> sum(p.numel() for p in model.parameters()) < 1_000_000, processor.tokenizer.model_max_length
(True, 256)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["TINY_POLICY", "save_tiny_policy", "tiny_policy"]

#: Sizes of the test policy: a 2-layer Qwen2.5-VL with a 1-block vision tower (~0.2 M parameters).
TINY_POLICY = {"hidden_size": 64, "num_layers": 2, "num_heads": 2, "num_kv_heads": 1, "intermediate_size": 128,
               "vision_hidden_size": 32, "vision_depth": 1, "vision_num_heads": 2, "vocab_size": 1024}


def tiny_policy(max_length: int = 1024, tokenizer_items: int = 800) -> tuple[Any, Any]:
    """``(model, processor)``: a random-init tiny policy with a tokenizer trained on the built-in corpus."""
    from spacetools.policy.configuration_policy import PolicyConfig
    from spacetools.policy.modeling_policy import build_policy
    from spacetools.policy.tokenization_policy import builtin_tokenizer_corpus, train_tokenizer

    config = PolicyConfig(**TINY_POLICY, max_length=max_length)
    tokenizer = train_tokenizer(builtin_tokenizer_corpus(tokenizer_items), vocab_size=TINY_POLICY["vocab_size"],
                                model_max_length=max_length)
    return build_policy(config, tokenizer=tokenizer)


def save_tiny_policy(directory: str | os.PathLike, max_length: int = 1024) -> Path:
    """Write a tiny policy to ``directory`` as an ordinary HF checkpoint; returns the directory."""
    from spacetools.policy.modeling_policy import save_policy

    return save_policy(*tiny_policy(max_length), directory)
