import json

from hypothesis import given, settings
from hypothesis import strategies as st

import pytest

from spacetools.policy.tokenization_policy import (
    CALL_TOKENS,
    SPECIAL_TOKENS,
    TAG_TOKENS,
    WORDS_MIN_FREQUENCY,
    special_token_ids,
)


@pytest.fixture(scope="module", params=["bpe", "words"])
def any_tokenizer(request):
    """Each tokenizer model (``policy.tokenizer_model``): what holds of one holds of both."""
    return request.getfixturevalue("tokenizer" if request.param == "bpe" else "words_tokenizer")


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=80))
def test_any_text_round_trips(any_tokenizer, text):
    assert any_tokenizer.decode(any_tokenizer(text, add_special_tokens=False)["input_ids"]) == text


def test_digits_are_single_tokens(any_tokenizer):
    ids = any_tokenizer("x=0.4821 and 1234567", add_special_tokens=False)["input_ids"]
    pieces = [any_tokenizer.decode([i]) for i in ids]
    digits = [p for p in pieces if any(c.isdigit() for c in p)]
    assert digits == list("04821") + list("1234567")
    for digit in "0123456789":
        assert len(any_tokenizer(digit, add_special_tokens=False)["input_ids"]) == 1


def test_added_tokens_are_atomic_and_tags_survive_skip_special(any_tokenizer):
    ids = special_token_ids(any_tokenizer)
    assert len(set(ids.values())) == len(SPECIAL_TOKENS) + len(TAG_TOKENS) + len(CALL_TOKENS)
    text = '<think>go</think>\n<tool_call>\n{"name": "define", "arguments": {"word": "orbit"}}\n</tool_call><|im_end|>'
    encoded = any_tokenizer(text, add_special_tokens=False)["input_ids"]
    for tag in ("<think>", "</think>", "<tool_call>", "</tool_call>", "<|im_end|>"):
        assert ids[tag] in encoded
    kept = any_tokenizer.decode(encoded, skip_special_tokens=True)
    assert kept == text.replace("<|im_end|>", "")
    body = kept.split("<tool_call>")[1].split("</tool_call>")[0]
    assert json.loads(body) == {"name": "define", "arguments": {"word": "orbit"}}


def test_tool_name_follows_one_token_found_only_before_tool_names(any_tokenizer):
    ids = special_token_ids(any_tokenizer)
    call = '<tool_call>\n{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "red mug"}}\n</tool_call>'
    encoded = any_tokenizer(call, add_special_tokens=False)["input_ids"]
    opener = encoded.index(ids['{"name": "'])
    name = any_tokenizer("\npoint1.detect_one", add_special_tokens=False)["input_ids"][1:]  # as the tools block lists it
    assert encoded[opener + 1:opener + 1 + len(name)] == name
    assert encoded[opener + 1 + len(name)] == ids['", "arguments": {"']
    assert any_tokenizer.decode(encoded) == call
    # the opener is the only token before the name: a JSON string elsewhere does not produce it
    other = any_tokenizer('{"label": "red mug", "names": "x"}', add_special_tokens=False)["input_ids"]
    assert not set(other) & {ids[piece] for piece in CALL_TOKENS}
    empty = '{"name": "scene.reset", "arguments": {}}'
    encoded = any_tokenizer(empty, add_special_tokens=False)["input_ids"]
    assert ids['", "arguments": '] in encoded and any_tokenizer.decode(encoded) == empty


def test_pad_and_eos(tokenizer):
    assert tokenizer.pad_token == "<|endoftext|>"
    assert tokenizer.eos_token == "<|im_end|>"
    assert tokenizer.pad_token_id != tokenizer.eos_token_id
    assert 512 < len(tokenizer) <= 1024


def test_save_and_reload_keeps_encoding_and_templates(any_tokenizer, tmp_path):
    from transformers import AutoTokenizer

    any_tokenizer.save_pretrained(tmp_path)
    reloaded = AutoTokenizer.from_pretrained(tmp_path, local_files_only=True)
    text = "<answer>(0.31, 0.72)</answer> a red mug"
    assert reloaded(text)["input_ids"] == any_tokenizer(text)["input_ids"]
    assert reloaded.chat_template == any_tokenizer.chat_template
    assert reloaded.response_template == any_tokenizer.response_template


def test_words_vocabulary_holds_recurring_words_and_spells_the_rest_in_bytes(words_tokenizer):
    from collections import Counter

    from spacetools.policy import builtin_tokenizer_corpus
    from spacetools.policy.tokenization_policy import _pre_tokenizer, _without_tags

    counts = Counter()
    for text in _without_tags(builtin_tokenizer_corpus(1500)):
        for token in SPECIAL_TOKENS:
            text = text.replace(token, " ")
        counts.update(piece for piece, _ in _pre_tokenizer().pre_tokenize_str(text))
    added = {t.content for t in words_tokenizer.added_tokens_decoder.values()}
    words = [t for t in words_tokenizer.get_vocab() if len(t) > 1 and t not in added]
    assert len(words) > 200  # the corpus's words, names and prompt pieces
    assert all(counts[word] >= WORDS_MIN_FREQUENCY for word in words)
    assert {"Ġred", "Ġmug", "Ġleft"} <= set(words)
    # a word the corpus never holds is spelt in single bytes, as a random string of the copy drills is
    assert counts["Ġmicrowave"] == 0
    assert words_tokenizer.tokenize(" microwave") == ["Ġ", *"microwave"]
    pieces = words_tokenizer.tokenize(" k2ez06 qzx")
    assert "".join(pieces) == "Ġk2ez06Ġqzx"
    assert all(len(p) == 1 or counts[p] >= WORDS_MIN_FREQUENCY for p in pieces)
    # one corpus, one vocabulary
    from spacetools.policy import train_tokenizer

    again = train_tokenizer(builtin_tokenizer_corpus(1500), vocab_size=1024, model="words")
    assert again.get_vocab() == words_tokenizer.get_vocab()


def test_words_vocabulary_stops_at_its_size():
    from spacetools.policy import builtin_tokenizer_corpus, train_tokenizer

    small = train_tokenizer(builtin_tokenizer_corpus(300), vocab_size=400, model="words")
    assert len(small) == 400
    assert small.tokenize(" red")[0] in ("Ġred", "Ġ")


def test_unknown_tokenizer_model_fails_naming_the_key():
    from spacetools.policy import PolicyConfig, train_tokenizer
    from spacetools.validation import ConfigError

    with pytest.raises((ValueError, ConfigError), match="tokenizer_model"):
        PolicyConfig.from_dict({"tokenizer_model": "sentencepiece"})
    with pytest.raises(ValueError, match="bpe, words"):
        train_tokenizer(["a b"], model="sentencepiece")
