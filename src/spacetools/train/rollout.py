"""The RL rollout policy: token-exact multi-turn sampling for the :class:`~spacetools.agent.RolloutEngine`.

The engine drives conversations as text (so one loop serves teachers, evaluation and RL); this policy keeps,
per rollout, the exact ids it conditioned on and sampled (a :class:`TokenSequence`): each turn's new context
(tool outputs, their images, feedback) is the chat-template text after what it already holds, tokenised as a
segment, and the sampled ids are appended as they were drawn. The loss then scores exactly those ids: no
re-tokenisation mismatch between rollout and training. Sampling is ``argmax(logits / T + Gumbel)`` with one
random stream per (seed, rollout, turn), so a rollout's tokens do not depend on which conversations happened
to share its generation batch (resume reproduces them, up to float differences between batch shapes).
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Sequence
from typing import Any

import torch
from transformers import LogitsProcessor, LogitsProcessorList

from spacetools.agent.policies import PolicyOutput, context_limit, context_limited
from spacetools.policy.generation import conversation_images, generate_tokens
from spacetools.policy.turn_cache import TurnCache
from spacetools.train.sequences import IM_END, TokenSequence, encode_conversation, render

__all__ = ["GumbelSampler", "ROLLOUT_KEY", "TokenPolicy", "rollout_key_of", "stream_seed"]

logger = logging.getLogger(__name__)

#: Key of the first user message that names its rollout (the engine copies message dicts, keys included).
ROLLOUT_KEY = "rollout_id"


def stream_seed(*parts: Any) -> int:
    """A stable 31-bit seed from any parts (same in every process and run).

    >>> stream_seed(0, "a#1", 2) == stream_seed(0, "a#1", 2) != stream_seed(0, "a#1", 3)
    True
    """
    return zlib.crc32(":".join(str(p) for p in parts).encode()) & 0x7FFFFFFF


def rollout_key_of(conversation: Sequence[dict]) -> str:
    """The rollout id stored in a conversation's messages (or the list's identity when none is)."""
    for message in conversation:
        if ROLLOUT_KEY in message:
            return str(message[ROLLOUT_KEY])
    return f"conversation-{id(conversation)}"


class GumbelSampler(LogitsProcessor):
    """Per-row sampling at ``temperature`` for greedy ``generate``: argmax of ``logits / T + Gumbel noise``.

    Row ``r``'s ``t``-th token uses the ``t``-th draw of its own generator, so a sample does not depend on the
    other rows of the batch. ``temperature == 0`` is plain greedy decoding. ``suppress`` ids never come out.
    """

    def __init__(self, seeds: Sequence[int], temperature: float, suppress: Sequence[int] = (),
                 device: str | torch.device = "cpu"):
        self.temperature = float(temperature)
        self.generators = [torch.Generator(device=device).manual_seed(int(seed)) for seed in seeds]
        self.suppress = torch.tensor(sorted(set(suppress)), dtype=torch.long, device=device)

    def select_rows(self, rows: Sequence[int]) -> GumbelSampler:
        """The sampler of a batch holding only ``rows`` (in that order): each row's stream goes on where it is."""
        sampler = GumbelSampler([], self.temperature, device=self.suppress.device)
        sampler.generators = [self.generators[r] for r in rows]
        sampler.suppress = self.suppress
        return sampler

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        scores = scores.float()
        if self.temperature > 0:
            scores = scores / self.temperature
            uniform = torch.stack([torch.rand(scores.shape[-1], generator=g, device=scores.device)
                                   for g in self.generators])
            scores = scores - torch.log(-torch.log(uniform.clamp(1e-10, 1.0 - 1e-7)))
        if self.suppress.numel():
            scores[:, self.suppress] = float("-inf")
        return scores


