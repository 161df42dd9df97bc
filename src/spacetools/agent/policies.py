"""The policy interface of the rollout loop and its local adapters: scripted callables and HF Qwen2.5-VL models.

A policy maps a batch of conversations (HF chat messages with PIL images) to one assistant response each:
``generate(conversations, max_new_tokens) -> list[str | PolicyOutput]``, sync or async. Batched policies (a
local model) get every waiting conversation in one call; ``concurrent = True`` policies (API clients) are
called per conversation so that each advances on its own. API adapters live in :mod:`.api_models`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

__all__ = ["CONTEXT_LIMIT", "HFPolicy", "Policy", "PolicyOutput", "ScriptedPolicy", "as_output", "assistant_turns",
           "context_limit", "context_limited", "question_of"]

#: ``PolicyOutput.metadata`` key of a conversation the policy did not generate for: its prompt's token count, over
#: the policy's ``max_context_tokens``. The loop stops such a conversation (``stop_reason`` "context_limit").
CONTEXT_LIMIT = "context_limit"


@dataclasses.dataclass
class PolicyOutput:
    """One assistant response. ``tool_calls`` carries a provider's native calls (ids, names, arguments)."""

    text: str
    num_tokens: int | None = None
    finished: bool = True
    tool_calls: list[dict] | None = None
    metadata: dict = dataclasses.field(default_factory=dict)


def context_limited(tokens: int) -> PolicyOutput:
    """The output of a conversation whose ``tokens``-long prompt is over the policy's limit: nothing generated.

    A sampled policy can write eight calls a turn, and their outputs grew one phase-1 conversation to 6k tokens,
    past the model's positions (its collection's process reached 16 GB); so local policies take a
    ``max_context_tokens`` and answer this instead of generating.
    """
    return PolicyOutput(text="", num_tokens=0, finished=False, metadata={CONTEXT_LIMIT: int(tokens)})


def as_output(value: Any) -> PolicyOutput:
    if isinstance(value, PolicyOutput):
        return value
    if isinstance(value, str):
        return PolicyOutput(text=value)
    text = getattr(value, "text", None)  # spacetools.policy.Generation
    if isinstance(text, str):
        return PolicyOutput(text=text, num_tokens=getattr(value, "num_tokens", None),
                            finished=bool(getattr(value, "finished", True)))
    raise TypeError(f"a policy must return str or PolicyOutput per conversation, got {type(value).__name__}")


@runtime_checkable
class Policy(Protocol):
    """What the rollout loop needs from a policy."""

    name: str

    def generate(self, conversations: list[list[dict]], max_new_tokens: int | None = None) -> list[Any]:
        ...


def assistant_turns(conversation: Sequence[dict]) -> int:
    """How many assistant turns a conversation already has (the index of the turn to generate).

    >>> assistant_turns([{"role": "user", "content": "q"}, {"role": "assistant", "content": "a"}])
    1
    """
    return sum(message.get("role") == "assistant" for message in conversation)


def question_of(conversation: Sequence[dict]) -> str:
    """The text of the first user turn.

    >>> question_of([{"role": "system", "content": "s"}, {"role": "user", "content": [{"type": "text", "text": "q"}]}])
    'q'
    """
    for message in conversation:
        if message.get("role") != "user":
            continue
        content = message.get("content")
        if isinstance(content, str):
            return content
        return " ".join(item.get("text", "") for item in content or [] if item.get("type") == "text")
    return ""


class ScriptedPolicy:
    """A policy from a callable ``respond(conversation) -> str`` (or a per-question list of turn texts).

    ``delay_s`` simulates generation time per batch (it sleeps once per ``generate`` call).

    >>> policy = ScriptedPolicy.from_turns({"q": ["<answer>1</answer>"]})
    >>> policy.generate([[{"role": "user", "content": "q"}]])
    ['<answer>1</answer>']
    """

    concurrent = False

    def __init__(self, respond: Callable[[list[dict]], str], name: str = "scripted", delay_s: float = 0.0):
        self.respond, self.name, self.delay_s = respond, name, delay_s
        self.calls: list[int] = []  # batch sizes seen
        self.seen: list[list[dict]] = []  # every conversation it was asked to continue

    @classmethod
    def from_turns(cls, turns: Mapping[str, Sequence[str]], name: str = "scripted", **kwargs: Any) -> ScriptedPolicy:
        """Answer the conversation whose question is ``q`` with ``turns[q][k]`` at turn ``k`` (last one repeats)."""

        def respond(conversation: list[dict]) -> str:
            script = turns[question_of(conversation).strip()]
            return script[min(assistant_turns(conversation), len(script) - 1)]

        return cls(respond, name=name, **kwargs)

    def generate(self, conversations: list[list[dict]], max_new_tokens: int | None = None) -> list[str]:
        self.calls.append(len(conversations))
        self.seen.extend(list(conversation) for conversation in conversations)  # snapshots: the loop appends
        if self.delay_s:
            time.sleep(self.delay_s)
        return [self.respond(conversation) for conversation in conversations]


def context_limit(model: Any, max_new_tokens: int, value: int | str | None = "auto") -> int | None:
    """A local policy's ``max_context_tokens``: ``value`` as given, or for "auto" the model's positions
    (``max_position_embeddings`` of its text config) less ``max_new_tokens``, so a response still fits (None when
    the model states none)."""
    if value != "auto":
        return value
    config = getattr(model, "config", None)
    positions = getattr(getattr(config, "text_config", None) or config, "max_position_embeddings", None)
    return int(positions) - int(max_new_tokens) if isinstance(positions, int) and positions > max_new_tokens else None


