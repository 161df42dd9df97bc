"""Next-token log-probabilities and the causal-LM loss, projected through the LM head at the target positions only.

A causal LM's forward projects every position to the whole vocabulary, but training reads only the positions whose
next token is a target: the assistant's tokens, a fraction of a tool dialogue whose system prompt, image and tool
outputs are context. Where transformers slices the hidden states by a boolean ``logits_to_keep`` mask before the LM
head (``transformers.modeling_utils.slice_logits_to_keep``), only those positions are projected, and the
``(batch, length, vocab)`` logits, their log-softmax and its gradient are never built. Elsewhere the full logits are
computed and the same positions picked from them, so both paths give the same numbers.
Measured: ``python benchmarks/bench_scoring.py --model results/base_model``.

Training batches are right-padded, and under a causal mask a real token never attends to a pad that follows it. So
:func:`causal_inputs` drops such an ``attention_mask``: the model then builds no ``(batch, 1, length, length)`` mask and
SDPA runs its causal kernel, which skips the blocks above the diagonal, where with a mask it computes all of them.
Every real position's output (and so the loss and its gradients) is the same; only the pads' own outputs, which
nothing reads, change. :func:`right_padding_mask_dropped` does this for a trainer that calls the model itself (TRL's
``SFTTrainer``).

The call goes through the model's own ``forward`` (not its backbone and head one by one), so a DDP-wrapped model
still synchronises its gradients.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from typing import Any

import torch

__all__ = ["causal_inputs", "causal_lm_loss", "keeps_target_positions", "right_padding_mask_dropped",
           "target_logprobs"]

IGNORE_INDEX = -100


@functools.cache
def keeps_target_positions() -> bool:
    """Whether this transformers slices hidden states by a boolean ``(batch, length)`` ``logits_to_keep`` mask."""
    try:
        from transformers.modeling_utils import slice_logits_to_keep
    except ImportError:
        return False
    try:
        kept = slice_logits_to_keep(torch.zeros(1, 3, 1), torch.tensor([[True, False, True]]))
    except Exception:  # noqa: BLE001 (an older slicing rule: take the full logits)
        return False
    return tuple(kept.shape) == (2, 1)


def only_right_padding(attention_mask: torch.Tensor) -> bool:
    """Whether each row of ``attention_mask`` is ones, then zeros: no pad stands before a real token.

    >>> only_right_padding(torch.tensor([[1, 1, 0], [1, 1, 1]])), only_right_padding(torch.tensor([[0, 1, 1]]))
    (True, False)
    """
    mask = attention_mask.bool()
    return not bool((mask[:, 1:] & ~mask[:, :-1]).any())


def causal_inputs(inputs: dict) -> dict:
    """``inputs`` without its ``attention_mask`` where that mask only hides right padding (see the module's text).

    A left-padded mask (generation's) is kept: there the pads stand before real tokens, which would attend to them.

    >>> ids = torch.tensor([[5, 6, 0], [5, 6, 7]])
    >>> sorted(causal_inputs({"input_ids": ids, "attention_mask": (ids > 0).long()}))
    ['input_ids']
    >>> sorted(causal_inputs({"input_ids": ids, "attention_mask": torch.tensor([[0, 1, 1], [1, 1, 1]])}))
    ['attention_mask', 'input_ids']
    """
    mask = inputs.get("attention_mask")
    if mask is None or not isinstance(mask, torch.Tensor) or mask.dim() != 2 or not only_right_padding(mask):
        return inputs
    return {key: value for key, value in inputs.items() if key != "attention_mask"}


@contextlib.contextmanager
def right_padding_mask_dropped(model: torch.nn.Module) -> Iterator[None]:
    """While inside, ``model``'s forward ignores an ``attention_mask`` that only hides right padding.

    For trainers that call the model themselves and need the mask in their inputs (TRL's ``SFTTrainer`` counts
    tokens with it). A forward pre-hook, run before any other, removed on leaving.
    """
    def hook(module, args, kwargs):
        return args, causal_inputs(kwargs)

    handle = model.register_forward_pre_hook(hook, with_kwargs=True, prepend=True)
    try:
        yield
    finally:
        handle.remove()


def target_logprobs(model: Any, inputs: dict, target_mask: torch.Tensor, temperature: float = 1.0,
                    with_entropy: bool = False, fast: bool | None = None, labels: torch.Tensor | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Log-probabilities of ``inputs["input_ids"][:, 1:]`` where ``target_mask[:, 1:]`` is set, 0 elsewhere.

    ``target_mask`` (``(batch, length)``, bool or 0/1) marks the tokens to score, aligned with ``input_ids`` (the
    ``loss_mask`` of :func:`spacetools.train.sequences.collate_sequences`, or ``labels != -100``). Returns
    ``(batch, length - 1)`` log-probabilities at ``temperature`` and, with ``with_entropy``, the entropies of the
    same next-token distributions (0 at the other positions). ``labels`` (default ``input_ids``) are the token ids
    scored. ``fast`` (default: when transformers supports it) projects only the target positions.

    >>> from spacetools.policy.testing import tiny_policy
    >>> model, processor = tiny_policy()
    >>> ids = torch.randint(16, 400, (2, 12), generator=torch.Generator().manual_seed(0))
    >>> mask = torch.zeros(2, 12, dtype=torch.bool); mask[:, 8:] = True
    >>> fast, _ = target_logprobs(model, {"input_ids": ids}, mask, fast=True)
    >>> full, _ = target_logprobs(model, {"input_ids": ids}, mask, fast=False)
    >>> fast.shape, bool(torch.allclose(fast, full, atol=1e-5)), bool((fast[:, :7] == 0).all())
    (torch.Size([2, 11]), True, True)
    """
    ids = inputs["input_ids"]
    inputs = causal_inputs(inputs)
    keep = torch.zeros(ids.shape, dtype=torch.bool, device=ids.device)
    keep[:, :-1] = target_mask[:, 1:].bool()
    fast = keeps_target_positions() if fast is None else fast
    logits = model(**inputs, logits_to_keep=keep).logits if fast else model(**inputs).logits
    if logits.dim() == 3:  # the model projected every position
        logits = logits[keep]
    logits = logits.float()
    if temperature and temperature > 0 and temperature != 1.0:
        logits = logits / temperature
    log_probs = torch.log_softmax(logits, dim=-1)
    wanted = (ids if labels is None else labels)[:, 1:][keep[:, :-1]]
    chosen = log_probs.gather(-1, wanted.unsqueeze(-1)).squeeze(-1)
    shape = (ids.shape[0], ids.shape[1] - 1)
    scored = torch.zeros(shape, dtype=chosen.dtype, device=ids.device).masked_scatter(keep[:, :-1], chosen)
    entropy = None
    if with_entropy:
        per_position = -(log_probs.exp() * log_probs).sum(-1)
        entropy = torch.zeros(shape, dtype=chosen.dtype, device=ids.device).masked_scatter(keep[:, :-1], per_position)
    return scored, entropy


def causal_lm_loss(model: Any, batch: dict, fast: bool | None = None) -> torch.Tensor:
    """The mean next-token cross-entropy over the tokens whose ``batch["labels"]`` are not -100.

    The same value as ``model(**batch).loss`` (transformers' causal-LM loss, labels shifted inside), projecting only
    the labelled positions where it can.
    """
    labels = batch["labels"]
    inputs = {key: value for key, value in batch.items() if key != "labels"}
    targets = labels != IGNORE_INDEX
    scored, _ = target_logprobs(model, inputs, targets, fast=fast, labels=labels)
    return -scored.sum() / targets[:, 1:].sum().clamp(min=1)
