import json

from hypothesis import given, settings
from hypothesis import strategies as st

from spacetools.policy.tokenization_policy import CALL_TOKENS, SPECIAL_TOKENS, TAG_TOKENS, special_token_ids


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=80))
def test_any_text_round_trips(tokenizer, text):
    assert tokenizer.decode(tokenizer(text, add_special_tokens=False)["input_ids"]) == text


def test_digits_are_single_tokens(tokenizer):
    ids = tokenizer("x=0.4821 and 1234567", add_special_tokens=False)["input_ids"]
    pieces = [tokenizer.decode([i]) for i in ids]
    digits = [p for p in pieces if any(c.isdigit() for c in p)]
    assert digits == list("04821") + list("1234567")
    for digit in "0123456789":
        assert len(tokenizer(digit, add_special_tokens=False)["input_ids"]) == 1


def test_added_tokens_are_atomic_and_tags_survive_skip_special(tokenizer):
    ids = special_token_ids(tokenizer)
    assert len(set(ids.values())) == len(SPECIAL_TOKENS) + len(TAG_TOKENS) + len(CALL_TOKENS)
    text = '<think>go</think>\n<tool_call>\n{"name": "define", "arguments": {"word": "orbit"}}\n</tool_call><|im_end|>'
    encoded = tokenizer(text, add_special_tokens=False)["input_ids"]
    for tag in ("<think>", "</think>", "<tool_call>", "</tool_call>", "<|im_end|>"):
        assert ids[tag] in encoded
    kept = tokenizer.decode(encoded, skip_special_tokens=True)
    assert kept == text.replace("<|im_end|>", "")
    body = kept.split("<tool_call>")[1].split("</tool_call>")[0]
    assert json.loads(body) == {"name": "define", "arguments": {"word": "orbit"}}


def test_tool_name_follows_one_token_found_only_before_tool_names(tokenizer):
    ids = special_token_ids(tokenizer)
    call = '<tool_call>\n{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "red mug"}}\n</tool_call>'
    encoded = tokenizer(call, add_special_tokens=False)["input_ids"]
    opener = encoded.index(ids['{"name": "'])
    name = tokenizer("\npoint1.detect_one", add_special_tokens=False)["input_ids"][1:]  # as the tools block lists it
    assert encoded[opener + 1:opener + 1 + len(name)] == name
    assert encoded[opener + 1 + len(name)] == ids['", "arguments": {"']
    assert tokenizer.decode(encoded) == call
    # the opener is the only token before the name: a JSON string elsewhere does not produce it
    other = tokenizer('{"label": "red mug", "names": "x"}', add_special_tokens=False)["input_ids"]
    assert not set(other) & {ids[piece] for piece in CALL_TOKENS}
    empty = '{"name": "scene.reset", "arguments": {}}'
    encoded = tokenizer(empty, add_special_tokens=False)["input_ids"]
    assert ids['", "arguments": '] in encoded and tokenizer.decode(encoded) == empty


def test_pad_and_eos(tokenizer):
    assert tokenizer.pad_token == "<|endoftext|>"
    assert tokenizer.eos_token == "<|im_end|>"
    assert tokenizer.pad_token_id != tokenizer.eos_token_id
    assert 512 < len(tokenizer) <= 1024


def test_save_and_reload_keeps_encoding_and_templates(tokenizer, tmp_path):
    from transformers import AutoTokenizer

    tokenizer.save_pretrained(tmp_path)
    reloaded = AutoTokenizer.from_pretrained(tmp_path, local_files_only=True)
    text = "<answer>(0.31, 0.72)</answer> a red mug"
    assert reloaded(text)["input_ids"] == tokenizer(text)["input_ids"]
    assert reloaded.chat_template == tokenizer.chat_template
    assert reloaded.response_template == tokenizer.response_template
