"""Loss masking: only assistant tokens are targets; user, system and tool turns (and images) are context."""

from __future__ import annotations

import json


def test_targets_are_exactly_the_assistant_turns(tiny_policy, scene_image, tool_dialogue):
    from spacetools.train.sequences import encode_conversation

    _, processor = tiny_policy
    messages = tool_dialogue(scene_image)
    sequence = encode_conversation(processor, messages)
    tokenizer = processor.tokenizer
    targets = tokenizer.decode([i for i, m in zip(sequence.ids, sequence.loss_mask) if m], skip_special_tokens=False)
    context = tokenizer.decode([i for i, m in zip(sequence.ids, sequence.loss_mask) if not m],
                               skip_special_tokens=False)
    assert targets == messages[2]["content"] + "<|im_end|>" + messages[4]["content"] + "<|im_end|>"
    assert "TOOLTEXT" in context and "TOOLTEXT" not in targets and "Where is the mug" in context
    assert "<tool_response>" in context and "<tool_response>" not in targets
    # two images (user turn + tool turn) are encoded, and their tokens are context
    assert len(sequence.image_grid_thw) == 2 and sum(sequence.mm_token_type_ids) > 0
    assert all(m == 0 for m, t in zip(sequence.loss_mask, sequence.mm_token_type_ids) if t)


def test_segments_reproduce_the_templates_whole_tokenisation(tiny_policy, scene_image, tool_dialogue):
    from spacetools.train.sequences import encode_conversation

    _, processor = tiny_policy
    messages = tool_dialogue(scene_image)
    sequence = encode_conversation(processor, messages)
    whole = processor.apply_chat_template(messages, tokenize=True, return_dict=True, return_assistant_tokens_mask=True)
    ids = whole["input_ids"][0] if isinstance(whole["input_ids"][0], list) else whole["input_ids"]
    mask = whole["assistant_masks"][0] if isinstance(whole["assistant_masks"][0], list) else whole["assistant_masks"]
    ids, mask = list(ids), list(mask)
    assert sequence.ids == ids[: len(sequence.ids)]  # the template adds only a trailing "\n" after the last turn
    assert sequence.loss_mask == [int(bool(m)) for m in mask[: len(sequence.ids)]]


def test_sft_collator_labels_only_assistant_tokens(tiny_policy, scene_image, tool_dialogue, tmp_path):
    from spacetools.train.sft import ConversationCollator

    model, processor = tiny_policy
    path = tmp_path / "scene.png"
    scene_image.save(path)
    short = [dict(m) for m in tool_dialogue(str(path))][:3]  # ends after the first assistant turn
    rows = [{"messages": json.dumps(tool_dialogue(str(path)))}, {"messages": json.dumps(short)}]
    batch = ConversationCollator(processor)(rows)
    labels, ids = batch["labels"], batch["input_ids"]
    assert labels.shape == ids.shape and "pixel_values" in batch
    trained = labels != -100
    assert trained[1].sum() < trained[0].sum()
    assert (labels[trained] == ids[trained]).all()
    assert not trained[batch["attention_mask"] == 0].any()  # padding never trains
    assert model(**batch).loss.isfinite()