class HFPolicy:
    """A local HF Qwen2.5-VL (the tiny embedded policy or any checkpoint) through ``spacetools.policy.generate``.

    ``prefix(conversation) -> str | None`` forces the start of a response (teacher prefix): the model continues
    after it, and the returned text includes it. Generation is greedy unless ``do_sample``. With ``reuse_turns``
    each conversation's next turn continues from its last turn's keys and values
    (:class:`~spacetools.policy.turn_cache.TurnCache`): the same tokens up to float rounding, less prefill.
    """

    concurrent = False

    def __init__(self, model: Any, processor: Any, *, max_new_tokens: int = 256, batch_size: int = 8,
                 do_sample: bool = False, temperature: float = 1.0, top_p: float = 1.0,
                 prefix: Callable[[list[dict]], str | None] | None = None, name: str | None = None,
                 reuse_turns: bool = True, max_context_tokens: int | str | None = "auto"):
        from spacetools.policy.turn_cache import TurnCache

        self.model, self.processor = model, processor
        self.max_new_tokens, self.batch_size = max_new_tokens, batch_size
        self.do_sample, self.temperature, self.top_p = do_sample, temperature, top_p
        self.prefix = prefix
        self.name = name or getattr(getattr(model, "config", None), "_name_or_path", "") or "hf-policy"
        self.images_seen: list[int] = []  # images encoded per conversation, in call order
        self.turn_cache = TurnCache() if reuse_turns else None
        #: Prompts over this many tokens are not generated for (:func:`context_limited`); "auto": the model's
        #: positions less ``max_new_tokens``; None: no limit.
        self.max_context_tokens = context_limit(model, max_new_tokens, max_context_tokens)

    @classmethod
    def from_pretrained(cls, path: str, **kwargs: Any) -> HFPolicy:
        from spacetools.policy import load_policy

        model, processor = load_policy(path)
        return cls(model, processor, name=str(path), **kwargs)

    def generate(self, conversations: list[list[dict]], max_new_tokens: int | None = None) -> list[PolicyOutput]:
        limit = max_new_tokens or self.max_new_tokens
        if self.max_context_tokens is not None:
            tokens = [self.count_tokens(c) for c in conversations]
            over = {k for k, n in enumerate(tokens) if n > self.max_context_tokens}
            if over:
                kept = [c for k, c in enumerate(conversations) if k not in over]
                outputs = iter(self._generate_all(kept, limit) if kept else [])
                return [context_limited(tokens[k]) if k in over else next(outputs) for k in range(len(conversations))]
        return self._generate_all(conversations, limit)

    def _generate_all(self, conversations: list[list[dict]], limit: int) -> list[PolicyOutput]:
        from spacetools.policy.generation import conversation_images

        self.images_seen.extend(len(conversation_images(c)) for c in conversations)
        prefixes = [self.prefix(c) if self.prefix else None for c in conversations]
        if not any(prefixes):
            from spacetools.policy import generate

            results = generate(self.model, self.processor, conversations, max_new_tokens=limit,
                               batch_size=self.batch_size, do_sample=self.do_sample,
                               temperature=self.temperature, top_p=self.top_p, turn_cache=self.turn_cache)
            return [as_output(result) for result in results]
        outputs: list[PolicyOutput] = []
        for start in range(0, len(conversations), self.batch_size):
            outputs += self._generate_with_prefix(conversations[start:start + self.batch_size],
                                                  [p or "" for p in prefixes[start:start + self.batch_size]], limit)
        return outputs

    def count_tokens(self, conversation: list[dict]) -> int:
        """The tokens of ``conversation``'s next prompt (what ``max_context_tokens`` bounds)."""
        from spacetools.policy.generation import count_prompt_tokens

        return count_prompt_tokens(self.processor, conversation)

    def _generate_with_prefix(self, conversations: list[list[dict]], prefixes: list[str], limit: int) -> list[PolicyOutput]:
        """Render each prompt, append its forced prefix, and let the model continue (same decoding as ``generate``)."""
        import torch

        from spacetools.policy.generation import conversation_images, generate_tokens

        texts, images = [], []
        for conversation, prefix in zip(conversations, prefixes):
            prompt = self.processor.apply_chat_template(conversation, tokenize=False, add_generation_prompt=True)
            texts.append(prompt + prefix)
            images.extend(conversation_images(conversation))
        inputs = self.processor(text=texts, images=images or None, padding=True, padding_side="left",
                                return_tensors="pt")
        device = next(self.model.parameters()).device
        inputs = {key: value.to(device) for key, value in inputs.items()}
        tokenizer = self.processor.tokenizer
        stop_ids = self.model.generation_config.eos_token_id
        stop_ids = set(stop_ids if isinstance(stop_ids, list) else [stop_ids])
        sampling = ({"do_sample": True, "temperature": self.temperature, "top_p": self.top_p}
                    if self.do_sample else {"do_sample": False})
        was_training = self.model.training
        self.model.eval()
        with torch.inference_mode():
            generated = generate_tokens(self.model, inputs, limit, pad_token_id=tokenizer.pad_token_id,
                                        turn_cache=self.turn_cache, **sampling)
        self.model.train(was_training)
        outputs = []
        for prefix, ids in zip(prefixes, generated.tolist()):
            end = next((k for k, token in enumerate(ids) if token in stop_ids), None)
            kept = ids if end is None else ids[:end + 1]
            outputs.append(PolicyOutput(text=prefix + tokenizer.decode(kept, skip_special_tokens=True),
                                        num_tokens=len(kept), finished=end is not None,
                                        metadata={"forced_prefix_chars": len(prefix)}))
        return outputs
