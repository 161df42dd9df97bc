"""Cross-turn KV reuse: a conversation's next turn continues from the keys and values of its last one.

The rollout loop asks for one turn at a time, and each turn's prompt is the last prompt, the reply, the tool
outputs and their images. Prefilling it whole re-computes everything the model already saw, and on the tiny
policy that prefill is most of a later turn (a 64-conversation batch of third turns, ~1000 tokens a row: 19 s of
prefill against 1.7 s for 32 decoding steps, 2 threads). A :class:`TurnCache` keeps, after each call, every row's
token ids with their keys and values; the next call finds, for each row, the stored row sharing its longest
token prefix (its own last turn, or any row with the same system prompt), and prefills only the rest.

Layout: ``[padding][row's reused tokens][padding][row's new tokens]``, the reused block right-aligned in the
first ``C`` columns (``C``: the longest reuse) and the new tokens right-aligned after it. The attention mask hides
both paddings and the positions come from it (``cumsum``, and Qwen2.5-VL's M-RoPE index over the unmasked
tokens with every image's grid), so every token keeps the position it has unpadded: the same logits as a full
prefill, up to float rounding. Only the new images are encoded (``mm_encoder_outputs``); a reuse never ends
inside an image. Stored rows are dropped when the model's weights change (an optimiser step), when a later
turn of the same conversation supersedes them, and oldest first beyond ``max_bytes``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

__all__ = ["TurnCache", "image_pixels", "image_starts"]


def image_pixels(pixels: torch.Tensor, grids: torch.Tensor) -> list[torch.Tensor]:
    """Each image's rows of a batch's ``pixel_values`` (the processor concatenates them in order; views)."""
    return list(torch.split(pixels, grids.prod(-1).tolist()))


def image_starts(types: torch.Tensor) -> list[int]:
    """Where each image begins in a row's ``mm_token_type_ids`` (its real tokens).

    >>> image_starts(torch.tensor([0, 1, 1, 0, 0, 1, 0]))
    [1, 5]
    """
    return ((types != 0) & torch.cat([types.new_ones(1), types[:-1] == 0])).nonzero().flatten().tolist()


@dataclass
class _Row:
    """One stored row: its token ids and each layer's keys and values ``(heads, length, head_dim)``."""

    ids: torch.Tensor
    keys: list[torch.Tensor]
    values: list[torch.Tensor]
    prompt_length: int  # the prompt it was generated from; the rest are its generated tokens
    images: list[tuple[int, bytes]] = field(default_factory=list)  # (first token, pixel digest) of each image
    last_used: int = 0

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in self.keys + self.values)


@dataclass
class _Plan:
    """Which stored row each batch row continues from, and for how many tokens."""

    rows: list[torch.Tensor]  # each row's real token ids
    types: list[torch.Tensor]  # each row's mm_token_type_ids over its real tokens (zeros for text-only input)
    images: list[list[tuple[int, bytes]]]  # each row's images: (first token, pixel digest)
    sources: list[_Row | None]
    reused: list[int]  # all zero: no reuse (a full prefill), the rows are only stored afterwards
    superseded: list[_Row] = field(default_factory=list)  # stored rows whose whole prompt a row continues


