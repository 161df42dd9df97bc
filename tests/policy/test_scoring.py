"""Scoring at the target positions only: the same log-probabilities, entropies, loss and gradients as the full logits."""

import copy
import random

import pytest
import torch

from spacetools.policy.base_corpus import BaseCorpus, in_prompt_layout, random_image
from spacetools.policy.pretrain import collate, tokenize_item
from spacetools.policy.scoring import (
    causal_inputs,
    causal_lm_loss,
    keeps_target_positions,
    right_padding_mask_dropped,
    target_logprobs,
)


@pytest.fixture(scope="module")
def pictured_batch(tiny_policy):
    """A padded batch of a layout item (tools prompt, an image, two questions) and a bare item."""
    _, processor = tiny_policy
    tokenizer = processor.tokenizer
    items = list(BaseCorpus(seed=3, task_weights={"copy_names": 1, "compare": 1}).items(3))
    layout = in_prompt_layout(items[:2], "# Tools\n<tools>\npoint1.detect_one\n</tools>", random_image(random.Random(1)))
    examples = [tokenize_item(tokenizer, layout, max_length=1024, processor=processor),
                tokenize_item(tokenizer, items[2], max_length=1024)]
    return collate(examples, tokenizer.pad_token_id)


def _gradients(model):
    return {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}


def test_this_transformers_projects_only_the_kept_positions():
    assert keeps_target_positions()  # the fast path is the one the workflow takes


def test_target_positions_score_as_the_full_logits_do_with_images_padding_and_temperature(tiny_policy, pictured_batch):
    model = copy.deepcopy(tiny_policy[0]).eval()
    labels = pictured_batch["labels"]
    inputs = {k: v for k, v in pictured_batch.items() if k != "labels"}
    targets = labels != -100
    with torch.no_grad():
        full_logits = model(**inputs).logits[:, :-1].float() / 0.7
    reference = torch.log_softmax(full_logits, -1)
    expected = reference.gather(-1, inputs["input_ids"][:, 1:, None]).squeeze(-1)
    expected_entropy = -(reference.exp() * reference).sum(-1)
    scored_positions = targets[:, 1:]
    assert 0 < int(scored_positions.sum()) < scored_positions.numel() // 2  # most positions are context or padding
    for fast in (True, False):
        with torch.no_grad():
            scored, entropy = target_logprobs(model, inputs, targets, temperature=0.7, with_entropy=True, fast=fast)
        assert scored.shape == expected.shape
        assert torch.allclose(scored[scored_positions], expected[scored_positions], atol=1e-5)
        assert torch.allclose(entropy[scored_positions], expected_entropy[scored_positions], atol=1e-4)
        assert (scored[~scored_positions] == 0).all() and (entropy[~scored_positions] == 0).all()


def test_the_loss_and_its_gradients_match_the_models_own(tiny_policy, pictured_batch):
    model = copy.deepcopy(tiny_policy[0]).train()
    own = model(**pictured_batch).loss
    own.backward()
    own = own.detach()
    wanted = _gradients(model)
    model.zero_grad(set_to_none=True)
    loss = causal_lm_loss(model, pictured_batch)
    loss.backward()
    loss = loss.detach()
    got = _gradients(model)
    assert abs(loss.item() - own.item()) < 1e-5
    assert wanted.keys() == got.keys() and len(got) > 10
    for name, gradient in wanted.items():
        assert torch.allclose(got[name], gradient, atol=1e-6, rtol=1e-4), name


def test_a_batch_without_targets_gives_a_zero_loss(tiny_policy, pictured_batch):
    batch = dict(pictured_batch, labels=torch.full_like(pictured_batch["labels"], -100))
    assert causal_lm_loss(tiny_policy[0], batch).item() == 0.0


def test_a_right_padded_batch_scores_the_same_without_its_attention_mask(tiny_policy, pictured_batch):
    """Real positions' logits and every gradient equal the masked forward's; the pads' outputs alone may differ."""
    model = copy.deepcopy(tiny_policy[0]).train()
    inputs = {k: v for k, v in pictured_batch.items() if k != "labels"}
    real = inputs["attention_mask"].bool()
    assert not real.all() and "pixel_values" in inputs  # a padded row, and an image whose positions are M-RoPE's
    assert "attention_mask" not in causal_inputs(inputs)
    results = []
    for batch in (pictured_batch, causal_inputs(pictured_batch)):
        output = model(**batch)
        output.loss.backward()
        results.append((output.logits.detach(), output.loss.detach(), _gradients(model)))
        model.zero_grad(set_to_none=True)
    (masked, masked_loss, masked_grads), (causal, causal_loss, causal_grads) = results
    assert torch.allclose(causal[real], masked[real], atol=1e-5)
    assert abs(causal_loss.item() - masked_loss.item()) < 1e-6
    assert masked_grads.keys() == causal_grads.keys()
    for name, gradient in masked_grads.items():
        assert torch.allclose(causal_grads[name], gradient, atol=1e-6, rtol=1e-4), name


def test_a_left_padded_mask_is_kept(pictured_batch):
    mask = pictured_batch["attention_mask"].flip(-1)  # the pads first, as generation pads
    assert causal_inputs(dict(pictured_batch, attention_mask=mask))["attention_mask"] is mask


def test_the_hook_drops_the_mask_only_inside_its_block(tiny_policy, pictured_batch):
    model = copy.deepcopy(tiny_policy[0])
    seen = []
    recorder = model.register_forward_pre_hook(lambda module, args, kwargs: seen.append(sorted(kwargs)),
                                               with_kwargs=True)
    inputs = {k: v for k, v in pictured_batch.items() if k != "labels"}
    with torch.no_grad():
        with right_padding_mask_dropped(model):
            model(**inputs)
            model(**dict(inputs, attention_mask=inputs["attention_mask"].flip(-1)))
        model(**inputs)
    recorder.remove()
    assert ["attention_mask" in keys for keys in seen] == [False, True, True]
