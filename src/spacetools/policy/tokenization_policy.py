"""Byte-level BPE tokenizer for the embedded policy, trained offline in about a second.

Qwen2-style pre-tokenisation (every digit its own token, so copying a number is copying digits) over a
byte-level alphabet (any text encodes). Chat/vision tokens are special (stripped by ``skip_special_tokens``);
the tool/think/answer tags are added non-special tokens, as in Qwen2.5, so decoded text keeps them for parsing.
The tool call's fixed JSON pieces are added tokens too (:data:`CALL_TOKENS`), so a tool's name always follows one
token that occurs nowhere else: copying the name from an in-prompt example is then a one-token induction match.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from importlib import resources

#: Special tokens (``skip_special_tokens=True`` removes them). ``<|endoftext|>`` is pad and bos.
PAD_TOKEN = "<|endoftext|>"
IM_START = "<|im_start|>"
IM_END = "<|im_end|>"
VISION_START = "<|vision_start|>"
VISION_END = "<|vision_end|>"
IMAGE_PAD = "<|image_pad|>"
VIDEO_PAD = "<|video_pad|>"  # unused by the image-only processor, kept so Qwen2.5-VL's config has an id for it
SPECIAL_TOKENS: tuple[str, ...] = (PAD_TOKEN, IM_START, IM_END, VISION_START, VISION_END, IMAGE_PAD, VIDEO_PAD)

#: Structure tags: single tokens that survive decoding with ``skip_special_tokens=True``.
TAG_TOKENS: tuple[str, ...] = (
    "<tool_call>", "</tool_call>", "<tool_response>", "</tool_response>",
    "<think>", "</think>", "<answer>", "</answer>",
)

#: The fixed JSON of a tool call, as the chat template writes it, each one added (non-special) token. The name of
#: a tool then always follows ``{"name": "``, a token found only before tool names (calls, JSON schemas), and its
#: first argument key follows ``", "arguments": {"``. Split as plain text, the name followed `` "``, a token of every
#: JSON string: a base that copied names from the question perfectly never copied phase 1's tool's first token
#: (``point``) from its examples (docs/findings.md). Longest match wins, so ``{}`` arguments still encode.
CALL_TOKENS: tuple[str, ...] = ('{"name": "', '", "arguments": {"', '", "arguments": ')

# Qwen2's split pattern: letters with an optional leading non-letter, single digits, punctuation runs, spaces.
_SPLIT_PATTERN = (
    r"""(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+"""
)

#: The response template (transformers >= 5.13 ``parse_response``) for our format; same shape as trl's qwen3 one,
#: so trl's GRPO tool loop parses ``<tool_call>{"name": ..., "arguments": ...}</tool_call>`` from our completions.
RESPONSE_TEMPLATE: dict = {
    "defaults": {"role": "assistant"},
    "start_anchor": "<|im_start|>assistant\n",
    "fields": {
        "reasoning_content": {"open": "<think>", "close_pattern": r"</think>\s*", "content": "text"},
        "tool_calls": {
            "open": "<tool_call>",
            "close_pattern": r"</tool_call>\s*",
            "repeats": True,
            "content": "json",
            "transform": {"type": "function", "function": "{content}"},
        },
        "content": {"close_pattern": r"<\|im_end\|>\s*", "content": "text"},
    },
}


_COMPACT_PREAMBLE = (
    '"\\n</tools>\\nTo call a function, write <tool_call>\\n'
)
_QWEN_PREAMBLE = (
    '"\\n</tools>\\n\\nFor each function call, return a json object with function name and arguments within '
    '<tool_call></tool_call> XML tags:\\n<tool_call>\\n'
)
_COMPACT_HEADER = '"# Tools\\n<tools>"'
_QWEN_HEADER = (
    '"# Tools\\n\\nYou may call one or more functions to assist with the user query.\\n\\nYou are provided with '
    'function signatures within <tools></tools> XML tags:\\n<tools>"'
)


def chat_template(preamble: str = "compact") -> str:
    """The policy's tool-capable chat template (Jinja source shipped with the package).

    ``preamble="compact"`` (the tiny policy: fewer prompt tokens) or ``"qwen"`` (Qwen2.5's own tool preamble, for
    Qwen checkpoints whose template has no tools); the tool-call format is the same.

    >>> "You may call one or more functions" in chat_template("qwen"), "To call a function" in chat_template()
    (True, True)
    """
    source = resources.files(__package__).joinpath("chat_template.jinja").read_text(encoding="utf-8")
    if preamble == "compact":
        return source
    if preamble != "qwen":
        raise ValueError(f"chat template preamble must be 'compact' or 'qwen', got {preamble!r}")
    if _COMPACT_HEADER not in source or _COMPACT_PREAMBLE not in source:
        raise RuntimeError("chat_template.jinja no longer holds the compact tools preamble")
    return source.replace(_COMPACT_HEADER, _QWEN_HEADER).replace(_COMPACT_PREAMBLE, _QWEN_PREAMBLE)


def builtin_tokenizer_corpus(num_items: int = 6000, seed: int = 0, extra_texts: Iterable[str] = (),
                             extra_repeats: int = 50, compare_scratchpad: str = "sign") -> Iterator[str]:
    """Texts that the tokenizer is trained on when no corpus is given: base-corpus conversations, rendered.

    Rendering through the chat template means merges cover the tools preamble, JSON schemas, tags and the
    words of prompts and answers exactly as the policy will see them. ``extra_texts`` (the real tools' system
    prompts: no benchmark questions) are added ``extra_repeats`` times each, as often as a frequent prompt,
    so tool and argument names become single tokens. ``compare_scratchpad`` is the base corpus's form of the
    comparison items (``base_model.compare_scratchpad``), so their marks get merges as the base will see them.

    >>> texts = list(builtin_tokenizer_corpus(3, extra_texts=["point1.detect_one"], extra_repeats=2))
    >>> len(texts), texts[-1]
    (5, 'point1.detect_one')
    """
    from transformers.utils.chat_template_utils import render_jinja_template

    from .base_corpus import BaseCorpus

    template = chat_template()
    for item in BaseCorpus(seed=seed, compare_scratchpad=compare_scratchpad).items(num_items):
        rendered, _ = render_jinja_template([item.messages], tools=item.tools, chat_template=template)
        yield rendered[0]
    for text in extra_texts:
        for _ in range(extra_repeats):
            yield text


def train_tokenizer(
    texts: Iterable[str] | None = None,
    vocab_size: int = 2560,
    min_frequency: int = 2,
    model_max_length: int = 1024,
):
    """Train the byte-level BPE on ``texts`` (default: :func:`builtin_tokenizer_corpus`) and wrap it for transformers.

    Returns a ``PreTrainedTokenizerFast`` with the chat template and response template set, pad ``<|endoftext|>``
    and eos ``<|im_end|>``.
    """
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers

    if texts is None:
        texts = builtin_tokenizer_corpus()
    # The tags are appended after training as non-special added tokens (a trainer special token stays in the
    # skip set); they are blanked from the training text so no merges are spent on their pieces.
    reserved = len(SPECIAL_TOKENS) + len(TAG_TOKENS) + len(CALL_TOKENS)
    if vocab_size <= 256 + reserved:
        raise ValueError(f"vocab_size must exceed {256 + reserved} (bytes + added tokens), got {vocab_size}")
    tokenizer = Tokenizer(models.BPE())
    tokenizer.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(_SPLIT_PATTERN), behavior="isolated", invert=False),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    tokenizer.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size - len(TAG_TOKENS) - len(CALL_TOKENS),
        min_frequency=min_frequency,
        special_tokens=list(SPECIAL_TOKENS),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tokenizer.train_from_iterator(_without_tags(texts), trainer=trainer)
    return wrap_tokenizer(tokenizer, model_max_length=model_max_length)


def _without_tags(texts: Iterable[str]) -> Iterator[str]:
    for text in texts:
        for tag in TAG_TOKENS:
            text = text.replace(tag, " ")
        for piece in CALL_TOKENS:  # a line break, so the name after it is learnt as it will be split: no leading space
            text = text.replace(piece, "\n")
        yield text


def wrap_tokenizer(tokenizer, model_max_length: int = 1024):
    """Wrap a ``tokenizers.Tokenizer`` holding our added tokens as a ``PreTrainedTokenizerFast``."""
    from tokenizers import AddedToken
    from transformers import PreTrainedTokenizerFast

    fast = PreTrainedTokenizerFast(
        tokenizer_object=tokenizer,
        bos_token=None,
        eos_token=IM_END,
        pad_token=PAD_TOKEN,
        model_max_length=model_max_length,
        padding_side="right",
        clean_up_tokenization_spaces=False,
    )
    fast.add_special_tokens(
        {"additional_special_tokens": [t for t in SPECIAL_TOKENS if t not in (IM_END, PAD_TOKEN)]}
    )
    fast.add_tokens([AddedToken(tag, special=False, normalized=False) for tag in TAG_TOKENS + CALL_TOKENS])
    fast.chat_template = chat_template()
    fast.response_template = RESPONSE_TEMPLATE
    set_control_tokens(fast)
    return fast


def set_control_tokens(tokenizer) -> None:
    """Keep :data:`CALL_TOKENS` out of the tokenizer's chat control tokens (``tokenizer.chat_control_tokens``).

    By default transformers counts every added token that its chat template spells as a control token, and its
    response parser (trl's GRPO tool loop) then defuses any control token's spelling inside other tokens' text.
    ``", "arguments": `` is in the template, so ``", "arguments": {"`` (one token) lost its meaning and no tool call
    parsed. The call pieces are ordinary text: only the tags and the special tokens are control tokens.
    """
    if getattr(tokenizer, "chat_control_tokens", None) is not None or not hasattr(tokenizer, "_get_control_tokens"):
        return
    added = {token.content for token in tokenizer.added_tokens_decoder.values()}
    if not set(CALL_TOKENS) & added:
        return
    templates = tokenizer.chat_template
    templates = list(templates.values()) if isinstance(templates, dict) else [templates or ""]
    tokenizer.chat_control_tokens = sorted({token for template in templates
                                            for token in tokenizer._get_control_tokens(template)} - set(CALL_TOKENS))


def special_token_ids(tokenizer) -> dict[str, int]:
    """Ids of every added token by name; raises naming the token a tokenizer lacks."""
    ids = {}
    for token in SPECIAL_TOKENS + TAG_TOKENS + CALL_TOKENS:
        token_id = tokenizer.convert_tokens_to_ids(token)
        if token_id is None or token_id == tokenizer.unk_token_id:
            raise ValueError(f"tokenizer has no id for required token {token!r}")
        ids[token] = token_id
    return ids
