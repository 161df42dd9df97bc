"""Batched generation over chat conversations with images, and a throughput measurement.

Each conversation is rendered with the chat template (its own tools), its images are gathered in the order the
template places them (user and tool turns), and batches are left-padded, sorted by length to waste little
padding. Decoding drops chat specials (``<|im_end|>``) but keeps ``<think>``/``<tool_call>``/``<answer>`` tags.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from .memory import release_freed_memory


@dataclass
class Generation:
    """One completion: decoded text, its new token ids, and whether it ended on an end-of-turn token."""

    text: str
    token_ids: list[int]
    finished: bool

    @property
    def num_tokens(self) -> int:
        return len(self.token_ids)


def conversation_images(messages: Sequence[dict]) -> list:
    """RGB PIL images of a conversation in template order (image items of user and tool turns; paths opened).

    The one reader of a conversation's images, for generation and for the trainers' token sequences alike.

    >>> from PIL import Image
    >>> image = Image.new("RGB", (4, 4))
    >>> len(conversation_images([{"role": "user", "content": [{"type": "image", "image": image},
    ...                                                       {"type": "text", "text": "hi"}]}]))
    1
    """
    from PIL import Image

    images = []
    for message in messages:
        content = message.get("content")
        if not isinstance(content, list) or message.get("role") == "assistant":
            continue
        for item in content:
            if item.get("type") == "image" or "image" in item:
                image = item.get("image")
                if isinstance(image, str):
                    with Image.open(image) as handle:
                        image = handle.convert("RGB")
                if image is None:
                    raise ValueError("an image item of the conversation has no 'image' (a PIL image or a path)")
                images.append(image.convert("RGB") if image.mode != "RGB" else image)
    return images


def cache_options(model, cache: str = "auto") -> dict:
    """``generate`` keyword arguments for the KV cache (``cache``: ``auto``, ``static`` or ``dynamic``).

    ``auto`` is a pre-allocated (static) cache on CPU and HF's default elsewhere.

    HF's default dynamic cache concatenates every layer's keys and values at each decoding step; for the tiny
    policy on CPU that copying (``torch.cat``) was 40% of a batched 256-token evaluation turn. Measured with the
    DIRL checkpoint, 32 test prompts, one thread on a loaded machine: 26.1 s -> 16.7 s for a real turn, and
    74.1 s -> 27.8 s (2.7x) with every row forced to 256 tokens, greedy tokens identical
    (``python benchmarks/bench_generation.py --model results/train/dirl/final --threads 1``). GPUs keep HF's default.
    """
    if cache not in ("auto", "static", "dynamic"):
        raise ValueError(f"cache {cache!r}: expected 'auto', 'static' or 'dynamic'")
    if cache == "auto":
        cache = "static" if next(model.parameters()).device.type == "cpu" else "dynamic"
    return {"cache_implementation": "static"} if cache == "static" else {}


def _forget_rope_deltas(model) -> None:
    """Drop the M-RoPE offsets Qwen2.5-VL keeps from its last ``generate``: one continuing from a filled cache with
    no new image would reuse another batch's offsets."""
    inner = getattr(model, "model", None)
    if inner is not None and hasattr(inner, "rope_deltas"):
        inner.rope_deltas = None


def _cache_argument(model) -> str:
    """The name ``generate`` takes a KV cache under (transformers 5.x: ``cache``; before: ``past_key_values``)."""
    import inspect

    return "cache" if "cache" in inspect.signature(model.forward).parameters else "past_key_values"


#: With a turn cache, decoding pauses every this many tokens and goes on with the rows still generating only: HF's
#: ``generate`` keeps a finished row in the batch until the longest one stops (one turn in 30 of the DIRL model's
#: runs to the 256-token limit). The pause costs one KV copy of the rows left; their positions and sampling streams
#: carry on, so the tokens are those of one call up to float rounding.
COMPACT_EVERY = 64


def _stop_ids(model, generate_kwargs: dict) -> set[int]:
    stop_ids = generate_kwargs.get("eos_token_id", model.generation_config.eos_token_id)
    return set(stop_ids if isinstance(stop_ids, list) else [stop_ids])


