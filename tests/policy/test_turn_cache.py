"""Cross-turn KV reuse: a later turn computes only its new tokens and samples exactly what a full prefill does."""

import copy

import pytest
import torch
from transformers import LogitsProcessorList

from spacetools.policy.generation import encode_conversations, generate_tokens
from spacetools.policy.turn_cache import TurnCache
from spacetools.train.rollout import GumbelSampler

from .helpers import make_image

SYSTEM = {"role": "system", "content": "Answer spatial questions; call tools as the examples show. " * 8}


def _first_turn(k: int, colour=None) -> list[dict]:
    image = make_image(size=56 + 28 * (k % 2), colour=colour or (40 * k, 90, 160))
    return [SYSTEM, {"role": "user", "content": [{"type": "image", "image": image},
                                                 {"type": "text", "text": f"Is object {k} left of the bin?"}]}]


def _second_turn(conversation: list[dict], k: int) -> list[dict]:
    """The first turn, a reply with a tool call, and the tool's output (with an image on even ``k``)."""
    output = [{"type": "text", "text": f"Detected object {k} at (0.{k}1, 0.52)."}]
    if k % 2 == 0:
        output.append({"type": "image", "image": make_image(size=56, colour=(200, 20 * k, 30))})
    reply = ('<think>I point at it.</think>\n<tool_call>\n{"name": "point1.detect_one", "arguments": '
             f'{{"image": 0, "obj_name": "object {k}"}}}}\n</tool_call>')
    return conversation + [{"role": "assistant", "content": reply},
                           {"role": "tool", "name": "point1.detect_one", "content": output}]


def _sample(model, processor, inputs, turn_cache=None, cache="static", steps=16):
    sampler = GumbelSampler(seeds=range(len(inputs["input_ids"])), temperature=1.0)
    return generate_tokens(model, dict(inputs), steps, cache=cache, turn_cache=turn_cache, min_new_tokens=steps,
                           do_sample=False, pad_token_id=processor.tokenizer.pad_token_id,
                           logits_processor=LogitsProcessorList([sampler]))


@pytest.fixture
def model_and_prefills(tiny_policy):
    """A copy of the tiny policy and the ``input_ids`` shapes its forwards receive."""
    model, processor = tiny_policy
    model = copy.deepcopy(model).eval()
    shapes = []
    hook = model.register_forward_pre_hook(
        lambda module, args, kwargs: shapes.append(tuple(kwargs["input_ids"].shape)), with_kwargs=True)
    yield model, processor, shapes
    hook.remove()


@pytest.mark.parametrize("cache", ["static", "dynamic"])
def test_a_later_turn_prefills_only_its_new_tokens_and_samples_as_a_full_prefill(model_and_prefills, cache):
    """Second turns (tool outputs with and without images) and a new first turn in one batch: the prefill covers
    only what no stored row holds, and the sampled tokens equal the full prefill's."""
    model, processor, shapes = model_and_prefills
    first = [_first_turn(k) for k in range(4)]
    turn_cache = TurnCache()
    _sample(model, processor, encode_conversations(processor, first), turn_cache, cache, steps=8)
    assert len(turn_cache.rows) == 4 and turn_cache.nbytes > 0

    batch = [_second_turn(c, k) for k, c in enumerate(first)] + [_first_turn(9)]
    inputs = encode_conversations(processor, batch)
    plan = turn_cache.plan(model, inputs)
    encoded = encode_conversations(processor, first)
    prompts = [ids[mask.bool()] for ids, mask in zip(encoded["input_ids"], encoded["attention_mask"])]
    # each second turn continues its own first turn (the longest shared prefix; the reuse may stop a few tokens
    # short where that narrows the batch), and the new conversation reuses the system prompt
    for k, prompt in enumerate(prompts):
        assert torch.equal(plan.sources[k].ids[:len(prompt)], prompt)
        assert len(prompt) - 8 <= plan.reused[k] <= len(prompt)
    assert plan.superseded == plan.sources[:4]
    assert 32 <= plan.reused[4] < min(len(p) for p in prompts) and plan.sources[4] is not None

    shapes.clear()
    reused = _sample(model, processor, inputs, turn_cache, cache)
    width = shapes[0][1]
    assert width == max(len(r) - c for r, c in zip(plan.rows, plan.reused)) < inputs["input_ids"].shape[1] // 2
    full = _sample(model, processor, inputs, None, cache)
    assert len(set(full.flatten().tolist())) > 20  # sampled tokens: a difference would show
    assert torch.equal(reused, full)
    # the second turns superseded their first turns; the first-turn rows of the other conversation stay
    assert len(turn_cache.rows) == 4 + 5 - 4


