import copy
import json

import pytest
import torch
from trl.chat_template_utils import parse_response

from spacetools.policy import encode_conversations, generate, measure_generation_throughput
from spacetools.policy.base_corpus import TOY_TOOLS, format_is_valid
from spacetools.policy.pretrain import IGNORE_INDEX

from .helpers import image_conversation, make_image

TOOL_REPLY = '<think>look it up</think>\n<tool_call>\n{"name": "define", "arguments": {"word": "orbit"}}\n</tool_call>'
ANSWER_REPLY = "<think>copy</think>\n<answer>0.42</answer>"


def training_examples():
    return [
        (image_conversation(make_image(colour=(200, 30, 30)), "Define orbit.", TOOL_REPLY), TOY_TOOLS),
        ([{"role": "user", "content": "Copy 0.42."}, {"role": "assistant", "content": ANSWER_REPLY}], None),
    ]


@pytest.fixture(scope="module")
def overfit_policy(tiny_policy):
    """The tiny policy trained for a few seconds to emit two fixed replies (so generations are parseable)."""
    model, processor = tiny_policy
    model = copy.deepcopy(model).train()
    batches = []
    for messages, tools in training_examples():
        out = processor.apply_chat_template(messages, tools=tools, tokenize=True, return_dict=True,
                                            return_assistant_tokens_mask=True, return_tensors="pt")
        labels = out["input_ids"].masked_fill(torch.as_tensor(out.pop("assistant_masks")) == 0, IGNORE_INDEX)
        batches.append({**out, "labels": labels})
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for _ in range(80):
        for batch in batches:
            model(**batch).loss.backward()
            optimizer.step()
            optimizer.zero_grad()
    return model.eval(), processor


def test_generation_is_parseable_and_keeps_tags(overfit_policy):
    model, processor = overfit_policy
    (tool_messages, tools), (answer_messages, _) = training_examples()
    outputs = generate(model, processor, [tool_messages[:-1], answer_messages[:-1]], tools=[tools, None],
                       max_new_tokens=48)
    assert [o.text for o in outputs] == [TOOL_REPLY, ANSWER_REPLY]
    assert all(o.finished for o in outputs)
    assert format_is_valid(outputs[0].text, TOY_TOOLS) and format_is_valid(outputs[1].text)
    prompt_ids = encode_conversations(processor, [tool_messages[:-1]], [tools])["input_ids"][0].tolist()
    parsed = parse_response(processor.tokenizer, outputs[0].token_ids, prefix=prompt_ids)  # as trl's GRPO loop does
    assert parsed["tool_calls"][0]["function"] == {"name": "define", "arguments": {"word": "orbit"}}
    body = outputs[0].text.split("<tool_call>")[1].split("</tool_call>")[0]
    assert json.loads(body)["name"] == "define"


def test_left_padded_batches_match_single_generation(overfit_policy):
    model, processor = overfit_policy
    (tool_messages, tools), (answer_messages, _) = training_examples()
    prompts = [answer_messages[:-1], tool_messages[:-1], answer_messages[:-1], tool_messages[:-1]]
    tool_lists = [None, tools, None, tools]
    batched = generate(model, processor, prompts, tools=tool_lists, max_new_tokens=48, batch_size=4)
    single = [generate(model, processor, [p], tools=[t], max_new_tokens=48)[0] for p, t in zip(prompts, tool_lists)]
    assert [b.text for b in batched] == [s.text for s in single]
    assert [b.text for b in batched] == [ANSWER_REPLY, TOOL_REPLY, ANSWER_REPLY, TOOL_REPLY]


def test_skip_special_tokens_false_keeps_end_of_turn(overfit_policy):
    model, processor = overfit_policy
    _, (answer_messages, _) = training_examples()
    output = generate(model, processor, [answer_messages[:-1]], max_new_tokens=48, skip_special_tokens=False)[0]
    assert output.text == ANSWER_REPLY + "<|im_end|>"