@dataclass
class TurnCache:
    """The keys and values of the rows of recent ``generate`` calls, for the next turn of the same conversations.

    ``min_tokens``: a shorter reuse is not worth the extra layout. ``max_bytes``: the stored rows' budget.
    :attr:`stats` counts prompt tokens reused and computed over the calls.
    """

    max_bytes: int = 2 * 1024 ** 3
    min_tokens: int = 32
    rows: list[_Row] = field(default_factory=list)
    stats: dict = field(default_factory=lambda: {"calls": 0, "reused_calls": 0, "reused_tokens": 0,
                                                 "computed_tokens": 0})
    _fingerprint: tuple | None = None
    _clock: int = 0

    # ------------------------------------------------------------------ bookkeeping
    def clear(self) -> None:
        """Forget every stored row."""
        self.rows.clear()

    @property
    def nbytes(self) -> int:
        return sum(row.nbytes for row in self.rows)

    def _check_weights(self, model: Any) -> None:
        """Drop stored rows computed by other weights: in-place updates (optimiser steps, loads) bump the version."""
        fingerprint = (id(model), sum(p._version for p in model.parameters()))
        if fingerprint != self._fingerprint:
            self.clear()
            self._fingerprint = fingerprint

    # ------------------------------------------------------------------ planning
    @staticmethod
    def _outside_image(types: torch.Tensor, length: int) -> int:
        """``length`` moved back to the start of the image it would split (a reuse ends between images)."""
        while 0 < length < len(types) and types[length] != 0 and types[length - 1] != 0:
            length -= 1
        return length

    def _longest_prefix(self, ids: torch.Tensor, types: torch.Tensor,
                        images: list[tuple[int, bytes]]) -> tuple[_Row | None, int]:
        """The stored row sharing the longest prefix with ``ids`` (the same tokens and the same images: image
        tokens are alike whatever the pixels), leaving one token to compute and not ending inside an image."""
        best, best_length = None, 0
        limit = len(ids) - 1
        for row in self.rows:
            n = min(limit, len(row.ids))
            if n <= best_length:
                continue
            same = ids[:n] == row.ids[:n]
            length = n if bool(same.all()) else int(torch.argmin(same.int()))
            for (start, digest), (_, stored) in zip(images, row.images):
                if start >= length:
                    break
                if digest != stored:
                    length = start
                    break
            if length > best_length:
                best, best_length = row, length
        best_length = self._outside_image(types, best_length)
        return (best, best_length) if best_length >= self.min_tokens else (None, 0)

    @staticmethod
    def _row_images(inputs: dict, types: list[torch.Tensor]) -> list[list[tuple[int, bytes]]]:
        """Each row's images as (first token among its real tokens, digest of its pixels), in template order."""
        import hashlib

        pixels, grids = inputs.get("pixel_values"), inputs.get("image_grid_thw")
        starts = [image_starts(kinds) for kinds in types]
        count = sum(len(row) for row in starts)
        if not count:
            return [[] for _ in types]
        if pixels is None or grids is None or len(grids) != count:
            raise ValueError(f"the batch's tokens hold {count} images but it has "
                             f"{0 if grids is None else len(grids)} image grids")
        blocks = image_pixels(pixels, grids)
        images, index = [], 0
        for row in starts:
            described = []
            for start in row:
                block = blocks[index].detach().cpu().contiguous()
                described.append((start, hashlib.blake2b(block.numpy().tobytes(), digest_size=16).digest()))
                index += 1
            images.append(described)
        return images

    def plan(self, model: Any, inputs: dict, shared_prefix: int = 0) -> _Plan:
        """How each row of the left-padded batch ``inputs`` reuses stored rows (``reused`` all zero when a full
        prefill, with ``shared_prefix`` tokens computed once as
        :func:`spacetools.policy.generation.generate_tokens` does without a turn cache, costs less).

        The laid-out batch is as wide as the longest reuse plus the most new tokens of a row, so one row that
        reuses much and another that has much new would both pay for the other: the reuse is capped at the length
        that makes the prefill cheapest (attention-dominated: queries x keys, the tiny policy's prompts being longer
        than it is wide).
        """
        self._check_weights(model)
        mask = inputs["attention_mask"].bool()
        kinds = inputs.get("mm_token_type_ids")
        rows = [ids[keep] for ids, keep in zip(inputs["input_ids"], mask)]
        types = ([kind[keep] for kind, keep in zip(kinds, mask)] if kinds is not None
                 else [torch.zeros_like(r) for r in rows])
        images = self._row_images(inputs, types)
        plan = _Plan(rows=rows, types=types, images=images, sources=[None] * len(rows), reused=[0] * len(rows))
        if not self.rows:
            return plan
        matches = [self._longest_prefix(r, t, i) for r, t, i in zip(rows, types, images)]
        plan.superseded = [row for row, length in matches if row is not None and length >= row.prompt_length]
        width = max(len(r) for r in rows)
        best_cost, best = (width - shared_prefix) * width, None
        for cap in sorted({length for _, length in matches if length}):
            reused = [self._outside_image(t, min(length, cap)) for t, (_, length) in zip(types, matches)]
            reused = [length if length >= self.min_tokens else 0 for length in reused]
            own = max(len(r) - c for r, c in zip(rows, reused))
            cost = own * (max(reused) + own)
            if cost < best_cost:
                best_cost, best = cost, reused
        if best is not None:
            plan.reused = best
            plan.sources = [row if length else None for (row, _), length in zip(matches, best)]
        return plan

    def layout(self, model: Any, inputs: dict, plan: _Plan, pad_id: int, cache_length: int | None) -> tuple[dict, Any]:
        """The laid-out inputs for ``generate`` and a KV cache holding every row's reused tokens.

        ``cache_length``: a pre-allocated (static) cache of that many positions beyond the laid-out width (the new
        tokens to generate), else a dynamic cache.
        """
        from transformers import DynamicCache, StaticCache

        count = len(plan.rows)
        cached = max(plan.reused)
        own = max(len(r) - c for r, c in zip(plan.rows, plan.reused))
        width = cached + own
        device = inputs["input_ids"].device
        input_ids = torch.full((count, width), pad_id, dtype=inputs["input_ids"].dtype, device=device)
        attention = torch.zeros((count, width), dtype=inputs["attention_mask"].dtype, device=device)
        types = torch.zeros((count, width), dtype=plan.types[0].dtype, device=device)
        for r, (ids, kinds, reuse) in enumerate(zip(plan.rows, plan.types, plan.reused)):
            rest = len(ids) - reuse
            input_ids[r, cached - reuse:cached], input_ids[r, width - rest:] = ids[:reuse], ids[reuse:]
            types[r, cached - reuse:cached], types[r, width - rest:] = kinds[:reuse], kinds[reuse:]
            attention[r, cached - reuse:cached] = 1
            attention[r, width - rest:] = 1
        laid = {name: value for name, value in inputs.items()
                if name not in ("input_ids", "attention_mask", "mm_token_type_ids", "pixel_values")}
        laid.update(input_ids=input_ids, attention_mask=attention)
        if "mm_token_type_ids" in inputs:
            laid["mm_token_type_ids"] = types
        pixels = inputs.get("pixel_values")
        if pixels is not None:
            new_pixels, new_grids = self._new_images(plan, pixels, inputs["image_grid_thw"])
            if new_pixels is not None:
                laid["mm_encoder_outputs"] = {"image": model.get_image_features(
                    pixel_values=new_pixels, image_grid_thw=new_grids, return_dict=True)}
        cache = (StaticCache(config=model.config, max_cache_len=width + cache_length) if cache_length is not None
                 else DynamicCache(config=model.config))
        template = next(row for row in plan.sources if row is not None)
        for layer in range(len(template.keys)):
            heads, _, key_dim = template.keys[layer].shape
            keys = torch.zeros((count, heads, cached, key_dim), dtype=template.keys[layer].dtype, device=device)
            values = torch.zeros((count, heads, cached, template.values[layer].shape[-1]),
                                 dtype=template.values[layer].dtype, device=device)
            for r, (source, reuse) in enumerate(zip(plan.sources, plan.reused)):
                if source is not None and reuse:
                    keys[r, :, cached - reuse:] = source.keys[layer][:, :reuse]
                    values[r, :, cached - reuse:] = source.values[layer][:, :reuse]
            cache.update(keys, values, layer)
        self._clock += 1
        for source in plan.sources:
            if source is not None:
                source.last_used = self._clock
        total = sum(len(r) for r in plan.rows)
        self.stats["reused_calls"] += 1
        self.stats["reused_tokens"] += sum(plan.reused)
        self.stats["computed_tokens"] += total - sum(plan.reused)
        return laid, cache

    @staticmethod
    def _new_images(plan: _Plan, pixels: torch.Tensor, grids: torch.Tensor):
        """The pixels and grids of the images in the rows' new tokens (those after each row's reuse)."""
        keep, index = [], 0
        for images, reuse in zip(plan.images, plan.reused):
            for start, _ in images:
                if start >= reuse:
                    keep.append(index)
                index += 1
        if not keep:
            return None, None
        blocks = image_pixels(pixels, grids)
        return torch.cat([blocks[i] for i in keep]), grids[keep]

    # ------------------------------------------------------------------ storing
    def store(self, model: Any, laid: dict, generated: torch.Tensor, cache: Any, stop_ids: set[int],
              plan: _Plan) -> None:
        """Keep every row of a finished call: its real prompt tokens and the generated tokens the cache holds.

        ``laid``: the inputs ``generate`` ran on (rows in ``plan``'s order); ``generated``: its new tokens
        ``(rows, steps)``; ``plan``: the reuse it ran with (a row that continued its source's whole prompt
        supersedes it).
        """
        self._check_weights(model)
        self.stats["calls"] += 1
        if not any(plan.reused):
            self.stats["computed_tokens"] += int(laid["attention_mask"].sum())
        mask = laid["attention_mask"].bool()
        width = mask.shape[1]
        steps = generated.shape[1]
        layers = cache.layers
        self._clock += 1
        for r in range(len(generated)):
            tokens = generated[r].tolist()
            end = next((k for k, t in enumerate(tokens) if t in stop_ids), None)
            kept = min(len(tokens) if end is None else end + 1, max(steps - 1, 0))  # the last token has no K/V yet
            columns = torch.cat([mask[r].nonzero().flatten(),
                                 torch.arange(width, width + kept, device=mask.device)])
            ids = torch.cat([laid["input_ids"][r][mask[r]], generated[r, :kept]])
            self.rows.append(_Row(ids=ids.clone(),
                                  keys=[layer.keys[r].index_select(1, columns) for layer in layers],
                                  values=[layer.values[r].index_select(1, columns) for layer in layers],
                                  prompt_length=int(mask[r].sum()), images=plan.images[r], last_used=self._clock))
        superseded = {id(row) for row in plan.superseded}
        budget, kept_rows = self.max_bytes, []
        for row in sorted(self.rows, key=lambda row: row.last_used, reverse=True):
            if id(row) in superseded:
                continue
            budget -= row.nbytes
            if budget >= 0:
                kept_rows.append(row)
        self.rows = kept_rows
