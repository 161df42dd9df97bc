import copy
import dataclasses
import json
import math

import pytest
import torch

from spacetools.policy import BaseModelConfig, load_policy, pretrain_base_model
from spacetools.policy.base_corpus import BaseCorpus
from spacetools.policy.pretrain import IGNORE_INDEX, collate, tokenize_item, train_step, training_batches

from .conftest import TINY


def test_labels_cover_only_assistant_tokens(tokenizer):
    item = next(i for i in BaseCorpus(seed=0).items(50) if i.uses_tools)
    example = tokenize_item(tokenizer, item, max_length=1024)
    trained = tokenizer.decode([t for t in example["labels"] if t != IGNORE_INDEX])
    assert trained.startswith("<think>") and trained.endswith(f"<answer>{item.answer}</answer><|im_end|>")
    assert "<tool_response>" not in trained and "# Tools" not in trained
    batch = collate([example, tokenize_item(tokenizer, item, max_length=10)], tokenizer.pad_token_id)
    assert batch["input_ids"].shape == (2, len(example["input_ids"]))
    assert batch["attention_mask"][1].sum() == 10 and (batch["labels"][1, 10:] == IGNORE_INDEX).all()


def test_layout_items_train_on_answers_only_with_their_images_and_mixed_batches_run(tiny_policy):
    from spacetools.policy.base_corpus import in_prompt_layout, random_image

    model, processor = tiny_policy
    tokenizer = processor.tokenizer
    items = list(BaseCorpus(seed=2, task_weights={"copy_names": 1, "compare": 1}).items(2))
    system = "# Tools\n<tools>\npoint1.detect_one\n</tools>"
    item = in_prompt_layout(items, system, random_image(__import__("random").Random(0)))
    example = tokenize_item(tokenizer, item, max_length=1024, processor=processor)
    trained = tokenizer.decode([t for t in example["labels"] if t != IGNORE_INDEX])
    assert trained.count("<answer>") == 2 and all(f"<answer>{i.answer}</answer>" in trained for i in items)
    assert "point1" not in trained and "Repeat" not in trained and "<|image_pad|>" not in trained
    pads = example["input_ids"].count(tokenizer.convert_tokens_to_ids("<|image_pad|>"))
    assert pads == int(example["image_grid_thw"].prod()) // 4 == sum(example["mm_token_type_ids"]) > 0
    assert tokenize_item(tokenizer, item, max_length=pads, processor=processor) is None  # the image would be cut
    with pytest.raises(ValueError, match="processor"):
        tokenize_item(tokenizer, item, max_length=1024)
    plain = tokenize_item(tokenizer, items[0], max_length=1024)
    batch = collate([plain, example], tokenizer.pad_token_id)
    assert batch["mm_token_type_ids"][0].sum() == 0 and batch["pixel_values"].shape[0] == int(example["image_grid_thw"].prod())
    trial = copy.deepcopy(model)
    loss = train_step(trial, torch.optim.AdamW(trial.parameters(), lr=1e-3), batch)
    assert math.isfinite(loss) and loss > 0


def test_layout_stream_needs_prompts_and_drops_items_cut_before_an_answer(tiny_policy):
    model, processor = tiny_policy
    tokenizer = processor.tokenizer
    config = BaseModelConfig(batch_size=8, batch_tokens=800, max_length=120, context_rate=0.5)
    with pytest.raises(ValueError, match="system prompts"):
        training_batches(tokenizer, config, processor=processor)
    long_prompt = "Tools: " + " ".join(["point1.detect_one"] * 60)  # with the image, past max_length
    stream = training_batches(tokenizer, config, processor=processor, system_prompts=[long_prompt, "Answer."])
    batches = [next(stream) for _ in range(10)]
    assert any("pixel_values" in b for b in batches)
    assert all(((b["labels"] != IGNORE_INDEX).sum(dim=1) > 0).all() for b in batches)
    with pytest.raises(ValueError, match="context_rate"):
        BaseModelConfig(context_rate=1.5)
    late = BaseModelConfig(batch_size=8, batch_tokens=800, max_length=120, context_rate=1.0, context_from_step=8)
    stream = training_batches(tokenizer, late, processor=processor, system_prompts=["Answer."])
    with_images = ["pixel_values" in next(stream) for _ in range(24)]
    assert not any(with_images[:8]) and any(with_images[8:])  # the layout starts with the first pool after step 8