def test_equal_tokens_over_a_different_image_are_not_reused(model_and_prefills):
    """Image tokens are alike whatever the pixels: a reuse stops where the images differ."""
    model, processor, _ = model_and_prefills
    turn_cache = TurnCache()
    _sample(model, processor, encode_conversations(processor, [_first_turn(2, colour=(10, 200, 10))]), turn_cache)
    inputs = encode_conversations(processor, [_first_turn(2, colour=(200, 10, 10))])  # same tokens, other pixels
    plan = turn_cache.plan(model, inputs)
    first_image = int(inputs["mm_token_type_ids"][0].nonzero()[0])
    assert plan.reused == [first_image]
    assert torch.equal(_sample(model, processor, inputs, turn_cache), _sample(model, processor, inputs))


def test_an_optimiser_step_forgets_the_stored_rows(model_and_prefills):
    model, processor, _ = model_and_prefills
    turn_cache = TurnCache()
    inputs = encode_conversations(processor, [_first_turn(k) for k in range(2)])
    _sample(model, processor, inputs, turn_cache, steps=4)
    assert any(turn_cache.plan(model, inputs).reused)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    model(**inputs).logits.float().mean().backward()
    optimizer.step()
    assert not any(turn_cache.plan(model, inputs).reused) and turn_cache.rows == []


def test_the_stored_rows_stay_within_the_byte_budget(model_and_prefills):
    model, processor, _ = model_and_prefills
    inputs = encode_conversations(processor, [_first_turn(k) for k in range(4)])
    one_row = TurnCache()
    _sample(model, processor, inputs, one_row, steps=4)
    budget = max(row.nbytes for row in one_row.rows) + 1
    turn_cache = TurnCache(max_bytes=budget)
    _sample(model, processor, inputs, turn_cache, steps=4)
    assert len(turn_cache.rows) == 1 and turn_cache.nbytes <= budget


def test_rows_that_stop_leave_the_batch_and_the_tokens_stay_the_same(model_and_prefills):
    """Every ``compact_every`` tokens the stopped rows drop out (the forwards' batch shrinks); each row's sampled
    tokens, up to its stop, equal one uncompacted call's."""
    model, processor, shapes = model_and_prefills
    inputs = encode_conversations(processor, [_first_turn(k) for k in range(6)])
    stops = list(range(100, 130))  # 3% of the vocabulary stops a row: rows end at different steps
    results = {}
    for compact in (8, 0):
        shapes.clear()
        sampler = GumbelSampler(seeds=range(6), temperature=1.0)
        tokens = generate_tokens(model, dict(inputs), 48, turn_cache=TurnCache(), compact_every=compact,
                                 do_sample=False, pad_token_id=processor.tokenizer.pad_token_id, eos_token_id=stops,
                                 logits_processor=LogitsProcessorList([sampler]))
        ends = [next((k + 1 for k, t in enumerate(row) if t in stops), len(row)) for row in tokens.tolist()]
        results[compact] = ([row[:end] for row, end in zip(tokens.tolist(), ends)], [s[0] for s in shapes], ends)
    (compacted, batches, ends), (plain, plain_batches, _) = results[8], results[0]
    assert compacted == plain
    assert len(set(ends)) > 2 and min(ends) < 16 < max(ends)  # rows stopped at different steps
    # only the compacted run's batch shrank (1: the system prompt's own forward)
    assert set(plain_batches) == {1, 6} and set(batches) - {1, 6}