def generate_tokens(model, inputs: dict, max_new_tokens: int, cache: str = "auto", share_prefix: bool = True,
                    turn_cache=None, compact_every: int | None = None, **generate_kwargs) -> torch.Tensor:
    """The new token ids ``(batch, n)`` of ``model.generate`` on a left-padded batch ``inputs``.

    The one call of ``generate`` for every policy here. With ``share_prefix``, the tokens every row starts with (the
    system prompt) are computed once and generation continues from a KV cache holding them
    (:mod:`spacetools.policy.shared_prefix`); the tokens are those of the plain call, up to float rounding.
    With a ``turn_cache`` (:class:`spacetools.policy.turn_cache.TurnCache`), each row continues from the stored
    keys and values of the longest prefix it shares with a row of an earlier call (its conversation's last turn),
    when that costs less, and every row is stored for the next call; and every ``compact_every`` tokens the rows
    that have stopped leave the batch (``None``: :data:`COMPACT_EVERY`, read at the call; 0: never; logits
    processors must offer ``select_rows``).
    ``cache``: :func:`cache_options`. ``generate_kwargs`` go to ``generate`` (``pad_token_id``, sampling, ...).
    """
    try:
        return _generate_tokens(model, inputs, max_new_tokens, cache, share_prefix, turn_cache, compact_every,
                                **generate_kwargs)
    finally:
        release_freed_memory()


def _generate_tokens(model, inputs: dict, max_new_tokens: int, cache: str, share_prefix: bool, turn_cache,
                     compact_every: int | None, **generate_kwargs) -> torch.Tensor:
    processors = list(generate_kwargs.get("logits_processor") or [])
    compact_every = COMPACT_EVERY if compact_every is None else compact_every
    if not (turn_cache is not None and compact_every and max_new_tokens > compact_every
            and len(inputs["input_ids"]) > 1 and all(hasattr(p, "select_rows") for p in processors)):
        return _generate_once(model, inputs, max_new_tokens, cache, share_prefix, turn_cache, **generate_kwargs)
    from transformers import LogitsProcessorList

    first = _generate_once(model, inputs, compact_every, cache, share_prefix, turn_cache, **generate_kwargs)
    stop_ids = _stop_ids(model, generate_kwargs)
    running = [r for r, row in enumerate(first.tolist()) if not stop_ids.intersection(row)]
    if not running or first.shape[1] < compact_every:
        return first
    kwargs = dict(generate_kwargs)
    if processors:
        kwargs["logits_processor"] = LogitsProcessorList([p.select_rows(running) for p in processors])
    if kwargs.get("min_new_tokens"):
        kwargs["min_new_tokens"] = max(0, kwargs["min_new_tokens"] - compact_every) or None
    pad_id = generate_kwargs.get("pad_token_id") or 0
    rest = _generate_tokens(model, _continued(inputs, first, running, pad_id), max_new_tokens - compact_every,
                            cache, share_prefix, turn_cache, compact_every, **kwargs)
    out = torch.full((len(first), compact_every + rest.shape[1]), pad_id, dtype=first.dtype, device=first.device)
    out[:, :compact_every] = first
    out[running, compact_every:] = rest
    return out


def _continued(inputs: dict, generated: torch.Tensor, rows: list[int], pad_id: int) -> dict:
    """A left-padded batch of ``rows`` of ``inputs`` followed by their ``generated`` tokens (and their images)."""
    from .turn_cache import image_pixels, image_starts

    mask = inputs["attention_mask"].bool()
    kinds = inputs.get("mm_token_type_ids")
    grids = inputs.get("image_grid_thw")
    images_of, image = [], 0
    for r in range(len(mask)):
        count = len(image_starts(kinds[r][mask[r]])) if kinds is not None else 0
        images_of.append(list(range(image, image + count)))
        image += count
    ids = [torch.cat([inputs["input_ids"][r][mask[r]], generated[r]]) for r in rows]
    width = max(len(row) for row in ids)
    out = {"input_ids": torch.full((len(rows), width), pad_id, dtype=inputs["input_ids"].dtype,
                                   device=inputs["input_ids"].device),
           "attention_mask": torch.zeros((len(rows), width), dtype=inputs["attention_mask"].dtype,
                                         device=mask.device)}
    if kinds is not None:
        out["mm_token_type_ids"] = torch.zeros((len(rows), width), dtype=kinds.dtype, device=kinds.device)
    for k, (r, row) in enumerate(zip(rows, ids)):
        out["input_ids"][k, width - len(row):] = row
        out["attention_mask"][k, width - len(row):] = 1
        if kinds is not None:
            out["mm_token_type_ids"][k, width - len(row):width - len(row) + int(mask[r].sum())] = kinds[r][mask[r]]
    kept = [i for r in rows for i in images_of[r]]
    if kept and inputs.get("pixel_values") is not None:
        blocks = image_pixels(inputs["pixel_values"], grids)
        out["pixel_values"] = torch.cat([blocks[i] for i in kept])
        out["image_grid_thw"] = grids[kept]
    return out


