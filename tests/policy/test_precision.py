"""Mixed precision of training forwards: bfloat16 autocast trains the policy as float32 does, and configs name the key."""

import copy
import random

import pytest
import torch

from spacetools.config import ConfigError, validate_profile
from spacetools.policy.base_config import BaseModelConfig
from spacetools.policy.base_corpus import BaseCorpus, in_prompt_layout, random_image
from spacetools.policy.precision import autocast, autocast_dtype, describe, native_bfloat16
from spacetools.policy.pretrain import collate, tokenize_item, train_step
from spacetools.policy.scoring import causal_lm_loss


@pytest.fixture(scope="module")
def pictured_batch(tiny_policy):
    """A padded batch: a layout item (tools prompt, an image, questions) and two bare items."""
    _, processor = tiny_policy
    tokenizer = processor.tokenizer
    items = list(BaseCorpus(seed=5, task_weights={"copy_names": 1, "compare": 1}).items(4))
    layout = in_prompt_layout(items[:2], "# Tools\n<tools>\npoint1.detect_one\n</tools>", random_image(random.Random(2)))
    examples = [tokenize_item(tokenizer, layout, max_length=1024, processor=processor)]
    examples += [tokenize_item(tokenizer, item, max_length=1024) for item in items[2:]]
    return collate(examples, tokenizer.pad_token_id)


def _loss_and_gradient(model, batch, precision):
    model.zero_grad(set_to_none=True)
    with autocast(model, precision):
        loss = causal_lm_loss(model, batch)
    loss.backward()
    gradient = torch.cat([p.grad.flatten().double() for p in model.parameters() if p.grad is not None])
    dtypes = {p.grad.dtype for p in model.parameters() if p.grad is not None}
    return float(loss.detach()), gradient, dtypes


def test_bfloat16_autocast_gives_the_float32_loss_and_gradient_direction(tiny_policy, pictured_batch):
    model = copy.deepcopy(tiny_policy[0]).train()
    seen = []
    hook = model.model.language_model.layers[0].mlp.down_proj.register_forward_hook(
        lambda module, args, output: seen.append(output.dtype))
    loss32, grad32, _ = _loss_and_gradient(model, pictured_batch, "none")
    loss16, grad16, grad_dtypes = _loss_and_gradient(model, pictured_batch, "bfloat16")
    hook.remove()
    assert seen == [torch.float32, torch.bfloat16]  # the products ran in bfloat16 under autocast only
    assert grad_dtypes == {torch.float32} and {p.dtype for p in model.parameters()} == {torch.float32}
    assert loss16 == pytest.approx(loss32, rel=0.02)
    assert float(torch.nn.functional.cosine_similarity(grad32, grad16, dim=0)) > 0.98


def test_a_bfloat16_base_step_lowers_the_loss_of_its_batch(tiny_policy, pictured_batch):
    model = copy.deepcopy(tiny_policy[0])
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = [train_step(model, optimizer, pictured_batch, precision="bfloat16") for _ in range(8)]
    assert losses[-1] < losses[0] * 0.9, losses


def test_autocast_names_resolve_and_a_bad_one_names_the_key():
    assert autocast_dtype("none") is None and autocast_dtype("bfloat16") is torch.bfloat16
    assert autocast_dtype("auto") == (torch.bfloat16 if native_bfloat16("cpu") else None)
    assert describe("none") == "float32" and describe("bfloat16") == "bfloat16 autocast"
    with pytest.raises(ValueError, match="autocast must be one of none, bfloat16, auto"):
        autocast_dtype("float16")
    with pytest.raises(ValueError, match="base_model config key 'autocast'"):
        BaseModelConfig.from_dict({"autocast": "fp16"})
    with pytest.raises(ConfigError, match=r"sft\.autocast"):
        validate_profile({"profile": "x", "sft": {"samples": 1, "batch_size": 1, "learning_rate": 1e-3, "epochs": 1,
                                                  "autocast": "fp16"}})
