"""Prefill a batch's common prompt prefix once: the system prompt every conversation of a batch starts with.

Every rollout of a phase, and every question of an evaluation, starts with the same system prompt (561 tokens
of tool list and worked examples in phase 1, most of a first turn's prompt). A left-padded batch prefills it once
per row, every turn. Here the batch is laid out as ``[shared prefix][padding][each row's own tokens]``: the prefix
is run once at batch size 1, its keys and values are copied into every row of the KV cache, and ``generate``
continues from that cache, computing only the rows' own tokens. The attention mask hides the padding in the
middle, and the positions come from the mask (``cumsum``, and Qwen2.5-VL's M-RoPE index over the unmasked
tokens), so every real token keeps the position it has in a left-padded batch: the same logits, up to float
rounding.

The prefix stops before the first image token, so pixels are encoded with the rows' own tokens as before, and
leaves each row at least one token of its own. Measured on the default base, 32 first turns of a run's rollouts
at 2 threads, every row forced to the full length (``python benchmarks/bench_generation.py --compare prefix --model
results/base_model --trajectories results/teacher_irl/rollouts/trajectories.jsonl --new-tokens 64 --repeats 3``):
phase 1's prompt (570 of its 640 tokens a row shared) 6.7 s -> 3.4 s (1.94x) at 64 new tokens and 1.60x at 128;
stage 2's (``results/traces/universal``: 174 of 258 shared) 1.42x and 1.41x; the greedy tokens identical.
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["MIN_SHARED_TOKENS", "prefix_cache", "shared_prefix_layout", "shared_prefix_length"]

#: Below this many common tokens the extra forward is not worth it.
MIN_SHARED_TOKENS = 32


def _rows(inputs: dict) -> list[torch.Tensor]:
    mask = inputs["attention_mask"].bool()
    return [row[keep] for row, keep in zip(inputs["input_ids"], mask)]


def shared_prefix_length(inputs: dict) -> int:
    """How many leading real tokens every row of a (padded) batch has in common, before its first image token,
    leaving each row one token of its own.

    >>> ids = torch.tensor([[0, 7, 8, 9, 3], [7, 8, 9, 4, 5]])
    >>> shared_prefix_length({"input_ids": ids, "attention_mask": (ids > 0).long()})
    3
    >>> types = torch.tensor([[0, 0, 0, 1, 0], [0, 0, 1, 0, 0]])  # an image token at the third real token of row 2
    >>> shared_prefix_length({"input_ids": ids, "attention_mask": (ids > 0).long(), "mm_token_type_ids": types})
    2
    """
    rows = _rows(inputs)
    limit = min(len(row) for row in rows) - 1
    types = inputs.get("mm_token_type_ids")
    if types is not None:
        for kinds, keep in zip(types, inputs["attention_mask"].bool()):
            vision = kinds[keep].nonzero()
            if len(vision):
                limit = min(limit, int(vision[0]))
    if limit <= 0:
        return 0
    heads = torch.stack([row[:limit] for row in rows])
    same = (heads == heads[:1]).all(0)
    return int(same.long().cumprod(0).sum())


def shared_prefix_layout(inputs: dict, length: int, pad_id: int = 0) -> dict:
    """``inputs`` laid out as ``[its first length tokens][padding][each row's other tokens]``.

    Token-aligned tensors (``input_ids``, ``attention_mask``, ``mm_token_type_ids``) are rebuilt; pixels and grids
    stay as they are (the rows and their images keep their order).

    >>> ids = torch.tensor([[0, 7, 8, 9], [7, 8, 4, 5]])
    >>> out = shared_prefix_layout({"input_ids": ids, "attention_mask": (ids > 0).long()}, 2)
    >>> out["input_ids"].tolist(), out["attention_mask"].tolist()
    ([[7, 8, 0, 9], [7, 8, 4, 5]], [[1, 1, 0, 1], [1, 1, 1, 1]])
    """
    mask = inputs["attention_mask"].bool()
    rows = _rows(inputs)
    own = max(len(row) for row in rows) - length
    width = length + own
    aligned = {name: inputs[name] for name in ("input_ids", "attention_mask", "mm_token_type_ids", "token_type_ids")
               if isinstance(inputs.get(name), torch.Tensor) and inputs[name].shape == mask.shape}
    out = dict(inputs)
    for name, value in aligned.items():
        fill = pad_id if name == "input_ids" else 0
        laid = torch.full((len(rows), width), fill, dtype=value.dtype, device=value.device)
        for r, keep in enumerate(mask):
            real = value[r][keep]
            laid[r, :length] = real[:length]
            rest = real[length:]
            laid[r, width - len(rest):] = rest
        out[name] = laid
    return out


@torch.no_grad()
def prefix_cache(model: Any, prefix_ids: torch.Tensor, batch_size: int, static_length: int | None = None) -> Any:
    """A KV cache holding ``prefix_ids`` (``(1, length)``, text) for each of ``batch_size`` rows, from one forward.

    ``static_length``: a pre-allocated (static) cache of that many positions, else a dynamic one.
    """
    from transformers import DynamicCache, StaticCache

    output = model(input_ids=prefix_ids, use_cache=True, logits_to_keep=1)  # no (length, vocab) logits: only the cache
    computed = getattr(output, "cache", None) or output.past_key_values
    cache = (StaticCache(config=model.config, max_cache_len=static_length) if static_length
             else DynamicCache(config=model.config))
    for index, layer in enumerate(computed.layers):
        cache.update(layer.keys.expand(batch_size, -1, -1, -1).contiguous(),
                     layer.values.expand(batch_size, -1, -1, -1).contiguous(), index)
    return cache