def _generate_once(model, inputs: dict, max_new_tokens: int, cache: str, share_prefix: bool, turn_cache,
                   **generate_kwargs) -> torch.Tensor:
    from transformers import DynamicCache, StaticCache

    from .shared_prefix import MIN_SHARED_TOKENS, prefix_cache, shared_prefix_layout, shared_prefix_length

    options = cache_options(model, cache)
    static = options.get("cache_implementation") == "static"
    pad_id = generate_kwargs.get("pad_token_id") or 0
    _forget_rope_deltas(model)  # the prefix's own forward (text, no image grid) sets none
    shared = shared_prefix_length(inputs) if share_prefix and len(inputs["input_ids"]) > 1 else 0
    shared = shared if shared >= MIN_SHARED_TOKENS else 0
    plan = turn_cache.plan(model, inputs, shared) if turn_cache is not None else None
    filled = None
    if plan is not None and any(plan.reused):
        laid, filled = turn_cache.layout(model, inputs, plan, pad_id, max_new_tokens if static else None)
    elif shared:
        laid = shared_prefix_layout(inputs, shared, pad_id)
        width = laid["input_ids"].shape[1]
        filled = prefix_cache(model, laid["input_ids"][:1, :shared], len(laid["input_ids"]),
                              static_length=width + max_new_tokens if static else None)
    else:
        laid = inputs
        if turn_cache is not None:  # a cache object of our own, to read the rows' keys and values back
            filled = (StaticCache(config=model.config, max_cache_len=inputs["input_ids"].shape[1] + max_new_tokens)
                      if static else DynamicCache(config=model.config))
    width = laid["input_ids"].shape[1]
    caching = {_cache_argument(model): filled} if filled is not None else options
    output = model.generate(**laid, max_new_tokens=max_new_tokens, **caching, **generate_kwargs)
    new_tokens = output[:, width:]
    if turn_cache is not None:
        turn_cache.store(model, laid, new_tokens, filled, _stop_ids(model, generate_kwargs), plan)
    return new_tokens


def _tools_per_conversation(tools, count: int) -> list:
    """``tools`` as one entry per conversation: a shared schema list is repeated, a per-conversation list checked."""
    if isinstance(tools, list) and tools and (tools[0] is None or isinstance(tools[0], list)):
        if len(tools) != count:
            raise ValueError(f"got {len(tools)} tool lists for {count} conversations")
        return tools
    return [tools] * count


def count_prompt_tokens(processor, conversation: list[dict], tools=None) -> int:
    """How many tokens ``conversation``'s next prompt holds (its generation prompt and expanded images included).

    The text is tokenised and each image counted from its size (the image processor's patch count), so no pixels
    are processed: the same count as encoding the prompt (100 of 100 teaching traces), in 1.9 ms against 6.2 ms.

    >>> from PIL import Image
    >>> from spacetools.policy.testing import tiny_policy
    >>> _, processor = tiny_policy()
    >>> turn = [{"role": "user", "content": [{"type": "image", "image": Image.new("RGB", (64, 48))},
    ...                                      {"type": "text", "text": "Where is the mug?"}]}]
    >>> count_prompt_tokens(processor, turn) == encode_conversations(processor, [turn])["input_ids"].shape[1]
    True
    """
    text = processor.apply_chat_template(conversation, tools=tools or None, tokenize=False, add_generation_prompt=True)
    count = len(processor.tokenizer(text, add_special_tokens=False)["input_ids"])
    image_processor = getattr(processor, "image_processor", None)
    merge = getattr(image_processor, "merge_size", None)
    for image in conversation_images(conversation):
        patches = image_processor.get_number_of_image_patches(image.height, image.width) if merge else None
        if patches is None:  # a processor that cannot say: encode the prompt
            return int(encode_conversations(processor, [conversation], tools)["input_ids"].shape[1])
        count += patches // (merge * merge) - 1  # the placeholder token the text holds becomes the image's tokens
    return count


