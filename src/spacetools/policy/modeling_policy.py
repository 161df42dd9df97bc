"""Build, save, load and freeze the policy: a Qwen2.5-VL, random-init from a :class:`PolicyConfig` or pretrained.

Everything goes through ordinary HF directories: ``save_policy`` writes model + processor with
``save_pretrained`` and ``load_policy`` reads any such directory, or a hub id like
``Qwen/Qwen2.5-VL-3B-Instruct``, with the same calls (local paths never touch the network).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch
from transformers import GenerationConfig, Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration

from .configuration_policy import PolicyConfig
from .processing_policy import ImageOnlyQwen2_5_VLProcessor, build_processor
from .tokenization_policy import (
    IM_END,
    IMAGE_PAD,
    PAD_TOKEN,
    RESPONSE_TEMPLATE,
    VIDEO_PAD,
    VISION_END,
    VISION_START,
    chat_template,
    set_control_tokens,
    special_token_ids,
    train_tokenizer,
)


def _padded_vocab(num_tokens: int, multiple: int = 64) -> int:
    return -(-num_tokens // multiple) * multiple


def build_tiny_qwen2_5_vl(config: PolicyConfig, tokenizer) -> Qwen2_5_VLForConditionalGeneration:
    """A random-init ``Qwen2_5_VLForConditionalGeneration`` sized by ``config``, wired to ``tokenizer``'s ids.

    Derived settings: ``mrope_section`` sums to head_dim/2, the merger outputs the LM width
    (``out_hidden_size``), the last vision block has full attention, and bos/eos/pad (also in the
    generation config) are the tokenizer's, since Qwen's defaults lie outside a small vocabulary.
    """
    ids = special_token_ids(tokenizer)
    pad_id, eos_id = ids[PAD_TOKEN], ids[IM_END]
    text_config = {
        "vocab_size": _padded_vocab(len(tokenizer)),
        "hidden_size": config.hidden_size,
        "intermediate_size": config.intermediate_size,
        "num_hidden_layers": config.num_layers,
        "num_attention_heads": config.num_heads,
        "num_key_value_heads": config.num_kv_heads,
        "max_position_embeddings": max(config.max_length, 2048),
        "rope_parameters": {"rope_type": "default", "rope_theta": config.rope_theta,
                            "mrope_section": config.mrope_section},
        "bos_token_id": pad_id,
        "eos_token_id": eos_id,
        "pad_token_id": pad_id,
        "tie_word_embeddings": config.tie_word_embeddings,
        "initializer_range": config.initializer_range,
    }
    vision_config = {
        "depth": config.vision_depth,
        "hidden_size": config.vision_hidden_size,
        "intermediate_size": config.vision_hidden_size * 4,
        "num_heads": config.vision_num_heads,
        "patch_size": config.vision_patch_size,
        "spatial_merge_size": 2,
        "temporal_patch_size": 2,
        "out_hidden_size": config.hidden_size,
        "fullatt_block_indexes": [config.vision_depth - 1],
        "window_size": config.vision_patch_size * 8,
    }
    model_config = Qwen2_5_VLConfig(
        text_config=text_config,
        vision_config=vision_config,
        image_token_id=ids[IMAGE_PAD],
        video_token_id=ids[VIDEO_PAD],
        vision_start_token_id=ids[VISION_START],
        vision_end_token_id=ids[VISION_END],
        tie_word_embeddings=config.tie_word_embeddings,
        bos_token_id=pad_id,
        eos_token_id=eos_id,
        pad_token_id=pad_id,
        initializer_range=config.initializer_range,
    )
    torch.manual_seed(config.seed)
    model = Qwen2_5_VLForConditionalGeneration(model_config)
    if config.spaced_word_similarity:
        share_spaced_word_embeddings(model, tokenizer, config.spaced_word_similarity)
    if config.mimetic_attention:
        mimetic_attention_init(model, config.mimetic_attention)
    if config.previous_token_head:
        for head in range(config.previous_token_heads):
            previous_token_head_init(model, config.previous_token_head, head=head, offset=head + 1)
    if config.ordered_digits:
        ordered_digit_init(model, tokenizer, config.ordered_digits)
    model.generation_config = GenerationConfig(
        bos_token_id=pad_id, eos_token_id=[eos_id, pad_id], pad_token_id=pad_id, do_sample=False,
    )
    return model.to(getattr(torch, config.dtype))


@torch.no_grad()
def share_spaced_word_embeddings(model, tokenizer, similarity: float = 0.8, space_prefix: str = "\u0120") -> int:
    """Re-initialise each spaced word token (``Ġred``) as ``√s · e(red) + √(1-s) · v``, ``v`` one shared vector.

    ``s`` is ``similarity``; the norms stay those of the init. Returns the number of tokens re-initialised (spaced
    tokens whose bare form is in the vocabulary).

    >>> from spacetools.policy.testing import tiny_policy
    >>> model, processor = tiny_policy()
    >>> share_spaced_word_embeddings(model, processor.tokenizer) > 50
    True
    """
    import math

    vocab = tokenizer.get_vocab()
    weight = model.get_input_embeddings().weight
    std = float(weight.std())
    generator = torch.Generator().manual_seed(int(weight.shape[1]))
    space = torch.randn(weight.shape[1], generator=generator) * std
    pairs = [(index, vocab[token[1:]]) for token, index in vocab.items()
             if token.startswith(space_prefix) and token[1:].isalpha() and token[1:] in vocab]
    spaced, bare = (torch.tensor(ids) for ids in zip(*pairs)) if pairs else (torch.tensor([]), torch.tensor([]))
    if pairs:
        weight[spaced] = math.sqrt(similarity) * weight[bare] + math.sqrt(1 - similarity) * space.to(weight.dtype)
    return len(pairs)


@torch.no_grad()
def ordered_digit_init(model, tokenizer, share: float = 0.3) -> torch.Tensor:
    """Re-initialise digit ``d``'s embedding as ``√(1-s) · e(d) + √s · ((d - 4.5) / 4.5) · |e| · u``, ``u`` one
    random unit direction and ``s`` the ``share``: the digits lie in value order along ``u``.

    Returns ``u``. Norms stay about those of the init (the 0 and 9 ends keep them; the middle digits are shorter).

    >>> from spacetools.policy.testing import tiny_policy
    >>> model, processor = tiny_policy()
    >>> u = ordered_digit_init(model, processor.tokenizer, 0.5)
    >>> ids = processor.tokenizer.convert_tokens_to_ids(list("0123456789"))
    >>> values = (model.get_input_embeddings().weight[ids] @ u).tolist()
    >>> values == sorted(values)
    True
    """
    import math

    ids = tokenizer.convert_tokens_to_ids(list("0123456789"))
    if any(i is None or i == tokenizer.unk_token_id for i in ids):
        raise ValueError("ordered_digits needs every digit as a token of its own")
    weight = model.get_input_embeddings().weight
    generator = torch.Generator().manual_seed(int(weight.shape[1]) + 1)
    direction = torch.randn(weight.shape[1], generator=generator)
    direction = (direction / direction.norm()).to(weight.dtype)
    norm = float(weight[ids].norm(dim=1).mean())
    values = (torch.arange(10, dtype=weight.dtype) - 4.5) / 4.5
    # the random parts, minus their own component along u, so the order is exact
    random_part = weight[ids] - torch.outer(weight[ids] @ direction, direction)
    weight[ids] = math.sqrt(1 - share) * random_part + math.sqrt(share) * norm * torch.outer(values, direction)
    return direction


@torch.no_grad()
def mimetic_attention_init(model, share: float = 0.7) -> int:
    """Mix each text layer's ``k_proj`` with its ``q_proj`` and ``o_proj`` with ``v_proj``'s transpose (``share``).

    Norms are kept (``√(1-share) · random + √share · mimic``). With grouped key/value heads, a key head mimics the
    first query head of its group and every query head's output slice the transpose of its group's value head.
    Returns the number of layers changed.

    >>> from spacetools.policy.testing import TINY_POLICY, tiny_policy
    >>> _, processor = tiny_policy()
    >>> for kv_heads in (TINY_POLICY["num_heads"], 1):  # full and grouped key/value heads
    ...     config = PolicyConfig(**{**TINY_POLICY, "num_kv_heads": kv_heads}, mimetic_attention=0.7)
    ...     attention = build_tiny_qwen2_5_vl(config, processor.tokenizer).model.language_model.layers[0].self_attn
    ...     head = attention.head_dim
    ...     product = attention.o_proj.weight[:, :head] @ attention.v_proj.weight[:head]  # head 0 passes on ...
    ...     print(bool(torch.diagonal(product).mean() > 3 * product.std()))  # ... what it attends to, not noise
    True
    True
    """
    import math

    keep, mimic = math.sqrt(1 - share), math.sqrt(share)
    changed = 0
    for layer in model.model.language_model.layers:
        attention = layer.self_attn
        q, k, v, o = (getattr(attention, f"{name}_proj").weight for name in "qkvo")
        head = attention.head_dim
        heads, kv_heads = q.shape[0] // head, k.shape[0] // head
        if heads % kv_heads or v.shape[0] != k.shape[0] or o.shape[1] != q.shape[0]:
            continue
        group = heads // kv_heads
        first_of_group = q.view(kv_heads, group, head, -1)[:, 0].reshape_as(k)
        k.copy_(keep * k + mimic * first_of_group)
        o_heads = o.view(o.shape[0], kv_heads, group, head)
        o_heads.copy_(keep * o_heads + mimic * v.T.reshape(o.shape[0], kv_heads, 1, head))
        changed += 1
    return changed


@torch.no_grad()
def previous_token_head_init(model, strength: float = 10.0, pairs: int = 3, layer: int = 0, head: int = 0,
                             offset: int = 1) -> None:
    """Make one attention head of ``layer`` attend to the previous token (``offset`` tokens back) from step 0.

    Copying a multi-token span in order (a made-up tool name, a random word) needs an induction circuit: a head
    that writes each token's predecessor into its residual, and a later head that matches the current token
    against those predecessors and copies the token that followed. Mimetic attention gives the second; this gives
    the first. With rotary positions the score between a query at ``m`` and a key at ``n`` is
    ``q · R((n - m)θ) k``, so constant ``q`` and ``k = R(offset θ) q`` (the ``q_proj``/``k_proj`` biases, on the
    ``pairs`` fastest rotary frequencies, at ``strength``) peak at ``n = m - offset``; the head's weights are scaled
    down so its tokens' content hardly moves that. Its values and output projection are left as they are (mimetic
    or random).

    >>> from spacetools.policy.testing import TINY_POLICY, tiny_policy
    >>> _, processor = tiny_policy()
    >>> model = build_tiny_qwen2_5_vl(PolicyConfig(**TINY_POLICY, previous_token_head=10.0), processor.tokenizer)
    >>> model.set_attn_implementation("eager")
    >>> ids = torch.randint(16, 1000, (1, 200), generator=torch.Generator().manual_seed(0))
    >>> with torch.no_grad():
    ...     weights = model(input_ids=ids, output_attentions=True).attentions[0][0, 0]  # layer 0, head 0
    >>> bool((weights[1:].argmax(-1) == torch.arange(199)).all()), round(float(weights[1:].diagonal().mean()), 2)
    (True, 1.0)
    >>> model = build_tiny_qwen2_5_vl(PolicyConfig(**TINY_POLICY, previous_token_head=10.0, previous_token_heads=2),
    ...                               processor.tokenizer)
    >>> model.set_attn_implementation("eager")
    >>> with torch.no_grad():
    ...     weights = model(input_ids=ids, output_attentions=True).attentions[0][0, 1]  # head 1: two tokens back
    >>> bool((weights[2:].argmax(-1) == torch.arange(198)).all()), round(float(weights[2:].diagonal().mean()), 2)
    (True, 1.0)
    """
    attention = model.model.language_model.layers[layer].self_attn
    size = attention.head_dim
    heads, kv_heads = attention.q_proj.weight.shape[0] // size, attention.k_proj.weight.shape[0] // size
    theta = model.model.language_model.rotary_emb.inv_freq[:pairs].to(attention.q_proj.weight.dtype)
    q_rows = slice(head * size, (head + 1) * size)
    kv_head = head // (heads // kv_heads)
    k_rows = slice(kv_head * size, (kv_head + 1) * size)
    attention.q_proj.weight[q_rows] *= 0.1
    attention.k_proj.weight[k_rows] *= 0.1
    q_bias, k_bias = torch.zeros(size), torch.zeros(size)
    half = size // 2
    q_bias[:pairs] = strength  # rotate_half pairs dimension i with i + size/2
    k_bias[:pairs] = strength * torch.cos(offset * theta)
    k_bias[half:half + pairs] = strength * torch.sin(offset * theta)
    attention.q_proj.bias[q_rows] = q_bias
    attention.k_proj.bias[k_rows] = k_bias


def build_policy(config: PolicyConfig | None = None, tokenizer=None, corpus=None):
    """(model, processor) for ``config``: loaded if ``config.pretrained`` is set, else tokenizer trained + random init.

    ``tokenizer`` (optional) skips training one; ``corpus`` (iterable of strings) replaces the built-in corpus.
    """
    config = config or PolicyConfig()
    if config.pretrained:
        return load_policy(config.pretrained, dtype=config.dtype)
    if tokenizer is None:
        tokenizer = train_tokenizer(corpus, vocab_size=config.vocab_size, model_max_length=config.max_length)
    processor = build_processor(tokenizer, config.min_pixels, config.max_pixels, config.vision_patch_size)
    return build_tiny_qwen2_5_vl(config, tokenizer), processor


#: The key of ``config.json`` that holds the digest of the checkpoint's weights (:func:`save_policy`).
WEIGHTS_DIGEST_KEY = "spacetools_weights_sha256"


def save_policy(model, processor, directory: str | os.PathLike) -> Path:
    """Write ``model`` and ``processor`` to ``directory`` as an ordinary HF checkpoint (safetensors).

    ``config.json`` also records the sha256 of the weight files (:data:`WEIGHTS_DIGEST_KEY`). The workflow's rules
    name a checkpoint by its ``config.json``, and Snakemake reruns a rule only when a small input's checksum moved:
    without the digest, a retrained model (same architecture, same config) left everything after it as it was.
    """
    from ..io import write_text_atomic

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(directory)
    processor.save_pretrained(directory)
    digest = hashlib.sha256()
    for weights in sorted(directory.glob("*.safetensors")):
        with weights.open("rb") as handle:
            for block in iter(lambda: handle.read(1 << 24), b""):
                digest.update(block)
    config_path = directory / "config.json"
    config = json.loads(config_path.read_text())
    config[WEIGHTS_DIGEST_KEY] = digest.hexdigest()
    write_text_atomic(config_path, json.dumps(config, indent=2, sort_keys=True) + "\n")
    return directory


def load_policy(path_or_id: str | os.PathLike, dtype: str | torch.dtype = "float32", device: str | None = None,
                local_files_only: bool | None = None):
    """(model, processor) from a checkpoint directory or hub id, through the one code path every policy uses.

    A path that exists on disk is read with ``local_files_only=True`` (no network is attempted); a hub id is
    resolved by ``from_pretrained`` (honouring ``HF_HUB_OFFLINE``).
    """
    path_or_id = str(path_or_id)
    is_directory = os.path.isdir(path_or_id)
    if not is_directory and _looks_like_path(path_or_id):
        raise FileNotFoundError(f"policy checkpoint directory {path_or_id!r} does not exist")
    if local_files_only is None:
        local_files_only = is_directory
    torch_dtype = getattr(torch, dtype) if isinstance(dtype, str) else dtype
    model = Qwen2_5_VLForConditionalGeneration.from_pretrained(
        path_or_id, dtype=torch_dtype, local_files_only=local_files_only,
    )
    processor = ImageOnlyQwen2_5_VLProcessor.from_pretrained(path_or_id, local_files_only=local_files_only)
    tokenizer = processor.tokenizer
    if "tool_call" not in (tokenizer.chat_template or ""):
        # Qwen2.5-VL ships a template without tools (trl's GRPO then refuses tools); ours has Qwen's own tool
        # preamble and format, plus generation markers, so the checkpoint sees the text it was tuned on.
        tokenizer.chat_template = processor.chat_template = chat_template(preamble="qwen")
    if getattr(tokenizer, "response_template", None) is None:
        tokenizer.response_template = RESPONSE_TEMPLATE  # same Hermes tool format, same parser
    set_control_tokens(tokenizer)  # a checkpoint saved before the call pieces' tokens were kept out of them
    if device is not None:
        model = model.to(device)
    model.eval()
    return model, processor


def _looks_like_path(name: str) -> bool:
    """A filesystem path rather than a hub id (``org/name``).

    >>> _looks_like_path("Qwen/Qwen2.5-VL-3B-Instruct"), _looks_like_path("/tmp/policy"), _looks_like_path("./p")
    (False, True, True)
    """
    return os.path.isabs(name) or name.startswith((".", "~")) or name.count("/") > 1 or os.sep != "/" and os.sep in name


def freeze_vision_tower(model) -> int:
    """Freeze the vision encoder and its merger (projector) for LLM-only training, as in the paper.

    Returns the number of parameters frozen.
    """
    visual = model.model.visual
    frozen = 0
    for parameter in visual.parameters():
        parameter.requires_grad_(False)
        frozen += parameter.numel()
    return frozen


def count_parameters(model, trainable_only: bool = False) -> int:
    """Number of (unique, so tied embeddings count once) parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