def test_throughput_measurement_counts_generated_tokens(tiny_policy):
    model, processor = tiny_policy
    result = measure_generation_throughput(model, processor, batch_size=2, new_tokens=5, repeats=1)
    assert result["tokens"] == 10 and result["tokens_per_second"] > 0


def test_static_and_dynamic_kv_caches_decode_the_same_tokens(tiny_policy):
    """The CPU default (a pre-allocated static cache) changes speed, not the greedy tokens, on a padded image batch."""
    from spacetools.policy.generation import cache_options

    model, processor = tiny_policy
    batch = [image_conversation(make_image(colour=(40 * k, 90, 160)), "Where is the mug?" + " now" * k)
             for k in range(3)] + [[{"role": "user", "content": "Copy 0.42."}]]
    assert cache_options(model) == {"cache_implementation": "static"}  # the tests run on CPU
    with pytest.raises(ValueError, match="expected 'auto'"):
        cache_options(model, "paged")
    static = generate(model, processor, batch, max_new_tokens=24, min_new_tokens=24, batch_size=4, cache="static")
    dynamic = generate(model, processor, batch, max_new_tokens=24, min_new_tokens=24, batch_size=4, cache="dynamic")
    assert [o.token_ids for o in static] == [o.token_ids for o in dynamic]
    assert all(o.num_tokens == 24 for o in static)


def _system_prompt_batch(with_images: bool):
    system = {"role": "system", "content": "Answer spatial questions; call tools as the examples show. " * 8}
    batch = []
    for k in range(5):
        question = f"Is object {k} left of the bin?" + " Look again." * k
        user = image_conversation(make_image(size=56 + 28 * (k % 3), colour=(40 * k, 90, 160)), question)
        batch.append([system] + (user if with_images else [{"role": "user", "content": question}]))
    return batch


def test_a_shared_system_prompt_is_computed_once_and_sampling_is_unchanged(tiny_policy):
    """The prefix every row starts with runs once at batch size 1; the sampled tokens equal the plain batch's, with
    images (M-RoPE positions from the mask) and after an image batch for text-only rows (Qwen's kept offsets)."""
    from transformers import LogitsProcessorList

    from spacetools.policy.generation import generate_tokens
    from spacetools.policy.shared_prefix import MIN_SHARED_TOKENS, shared_prefix_length
    from spacetools.train.rollout import GumbelSampler

    model, processor = tiny_policy
    model = copy.deepcopy(model).eval()
    prefilled = []
    hook = model.register_forward_pre_hook(
        lambda module, args, kwargs: prefilled.append(tuple(kwargs["input_ids"].shape)), with_kwargs=True)
    for with_images in (True, False):
        inputs = encode_conversations(processor, _system_prompt_batch(with_images))
        shared = shared_prefix_length(inputs)
        assert shared > MIN_SHARED_TOKENS and shared < inputs["input_ids"].shape[1]
        tokens = {}
        for share in (True, False):  # shared first: the text-only round follows an image batch's generate
            for cache in ("static", "dynamic"):
                prefilled.clear()
                sampler = GumbelSampler(seeds=range(5), temperature=1.0)
                tokens[share, cache] = generate_tokens(
                    model, dict(inputs), 24, cache=cache, share_prefix=share, min_new_tokens=24, do_sample=False,
                    pad_token_id=processor.tokenizer.pad_token_id, logits_processor=LogitsProcessorList([sampler]))
                if share:  # the prefix alone, then the rows' own tokens, then one token at a time
                    assert prefilled[:2] == [(1, shared), (5, inputs["input_ids"].shape[1] - shared)]
                else:
                    assert prefilled[0] == tuple(inputs["input_ids"].shape)
        reference = tokens[False, "static"]
        assert len(set(reference.flatten().tolist())) > 20  # sampled tokens: a difference would show
        assert all(torch.equal(reference, value) for value in tokens.values())
    hook.remove()