def encode_conversations(processor, conversations: list[list[dict]], tools=None, add_generation_prompt=True,
                         padding_side: str = "left"):
    """Tensors for a batch of conversations (``input_ids``, ``attention_mask``, ``mm_token_type_ids``, pixels)."""
    tools_per = _tools_per_conversation(tools, len(conversations))
    texts, images = [], []
    for messages, conversation_tools in zip(conversations, tools_per):
        texts.append(processor.apply_chat_template(messages, tools=conversation_tools or None, tokenize=False,
                                                   add_generation_prompt=add_generation_prompt))
        images.extend(conversation_images(messages))
    return processor(text=texts, images=images or None, padding=True, padding_side=padding_side,
                     return_tensors="pt")


@torch.inference_mode()
def generate(model, processor, conversations: list[list[dict]], tools=None, max_new_tokens: int = 128,
             batch_size: int = 8, do_sample: bool = False, temperature: float = 1.0, top_p: float = 1.0,
             min_new_tokens: int | None = None, skip_special_tokens: bool = True,
             cache: str = "auto", share_prefix: bool = True, turn_cache=None) -> list[Generation]:
    """Generate the next assistant turn of each conversation; results come back in input order.

    ``tools`` is one tool-schema list for all conversations or one list (or ``None``) per conversation;
    ``cache`` the KV cache (:func:`cache_options`); ``share_prefix`` and ``turn_cache``: :func:`generate_tokens`.
    """
    tokenizer = processor.tokenizer
    tools_per = _tools_per_conversation(tools, len(conversations))
    stop_ids = model.generation_config.eos_token_id
    stop_ids = set(stop_ids if isinstance(stop_ids, list) else [stop_ids])
    lengths = [sum(len(str(m.get("content"))) for m in c) for c in conversations]
    order = sorted(range(len(conversations)), key=lambda i: lengths[i])
    results: list[Generation | None] = [None] * len(conversations)
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    for start in range(0, len(order), batch_size):
        indices = order[start:start + batch_size]
        inputs = encode_conversations(processor, [conversations[i] for i in indices], [tools_per[i] for i in indices])
        inputs = {k: v.to(device) for k, v in inputs.items()}
        sampling = {"do_sample": True, "temperature": temperature, "top_p": top_p} if do_sample else {"do_sample": False}
        new_tokens = generate_tokens(model, inputs, max_new_tokens, cache=cache, share_prefix=share_prefix,
                                     turn_cache=turn_cache, min_new_tokens=min_new_tokens, pad_token_id=tokenizer.pad_token_id,
                                     **sampling).tolist()
        for index, ids in zip(indices, new_tokens):
            end = next((k for k, t in enumerate(ids) if t in stop_ids), None)
            kept = ids if end is None else ids[:end + 1]
            text = tokenizer.decode(kept, skip_special_tokens=skip_special_tokens)
            results[index] = Generation(text=text, token_ids=kept, finished=end is not None)
    model.train(was_training)
    return results  # type: ignore[return-value]


def measure_generation_throughput(model, processor, batch_size: int, new_tokens: int = 64, repeats: int = 2,
                                  with_image: bool = True, image_size: int = 112) -> dict:
    """Tokens/s of greedy generation of exactly ``new_tokens`` per conversation at ``batch_size`` (after a warm-up)."""
    from PIL import Image

    def conversation(k):
        content = [{"type": "text", "text": f"Describe object {k} and give its point."}]
        if with_image:
            content.insert(0, {"type": "image", "image": Image.new("RGB", (image_size, image_size), (40 * k % 255, 90, 160))})
        return [{"role": "user", "content": content}]

    batch = [conversation(k) for k in range(batch_size)]
    generate(model, processor, batch, max_new_tokens=4, min_new_tokens=4, batch_size=batch_size)
    start = time.perf_counter()
    total = 0
    for _ in range(repeats):
        outputs = generate(model, processor, batch, max_new_tokens=new_tokens, min_new_tokens=new_tokens,
                           batch_size=batch_size)
        total += sum(o.num_tokens for o in outputs)
    seconds = time.perf_counter() - start
    return {"batch_size": batch_size, "new_tokens": new_tokens, "tokens": total, "seconds": seconds,
            "tokens_per_second": total / seconds}