def test_batches_resume_exactly(tokenizer, processor):
    config = BaseModelConfig(batch_size=4)
    stream = training_batches(tokenizer, config, processor=processor)
    first = [next(stream) for _ in range(11)]
    resumed = training_batches(tokenizer, config, start_step=9, processor=processor)
    for expected in first[9:]:
        assert torch.equal(next(resumed)["input_ids"], expected["input_ids"])


def test_token_budget_batches_hold_many_short_or_few_long_items_and_resume(tokenizer, processor):
    config = BaseModelConfig(batch_size=8, batch_tokens=600, max_length=512)
    stream = training_batches(tokenizer, config, processor=processor)
    first, positions = [], []
    for _ in range(12):
        first.append(next(stream))
        positions.append(stream.position)
    sizes = [tuple(b["input_ids"].shape) for b in first]
    assert all(rows * width <= 600 or rows == 1 for rows, width in sizes)
    assert len({rows for rows, _ in sizes}) > 2  # short items come many to a batch, long ones few
    resumed = training_batches(tokenizer, config, position=positions[6], processor=processor)
    for expected in first[7:]:
        assert torch.equal(next(resumed)["input_ids"], expected["input_ids"])


def test_curriculum_weights_apply_to_the_first_steps_only(tokenizer, processor):
    config = BaseModelConfig(batch_size=4, curriculum_steps=8, curriculum_task_weights={"copy_span": 1.0},
                             task_weights={"compare": 1.0})
    stream = training_batches(tokenizer, config, processor=processor)
    texts = [tokenizer.decode(next(stream)["input_ids"][0]) for _ in range(16)]
    copy_prompts = ("Repeat exactly", "Copy this text", "Say back", "Echo:", "Write the same text")
    assert all(any(p in t for p in copy_prompts) for t in texts[:8])
    assert all("Which" in t or "Of " in t for t in texts[8:])


def test_pretrain_checkpoints_resumes_and_saves_a_loadable_policy(tmp_path):
    from spacetools.policy import PolicyConfig

    config = BaseModelConfig(batch_size=4, steps=4, log_every=1, checkpoint_every=2, probe_items=2,
                             tokenizer_corpus_items=300, warmup_steps=1)
    out = tmp_path / "base"
    first = pretrain_base_model(config, out, steps=2, policy_config=PolicyConfig(**TINY), progress=False)
    assert first["steps"] == 2 and (out / "checkpoint" / "training_state.pt").exists()
    second = pretrain_base_model(config, out, policy_config=PolicyConfig(**TINY), progress=False)
    assert second["start_step"] == 2 and second["steps"] == 4
    log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    assert all(r["loss"] > 0 for r in log)
    assert json.loads((out / "probe.json").read_text())["num_items"] == 8  # 2 items of each of the four groups
    model, _ = load_policy(out)
    assert model.config.text_config.hidden_size == TINY["hidden_size"]


