import copy
import socket

import pytest
import torch

from spacetools.policy import (
    count_parameters,
    encode_conversations,
    freeze_vision_tower,
    load_policy,
    special_token_ids,
)

from .helpers import image_conversation, make_image


def batch_with_images(processor, size=4):
    conversations = [image_conversation(make_image(size=112 + 8 * (k % 3), colour=(40 * k, 90, 200)),
                                        answer=f"<think>k={k}</think>\n<answer>{k}</answer>") for k in range(size)]
    return encode_conversations(processor, conversations, add_generation_prompt=False, padding_side="right")


def test_config_wiring(tiny_policy, tiny_config):
    model, processor = tiny_policy
    ids = special_token_ids(processor.tokenizer)
    config = model.config
    assert config.image_token_id == ids["<|image_pad|>"] == processor.image_token_id
    assert config.vision_start_token_id == ids["<|vision_start|>"]
    assert config.text_config.rope_parameters["mrope_section"] == tiny_config.mrope_section
    assert config.vision_config.out_hidden_size == tiny_config.hidden_size
    assert config.text_config.vocab_size % 64 == 0 and config.text_config.vocab_size >= len(processor.tokenizer)
    assert model.generation_config.pad_token_id == ids["<|endoftext|>"]
    assert ids["<|im_end|>"] in model.generation_config.eos_token_id
    assert model.generation_config.bos_token_id is not None
    assert getattr(processor, "video_processor", None) is None


def test_processor_budget_for_112_to_128_px(tiny_policy):
    _, processor = tiny_policy
    for size in (112, 120, 128):
        out = processor(text=["<|vision_start|><|image_pad|><|vision_end|>"], images=[make_image(size)],
                        return_tensors="pt")
        assert out["image_grid_thw"].tolist() == [[1, 8, 8]]  # 128 px is resized down to 112 -> 16 tokens
        assert int(out["mm_token_type_ids"].sum()) == 16


def test_forward_backward_on_a_batch_with_images(tiny_policy):
    model, processor = tiny_policy
    model = copy.deepcopy(model).train()
    batch = batch_with_images(processor)
    labels = batch["input_ids"].masked_fill(batch["attention_mask"] == 0, -100)
    out = model(**batch, labels=labels)
    assert out.logits.shape[:2] == batch["input_ids"].shape
    assert torch.isfinite(out.loss) and out.loss.item() > 1.0
    out.loss.backward()
    assert model.model.visual.patch_embed.proj.weight.grad.abs().sum() > 0
    assert model.model.language_model.layers[0].self_attn.q_proj.weight.grad.abs().sum() > 0


def test_freeze_vision_tower_leaves_only_the_llm_trainable(tiny_policy):
    model, processor = tiny_policy
    model = copy.deepcopy(model).train()
    total = count_parameters(model)
    frozen = freeze_vision_tower(model)
    assert frozen == sum(p.numel() for p in model.model.visual.parameters())
    assert count_parameters(model, trainable_only=True) == total - frozen
    assert not any(p.requires_grad for p in model.model.visual.merger.parameters())
    batch = batch_with_images(processor, size=2)
    model(**batch, labels=batch["input_ids"]).loss.backward()
    assert all(p.grad is None for p in model.model.visual.parameters())
    assert model.lm_head.weight.grad is not None


def test_mrope_positions_are_three_dimensional_for_image_tokens(tiny_policy):
    model, processor = tiny_policy
    batch = encode_conversations(processor, [image_conversation(make_image())])
    assert "mm_token_type_ids" in batch
    seen = {}
    hook = model.model.language_model.register_forward_pre_hook(
        lambda module, args, kwargs: seen.update(position_ids=kwargs.get("position_ids")), with_kwargs=True)
    try:
        model.model.rope_deltas = None
        model(**batch)
        positions = seen["position_ids"]
        image = batch["input_ids"][0] == model.config.image_token_id
        assert positions.shape == (3, 1, batch["input_ids"].shape[1])
        temporal, height, width = positions[:, 0, image]
        assert temporal.unique().numel() == 1  # one frame
        assert height.unique().numel() == 4 and width.unique().numel() == 4  # a 4x4 grid of merged patches
        text_after = positions[:, 0, -3:]
        assert torch.equal(text_after[0], text_after[1]) and torch.equal(text_after[1], text_after[2])
        # Without mm_token_type_ids the model silently falls back to 1-D positions: guard against that.
        without = {k: v for k, v in batch.items() if k != "mm_token_type_ids"}
        model.model.rope_deltas = None
        model(**without)
        assert seen["position_ids"] is None
    finally:
        hook.remove()
        model.model.rope_deltas = None


@pytest.fixture
def no_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


def test_save_load_round_trip_gives_identical_logits_without_network(tiny_policy, saved_policy_dir, no_network):
    model, processor = tiny_policy
    loaded, loaded_processor = load_policy(saved_policy_dir)
    assert type(loaded_processor).__name__ == "ImageOnlyQwen2_5_VLProcessor"
    batch = batch_with_images(processor, size=3)
    reloaded_batch = batch_with_images(loaded_processor, size=3)
    for key in batch:
        assert torch.equal(batch[key], reloaded_batch[key]), key
    with torch.no_grad():
        assert torch.equal(model(**batch).logits, loaded(**reloaded_batch).logits)
    assert loaded.generation_config.eos_token_id == model.generation_config.eos_token_id
    assert loaded_processor.tokenizer.response_template is not None


def test_config_json_changes_with_the_weights_and_only_with_them(tiny_policy, tmp_path):
    # the workflow names a checkpoint by its config.json; Snakemake reruns what follows only if that file's checksum
    # moves, so a retrained model of the same architecture must write another config.json
    import hashlib
    import json

    from spacetools.policy import save_policy
    from spacetools.policy.modeling_policy import WEIGHTS_DIGEST_KEY

    model, processor = tiny_policy
    model = copy.deepcopy(model)

    def config_digest(directory):
        save_policy(model, processor, directory)
        text = (directory / "config.json").read_text()
        weights = hashlib.sha256((directory / "model.safetensors").read_bytes()).hexdigest()
        assert json.loads(text)[WEIGHTS_DIGEST_KEY] == weights
        return hashlib.sha256(text.encode()).hexdigest()

    first, same = config_digest(tmp_path / "a"), config_digest(tmp_path / "b")
    with torch.no_grad():
        next(model.parameters()).add_(1e-3)
    assert first == same != config_digest(tmp_path / "c")
    reloaded, _ = load_policy(tmp_path / "c")  # the extra key loads as a plain attribute
    assert getattr(reloaded.config, WEIGHTS_DIGEST_KEY) == json.loads((tmp_path / "c" / "config.json").read_text())[
        WEIGHTS_DIGEST_KEY]


def test_load_policy_reports_a_missing_directory(tmp_path):
    with pytest.raises((OSError, FileNotFoundError)):
        load_policy(tmp_path / "absent", local_files_only=True)


def test_checkpoint_without_a_tool_template_gets_the_qwen_tool_template(saved_policy_dir, tmp_path, no_network):
    import shutil

    from trl.chat_template_utils import qwen2_5_vl_chat_template, supports_tool_calling

    from spacetools.policy import chat_template

    directory = tmp_path / "qwen-like"
    shutil.copytree(saved_policy_dir, directory)
    (directory / "chat_template.jinja").write_text(qwen2_5_vl_chat_template)  # as Qwen2.5-VL ships: no tools
    _, processor = load_policy(directory)
    assert processor.chat_template == processor.tokenizer.chat_template == chat_template("qwen")
    assert supports_tool_calling(processor)