class TokenPolicy:
    """A batched policy for the rollout engine that records each rollout's ids (:attr:`sequences`).

    ``sequences[rollout_id]`` is a :class:`TokenSequence` whose loss mask marks the sampled tokens.
    ``mismatches`` counts rollouts whose rendered history stopped matching the recorded text (then the
    sequence is re-encoded from the conversation and the rollout is flagged in :attr:`mismatched`).
    With ``reuse_turns`` a rollout's next turn continues from its last turn's keys and values
    (:class:`~spacetools.policy.turn_cache.TurnCache`; the loss re-scores every token, so only speed changes).
    """

    concurrent = False

    def __init__(self, model: Any, processor: Any, *, temperature: float = 1.0, seed: int = 0,
                 batch_size: int = 32, max_new_tokens: int = 256, name: str = "token-policy",
                 reuse_turns: bool = True, max_context_tokens: int | str | None = "auto"):
        self.turn_cache = TurnCache() if reuse_turns else None
        self.model, self.processor = model, processor
        self.temperature, self.seed = temperature, seed
        self.batch_size, self.max_new_tokens, self.name = batch_size, max_new_tokens, name
        #: A rollout whose next prompt holds more tokens is not generated for (the loop stops it, "context_limit");
        #: "auto": the model's positions less ``max_new_tokens`` (:func:`~spacetools.agent.policies.context_limit`).
        self.max_context_tokens = context_limit(model, max_new_tokens, max_context_tokens)
        self.sequences: dict[str, TokenSequence] = {}
        self.mismatched: set[str] = set()
        tokenizer = processor.tokenizer
        self.im_end_id = tokenizer.convert_tokens_to_ids(IM_END)
        self.pad_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0
        specials = ["<|im_start|>", "<|vision_start|>", "<|vision_end|>", "<|image_pad|>", "<|video_pad|>",
                    "<|endoftext|>"]
        vocab = model.get_output_embeddings().weight.shape[0]
        # Ids the tokenizer cannot decode (embedding padding) and chat/vision specials would break the next turn.
        self.suppress = [tokenizer.convert_tokens_to_ids(t) for t in specials if t in tokenizer.get_vocab()]
        self.suppress += [self.pad_id] if self.pad_id != self.im_end_id else []
        self.suppress += list(range(len(tokenizer), vocab))
        self.turns: dict[str, int] = {}

    def reset(self) -> None:
        """Forget every recorded rollout (call between batches)."""
        if self.turn_cache is not None:
            self.turn_cache.clear()
        self.sequences.clear()
        self.mismatched.clear()
        self.turns.clear()

    # ------------------------------------------------------------------ context
    def _context(self, key: str, conversation: Sequence[dict]) -> TokenSequence:
        prompt = render(self.processor, conversation, add_generation_prompt=True)
        sequence = self.sequences.get(key)
        if sequence is None:
            sequence = TokenSequence()
            sequence.extend_text(self.processor, prompt, conversation_images(conversation))
        elif prompt.startswith(sequence.text):
            new_messages = conversation[sequence.messages_seen:]
            sequence.extend_text(self.processor, prompt[len(sequence.text):], conversation_images(new_messages))
        else:  # the engine changed earlier text (e.g. a response cut to max_response_chars): re-encode
            logger.warning("rollout %s: the rendered history no longer matches its tokens; re-encoding", key)
            self.mismatched.add(key)
            sequence = encode_conversation(self.processor, conversation)
            last = max((i for i, m in enumerate(conversation) if m.get("role") == "assistant"), default=-1)
            sequence.extend_text(self.processor, prompt[len(sequence.text):], conversation_images(conversation[last + 1:]))
        sequence.messages_seen = len(conversation)
        self.sequences[key] = sequence
        return sequence

    # ------------------------------------------------------------------ generation
    def generate(self, conversations: list[list[dict]], max_new_tokens: int | None = None) -> list[PolicyOutput]:
        """Sample the next turn of each conversation (recording context and sampled ids)."""
        limit = max_new_tokens or self.max_new_tokens
        keys = [rollout_key_of(c) for c in conversations]
        contexts = [self._context(k, c) for k, c in zip(keys, conversations)]
        over = {k for k, context in enumerate(contexts)
                if self.max_context_tokens is not None and len(context) > self.max_context_tokens}
        rows = [k for k in range(len(conversations)) if k not in over]
        generated: list[PolicyOutput] = []
        for start in range(0, len(rows), self.batch_size):
            chunk = rows[start:start + self.batch_size]
            generated += self._generate_batch([keys[k] for k in chunk], [contexts[k] for k in chunk], limit)
        outputs = iter(generated)
        return [context_limited(len(contexts[k])) if k in over else next(outputs) for k in range(len(conversations))]

    @torch.inference_mode()
    def _generate_batch(self, keys: list[str], contexts: list[TokenSequence], limit: int) -> list[PolicyOutput]:
        from spacetools.train.sequences import collate_sequences

        device = next(self.model.parameters()).device
        batch = collate_sequences(contexts, padding_side="left", pad_id=self.pad_id)
        batch.pop("loss_mask")
        batch = {name: value.to(device) for name, value in batch.items()}
        seeds = []
        for key in keys:
            turn = self.turns.get(key, 0)
            self.turns[key] = turn + 1
            seeds.append(stream_seed(self.seed, key, turn))
        sampler = GumbelSampler(seeds, self.temperature, self.suppress, device=device)
        was_training = self.model.training
        self.model.eval()
        generated = generate_tokens(self.model, batch, limit, do_sample=False, turn_cache=self.turn_cache,
                                    logits_processor=LogitsProcessorList([sampler]),
                                    eos_token_id=self.im_end_id, pad_token_id=self.pad_id,
                                    temperature=None, top_p=None, top_k=None)
        self.model.train(was_training)
        tokenizer = self.processor.tokenizer
        outputs = []
        for key, context, ids in zip(keys, contexts, generated.tolist()):
            end = next((k for k, token in enumerate(ids) if token == self.im_end_id), None)
            kept = ids if end is None else ids[:end + 1]
            text = tokenizer.decode(kept, skip_special_tokens=True)
            if end is None:
                context.extend_ids(kept, text, trainable=True)
                context.extend_ids([self.im_end_id], IM_END, trainable=False)  # the template closes the turn
            else:
                context.extend_ids(kept, text + IM_END, trainable=True)
            outputs.append(PolicyOutput(text=text, num_tokens=len(kept), finished=end is not None,
                                        metadata={"token_ids": kept}))
        return outputs
