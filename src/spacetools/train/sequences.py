"""Token sequences for training: a conversation as ids with a loss mask over the policy's own tokens only.

A conversation is encoded segment by segment, in the order the chat template renders it: everything up to an
assistant turn's generation prompt is context (masked), the turn's content and its ``<|im_end|>`` are targets.
Segments end at the template's special tokens, so encoding them one by one gives the same ids the policy saw
when it generated (the prompt is always tokenised up to ``<|im_start|>assistant\\n``). Rollouts append the
sampled ids themselves (:meth:`TokenSequence.extend_ids`), so RL never re-tokenises what the policy emitted.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import torch

from spacetools.policy.generation import conversation_images

__all__ = ["IM_END", "TokenSequence", "collate_sequences", "encode_conversation", "render"]

IM_END = "<|im_end|>"


def render(processor: Any, messages: Sequence[dict], add_generation_prompt: bool) -> str:
    """The chat template's text for ``messages`` (tool schemas are part of the system prompt, not ``tools=``)."""
    return processor.apply_chat_template(list(messages), tokenize=False, add_generation_prompt=add_generation_prompt)


@dataclasses.dataclass
class TokenSequence:
    """Ids, M-RoPE token types, loss mask and the images' pixel tensors of one conversation."""

    ids: list[int] = dataclasses.field(default_factory=list)
    mm_token_type_ids: list[int] = dataclasses.field(default_factory=list)
    loss_mask: list[int] = dataclasses.field(default_factory=list)
    pixel_values: list[torch.Tensor] = dataclasses.field(default_factory=list)
    image_grid_thw: list[torch.Tensor] = dataclasses.field(default_factory=list)
    #: The rendered text the ids cover (to find the next segment of a growing conversation).
    text: str = ""
    #: How many messages of the conversation the ids cover (rollouts: where the next turn's images start).
    messages_seen: int = 0

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def num_targets(self) -> int:
        return int(sum(self.loss_mask))

    def extend_text(self, processor: Any, text: str, images: Sequence[Any] = (), trainable: bool = False) -> None:
        """Tokenise ``text`` (its ``<|image_pad|>`` placeholders expanded for ``images``) and append it."""
        if not text:
            return
        encoded = processor(text=[text], images=list(images) or None, return_tensors="pt")
        ids = encoded["input_ids"][0].tolist()
        types = encoded.get("mm_token_type_ids")
        self.ids += ids
        self.mm_token_type_ids += types[0].tolist() if types is not None else [0] * len(ids)
        self.loss_mask += [int(trainable)] * len(ids)
        if images:
            self.pixel_values.append(encoded["pixel_values"])
            self.image_grid_thw.append(encoded["image_grid_thw"])
        self.text += text

    def extend_ids(self, ids: Sequence[int], text: str, trainable: bool = True) -> None:
        """Append ids the policy generated (``text`` is what they rendered to in the conversation)."""
        self.ids += list(ids)
        self.mm_token_type_ids += [0] * len(ids)
        self.loss_mask += [int(trainable)] * len(ids)
        self.text += text

    def tensors(self) -> dict:
        """Batch-of-one tensors for ``model(**...)`` / ``model.generate(**...)``."""
        return collate_sequences([self], padding_side="left")


def encode_conversation(processor: Any, messages: Sequence[dict], train_roles: Sequence[str] = ("assistant",)
                        ) -> TokenSequence:
    """A whole conversation as a :class:`TokenSequence` whose targets are the assistant turns (with ``<|im_end|>``).

    User, system and tool turns (and their images) are context; an assistant turn with ``"train": False``
    is context too (e.g. the history of a per-turn NIRL example).
    """
    messages = list(messages)
    sequence = TokenSequence()
    last = 0
    for index, message in enumerate(messages):
        if message.get("role") not in train_roles:
            continue
        prompt = render(processor, messages[:index], add_generation_prompt=True)
        if not prompt.startswith(sequence.text):
            raise ValueError("the chat template is not prefix-preserving for this conversation")
        sequence.extend_text(processor, prompt[len(sequence.text):], conversation_images(messages[last:index]))
        full = render(processor, messages[:index + 1], add_generation_prompt=False)
        target = full[len(prompt):]
        cut = target.rfind(IM_END)
        cut = len(target) if cut < 0 else cut + len(IM_END)
        sequence.extend_text(processor, target[:cut], trainable=message.get("train", True))
        last = index + 1
    return sequence


def collate_sequences(sequences: Sequence[TokenSequence], padding_side: str = "right", pad_id: int = 0) -> dict:
    """Pad a batch: ``input_ids``, ``attention_mask``, ``mm_token_type_ids``, ``loss_mask`` and the pixels."""
    longest = max(len(s) for s in sequences)
    batch = {name: torch.full((len(sequences), longest), pad_id if name == "input_ids" else 0, dtype=torch.long)
             for name in ("input_ids", "attention_mask", "mm_token_type_ids", "loss_mask")}
    for row, sequence in enumerate(sequences):
        span = slice(0, len(sequence)) if padding_side == "right" else slice(longest - len(sequence), longest)
        batch["input_ids"][row, span] = torch.tensor(sequence.ids, dtype=torch.long)
        batch["attention_mask"][row, span] = 1
        batch["mm_token_type_ids"][row, span] = torch.tensor(sequence.mm_token_type_ids, dtype=torch.long)
        batch["loss_mask"][row, span] = torch.tensor(sequence.loss_mask, dtype=torch.long)
    pixels = [p for s in sequences for p in s.pixel_values]
    if pixels:
        batch["pixel_values"] = torch.cat(pixels)
        batch["image_grid_thw"] = torch.cat([g for s in sequences for g in s.image_grid_thw])
    return batch