def test_cli_pretrains_the_smoke_profile_base_model_with_the_tools_prompt_in_its_tokenizer(tmp_path, capsys):
    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.cli import main
    from spacetools.config import load_profile
    from spacetools.policy.pretrain import profile_prompt_texts

    out = tmp_path / "base_model"
    assert main(["policy", "pretrain-base", "--profile", "configs/smoke.yaml", "--out", str(out), "--steps", "3",
                 "--threads", "1", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 3 and summary["train_cpu_seconds"] > 0 and summary["parameters"] > 0
    assert {"copy_accuracy", "comparison_accuracy", "format_validity"} <= set(json.loads((out / "probe.json").read_text()))
    _, processor = load_policy(out)
    tokenizer = processor.tokenizer
    profile = load_profile("configs/smoke.yaml")
    assert profile_system_prompt(profile, None, mode="cot") in profile_prompt_texts(profile)
    ids = tokenizer("point1.detect_one depth_estimator.estimate_depth_with_pointcloud")["input_ids"]
    assert len(ids) <= 12, [tokenizer.decode([i]) for i in ids]  # tool names are a few merged pieces, not letters


def test_pictured_items_need_the_processor(tokenizer):
    with pytest.raises(ValueError, match=r"\['tool_example', 'tool_error_argument'\] items show a picture"):
        training_batches(tokenizer, BaseModelConfig(batch_size=4))
    stream = training_batches(tokenizer, BaseModelConfig(batch_size=4, task_weights={"compare": 1.0},
                                                         curriculum_steps=0))
    assert next(stream)["input_ids"].shape[0] == 4


def test_a_finished_run_or_another_recipes_checkpoint_is_not_resumed(tmp_path):
    from spacetools.policy import PolicyConfig

    config = BaseModelConfig(batch_size=4, steps=2, log_every=1, checkpoint_every=1, probe_items=0,
                             tokenizer_corpus_items=300, warmup_steps=1)
    out = tmp_path / "base"
    pretrain_base_model(config, out, policy_config=PolicyConfig(**TINY), progress=False)
    again = pretrain_base_model(config, out, policy_config=PolicyConfig(**TINY), progress=False)
    # not one step more on the old model (the workflow reruns a finished base after a change of recipe or code)
    assert again["start_step"] == 0 and again["steps"] == 2
    assert [json.loads(line)["step"] for line in (out / "train_log.jsonl").read_text().splitlines()] == [1, 2]
    # an unfinished checkpoint resumes only under its own recipe
    pretrain_base_model(dataclasses.replace(config, steps=4), out, steps=1, policy_config=PolicyConfig(**TINY),
                        progress=False, resume=False)
    other = pretrain_base_model(dataclasses.replace(config, steps=4, learning_rate=1e-4), out,
                                policy_config=PolicyConfig(**TINY), progress=False)
    assert other["start_step"] == 0 and other["steps"] == 4


def test_the_served_tool_names_are_part_of_the_recipe_only_when_the_corpus_uses_them():
    from spacetools.policy import PolicyConfig
    from spacetools.policy.pretrain import _recipe

    policy = PolicyConfig(**TINY)
    uses, ignores = BaseModelConfig(served_tool_words=0.3), BaseModelConfig()
    assert _recipe(uses, policy, ("point1.detect_one",)) != _recipe(uses, policy, ("point2.detect_one",))
    assert _recipe(ignores, policy, ("point1.detect_one",)) == _recipe(ignores, policy, ())
    # and the served pointers' argument keys
    names = ("point1.detect_one",)
    assert _recipe(uses, policy, names, ("obj_name",)) != _recipe(uses, policy, names, ())
    assert _recipe(ignores, policy, names, ("obj_name",)) == _recipe(ignores, policy, names, ())
    with pytest.raises(ValueError, match="served_tool_words"):
        BaseModelConfig(served_tool_words=1.5)


def test_served_examples_put_the_profiles_prompt_with_examples_into_the_stream(tiny_policy):
    from spacetools.agent.prompts import build_system_prompt

    _, processor = tiny_policy
    tokenizer = processor.tokenizer
    prompt = build_system_prompt("tools", "<tools>\nscout9.detect_one\n</tools>", examples=True,
                                 pointer="scout9.detect_one")
    weights = {"tool_example": 1}
    config = BaseModelConfig(batch_size=4, batch_tokens=12000, max_length=3000, task_weights=weights,
                             served_examples=1.0)
    stream = training_batches(tokenizer, config, processor=processor, example_prompts=[prompt])
    texts = [tokenizer.decode(ids) for _ in range(2) for ids in next(stream)["input_ids"]]
    assert texts and all("Example 2: a 2D bounding box" in t and '"name": "scout9.detect_one"' in t for t in texts)
    plain = training_batches(tokenizer, dataclasses.replace(config, served_examples=0.0), processor=processor,
                             example_prompts=[prompt])
    assert not any("scout9" in tokenizer.decode(ids) for ids in next(plain)["input_ids"])
    with pytest.raises(ValueError, match="served_examples"):  # the option without the prompts it frames items in
        training_batches(tokenizer, config, processor=processor)
    # a max_length that cuts every item before its first answer fails with a message, not inside a batch
    short = training_batches(tokenizer, dataclasses.replace(config, max_length=200), processor=processor,
                             example_prompts=[prompt])
    with pytest.raises(ValueError, match="max_length"):
        next(short)
