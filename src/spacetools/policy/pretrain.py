"""Base-model stage: pre-train the embedded policy on the synthetic base corpus (fresh items every step).

A plain torch loop (AdamW, warmup + cosine that anneals to the CPU budget, so a budget-stopped run ends at low LR)
with loss on assistant tokens only (from the chat template's generation markers), token-budget batches (many short
items or few long ones), an optional copy/compare-first curriculum, a resumable checkpoint (policy + optimiser +
stream position + time spent; the item stream is regenerated from per-pool seeds), JSONL logs, a probe curve, and a
free-generation probe at the end. With ``context_rate`` a share of the questions comes in the real prompt layout
(the profile's system prompts and an image, :func:`~spacetools.policy.base_corpus.in_prompt_layout`), so the
vision tower's tokens and a long system prompt are context the skills are learnt in.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import resource
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from .base_corpus import DEFAULT_TASK_WEIGHTS, BaseCorpus, CorpusItem, probe
from .base_config import BaseModelConfig
from .configuration_policy import PolicyConfig
from .modeling_policy import build_policy, count_parameters, load_policy, save_policy
from .precision import autocast, describe
from .scoring import causal_lm_loss
from .tokenization_policy import builtin_tokenizer_corpus
from ..io import write_json_atomic

logger = logging.getLogger(__name__)

IGNORE_INDEX = -100


#: corpus tasks whose items show a picture before the question (tokenised like the layout items)
PICTURE_TASKS = ("tool_example", "tool_error_argument")


def tokenize_item(tokenizer, item: CorpusItem, max_length: int, processor=None) -> dict[str, Any]:
    """``input_ids`` and ``labels`` (assistant tokens only, from the template's generation markers).

    An item in the real prompt layout (a system prompt, images) is encoded as the trainers encode conversations
    (:func:`spacetools.train.sequences.encode_conversation`, which needs ``processor``): it also carries
    ``mm_token_type_ids`` and the images' ``pixel_values`` / ``image_grid_thw``. Truncation keeps the images whole
    (they come first), or the item is dropped (``None``).
    """
    if item.task == "in_prompt" or any(not isinstance(m["content"], str) for m in item.messages):
        return _tokenize_in_layout(processor, item, max_length)
    encoded = tokenizer.apply_chat_template(item.messages, tools=item.tools, tokenize=True, return_dict=True,
                                            return_assistant_tokens_mask=True)
    ids = list(encoded["input_ids"])[:max_length]
    mask = list(encoded["assistant_masks"])[:max_length]
    return {"input_ids": ids, "labels": [t if m else IGNORE_INDEX for t, m in zip(ids, mask)]}


def _tokenize_in_layout(processor, item: CorpusItem, max_length: int) -> dict[str, Any] | None:
    from ..train.sequences import encode_conversation

    if processor is None:
        raise ValueError("an item in the prompt layout (system prompt, image) needs the processor to tokenise")
    sequence = encode_conversation(processor, item.messages)
    image_id = processor.tokenizer.convert_tokens_to_ids("<|image_pad|>")
    image_ends = [k for k, t in enumerate(sequence.ids) if t == image_id]
    if image_ends and image_ends[-1] >= max_length:
        return None
    ids = sequence.ids[:max_length]
    example = {"input_ids": ids, "labels": [t if m else IGNORE_INDEX for t, m in
                                            zip(ids, sequence.loss_mask[:max_length])],
               "mm_token_type_ids": sequence.mm_token_type_ids[:max_length]}
    if sequence.pixel_values:
        example["pixel_values"] = torch.cat(sequence.pixel_values)
        example["image_grid_thw"] = torch.cat(sequence.image_grid_thw)
    return example


def collate(examples: list[dict[str, Any]], pad_token_id: int) -> dict[str, torch.Tensor]:
    """Right-pad a batch (labels with -100, attention mask 0); images' pixels concatenated in row order."""
    width = max(len(e["input_ids"]) for e in examples)
    input_ids = torch.full((len(examples), width), pad_token_id, dtype=torch.long)
    labels = torch.full((len(examples), width), IGNORE_INDEX, dtype=torch.long)
    attention = torch.zeros((len(examples), width), dtype=torch.long)
    for row, example in enumerate(examples):
        n = len(example["input_ids"])
        input_ids[row, :n] = torch.tensor(example["input_ids"])
        labels[row, :n] = torch.tensor(example["labels"])
        attention[row, :n] = 1
    batch = {"input_ids": input_ids, "attention_mask": attention, "labels": labels}
    if any("mm_token_type_ids" in e for e in examples):
        types = torch.zeros((len(examples), width), dtype=torch.long)
        for row, example in enumerate(examples):
            if "mm_token_type_ids" in example:
                types[row, :len(example["mm_token_type_ids"])] = torch.tensor(example["mm_token_type_ids"])
        batch["mm_token_type_ids"] = types
    pixels = [e for e in examples if "pixel_values" in e]
    if pixels:
        batch["pixel_values"] = torch.cat([e["pixel_values"] for e in pixels])
        batch["image_grid_thw"] = torch.cat([e["image_grid_thw"] for e in pixels])
    return batch


class training_batches:  # noqa: N801 - used like the generator it replaced
    """Endless padded batches of fresh corpus items, grouped by length to waste little padding.

    Items come in pools of ``config.batch_size * pool_batches`` items, each pool from its own seed, sorted by
    length and cut into batches: ``pool_batches`` batches of ``batch_size`` items or, with ``config.batch_tokens``,
    as many batches as it takes to keep each batch's padded size (items x longest) within that many tokens (so a
    batch holds many short items or a few long ones). ``position`` (pool, batch within it) is what a checkpoint
    stores: a resumed stream regenerates only the pool it stopped in and continues with exactly the batches it
    would have seen. Pools that start before step ``config.curriculum_steps`` draw with
    ``config.curriculum_task_weights``.
    """

    def __init__(self, tokenizer, config: BaseModelConfig, start_step: int = 0, pool_batches: int = 8,
                 position: tuple[int, int, int] | None = None, processor=None,
                 system_prompts: tuple[str, ...] | list[str] = (), tool_names: tuple[str, ...] | list[str] = (),
                 tool_arguments: tuple[str, ...] | list[str] = (), example_prompts: tuple[str, ...] | list[str] = ()):
        self.tokenizer, self.config, self.pool_batches = tokenizer, config, pool_batches
        #: the profile's prompts with in-prompt examples (phase 1's), for ``config.served_examples``
        self.example_prompts = tuple(example_prompts)
        #: the served tools' names and pointer keys, parts of some of tool_example's made-up tools
        #: (``config.served_tool_words``)
        self.tool_names, self.tool_arguments = tuple(tool_names), tuple(tool_arguments)
        #: the real prompt layout (``config.context_rate``) needs the profile's system prompts and the processor
        self.processor, self.system_prompts = processor, tuple(system_prompts)
        if config.served_examples and not self.example_prompts:
            raise ValueError("base_model.served_examples > 0 needs the profile's prompts with in-prompt examples "
                             "(phase 1's)")
        if config.context_rate and not (self.system_prompts and processor is not None):
            raise ValueError("base_model.context_rate > 0 needs the profile's system prompts and the processor")
        mixes = [config.task_weights or DEFAULT_TASK_WEIGHTS]
        if config.curriculum_steps:
            mixes.append(config.curriculum_task_weights or DEFAULT_TASK_WEIGHTS)
        pictured = [name for name in PICTURE_TASKS if any(mix.get(name, 0) > 0 for mix in mixes)]
        if pictured and processor is None:
            raise ValueError(f"base_model.task_weights: {pictured} items show a picture, which needs the processor")
        if position is None:
            if config.batch_tokens and start_step:
                raise ValueError("a token-budget stream resumes from its stored position, not from a step")
            pool_index, offset = divmod(start_step, pool_batches)
            position = (pool_index, offset, pool_index * pool_batches)
        self.pool_index, self.offset, self.pool_step = position
        self._batches: list | None = None

    @property
    def position(self) -> tuple[int, int, int]:
        """(pool index, batches of that pool already yielded, step at which that pool began)."""
        return self.pool_index, self.offset, self.pool_step

    def __iter__(self):
        return self

    def _pool(self) -> list[list[dict]]:
        import random

        config = self.config
        pool_seed = config.seed * 1_000_003 + self.pool_index
        in_curriculum = self.pool_step < config.curriculum_steps
        weights = config.curriculum_task_weights if in_curriculum else config.task_weights
        in_layout = self.pool_step >= config.context_from_step
        corpus = BaseCorpus(seed=pool_seed, task_weights=weights, system_prompts=self.system_prompts,
                            context_rate=config.context_rate if in_layout else 0.0, context_turns=config.context_turns,
                            tool_prompt=config.tool_prompt, tool_names=self.tool_names,
                            served_tool_words=config.served_tool_words,
                            compare_scratchpad=config.compare_scratchpad, tool_arguments=self.tool_arguments,
                            example_prompts=self.example_prompts, example_prompt_rate=config.served_examples,
                            question_frames=config.question_frames)
        examples = [tokenize_item(self.tokenizer, item, config.max_length, self.processor)
                    for item in corpus.items(config.batch_size * self.pool_batches)]
        # an item cut before its first answer has no target (its loss would be NaN): dropped
        examples = [e for e in examples if e is not None and any(t != IGNORE_INDEX for t in e["labels"])]
        if not examples:
            raise ValueError(f"every item of base-corpus pool {self.pool_index} was cut before its first answer: "
                             f"base_model.max_length ({config.max_length}) is too short for its tasks")
        examples.sort(key=lambda e: len(e["input_ids"]))
        if config.batch_tokens:
            batches, current = [], []
            for example in examples:  # ascending lengths: the newest item is the longest of its batch
                if current and (len(current) + 1) * len(example["input_ids"]) > config.batch_tokens:
                    batches.append(current)
                    current = []
                current.append(example)
            batches.append(current)
        else:
            batches = [examples[k * config.batch_size:(k + 1) * config.batch_size] for k in range(self.pool_batches)]
        random.Random(pool_seed).shuffle(batches)
        return batches

    def __next__(self) -> dict[str, torch.Tensor]:
        if self._batches is None:
            self._batches = self._pool()
        if self.offset >= len(self._batches):
            self.pool_step += len(self._batches)
            self.pool_index, self.offset, self._batches = self.pool_index + 1, 0, None
            return next(self)
        batch = self._batches[self.offset]
        self.offset += 1
        return collate(batch, self.tokenizer.pad_token_id)


def train_step(model, optimizer, batch: dict[str, torch.Tensor], grad_clip: float | None = 1.0,
               precision: str = "none") -> float:
    """One AdamW step on the assistant-token loss (the forward under autocast to ``precision``); returns the loss."""
    model.train()
    with autocast(model, precision):
        loss = causal_lm_loss(model, batch)  # model(**batch).loss, projecting only the answer tokens' positions
    loss.backward()
    if grad_clip:
        torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], grad_clip)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return float(loss.detach())


def learning_rate_factor(config: BaseModelConfig, step: int, budget_used: float = 0.0) -> float:
    """Linear warmup, then cosine to ``min_learning_rate_ratio`` over the steps or the budget, whichever ends first.

    ``budget_used`` is the fraction of ``cpu_budget_s``/``time_budget_s`` spent so far, so a run stopped by its
    budget still ends annealed.

    >>> config = BaseModelConfig(steps=100, warmup_steps=10, min_learning_rate_ratio=0.1)
    >>> [round(learning_rate_factor(config, s), 3) for s in (0, 9, 10, 55, 100)]
    [0.1, 1.0, 1.0, 0.55, 0.1]
    >>> round(learning_rate_factor(config, 20, budget_used=1.0), 3)
    0.1
    """
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    progress = max((step - config.warmup_steps) / max(1, config.steps - config.warmup_steps), budget_used)
    progress = min(1.0, progress)
    low = config.min_learning_rate_ratio
    return low + (1 - low) * 0.5 * (1 + math.cos(math.pi * progress))


def _budget_used(config: BaseModelConfig, seconds: float, cpu_seconds: float) -> float:
    used = [0.0]
    if config.time_budget_s:
        used.append(seconds / config.time_budget_s)
    if config.cpu_budget_s:
        used.append(cpu_seconds / config.cpu_budget_s)
    return max(used)


def _make_optimizer(model, config: BaseModelConfig):
    decay = [p for n, p in model.named_parameters() if p.requires_grad and p.ndim >= 2]
    no_decay = [p for n, p in model.named_parameters() if p.requires_grad and p.ndim < 2]
    optimizer = torch.optim.AdamW([{"params": decay, "weight_decay": config.weight_decay},
                                   {"params": no_decay, "weight_decay": 0.0}],
                                  lr=config.learning_rate * learning_rate_factor(config, 0), betas=(0.9, 0.95))
    return optimizer


def _recipe(config: BaseModelConfig, policy_config: PolicyConfig, tool_names: tuple[str, ...] = (),
            tool_arguments: tuple[str, ...] = ()) -> dict:
    """What a checkpoint must share with a run to be resumed by it: both configs, the step count and threads aside
    (and the served tool names and pointer keys, when the corpus uses them)."""
    recipe = {"base_model": dataclasses.asdict(config), "policy": policy_config.to_dict()}
    if config.served_tool_words:
        recipe["tool_names"] = sorted(tool_names)
        if tool_arguments:
            recipe["tool_arguments"] = sorted(tool_arguments)
    for free in ("steps", "num_threads"):
        recipe["base_model"].pop(free)
    return json.loads(json.dumps(recipe, default=str))


def _out_of_budget(config: BaseModelConfig, seconds: float, cpu_seconds: float) -> bool:
    return (config.time_budget_s is not None and seconds > config.time_budget_s) or (
        config.cpu_budget_s is not None and cpu_seconds > config.cpu_budget_s)


def pretrain_base_model(config: BaseModelConfig | None = None, out_dir: str | Path = "results/base_model",
                        steps: int | None = None, policy_config: PolicyConfig | None = None, resume: bool = True,
                        progress: bool = True, tokenizer_texts: Iterable[str] = (),
                        tool_names: Iterable[str] = (), tool_arguments: Iterable[str] = ()) -> dict:
    """Pre-train a base policy into ``out_dir`` (final policy, ``checkpoint/``, ``train_log.jsonl``, ``probe.json``).

    ``steps`` overrides ``config.steps``. With ``resume`` an unfinished ``out_dir/checkpoint`` is continued (same
    item stream, optimiser and schedule); one of another recipe, or that has reached this config's steps or budget,
    is started afresh. ``tokenizer_texts`` (the real tools' system prompts) join the tokenizer's
    corpus so their words get merges; they are also the system prompts of the layout items (``context_rate``) and
    of the probe's in-prompt copies. ``tool_names`` (the served tools' method names) lend their parts to a share
    ``config.served_tool_words`` of ``tool_example``'s made-up tools, and ``tool_arguments`` (the served pointers'
    object keys, :func:`~spacetools.policy.base_corpus.served_argument_keys`) as often their argument key; the
    ``tokenizer_texts`` with in-prompt examples frame ``config.served_examples`` of them. Returns the summary
    written to ``out_dir/summary.json``.
    """
    from tqdm.auto import tqdm

    config = config or BaseModelConfig()
    tokenizer_texts, tool_names, tool_arguments = list(tokenizer_texts), tuple(tool_names), tuple(tool_arguments)
    #: the profile's system prompts without in-prompt examples: context of the layout items, and of the probe's
    #: in-prompt copies
    system_prompts = layout_system_prompts(tokenizer_texts)
    #: the rest, those with in-prompt examples (phase 1's): the prompts of ``config.served_examples``
    example_prompts = [text for text in tokenizer_texts if text and text not in system_prompts]
    if steps is not None:
        config = dataclasses.replace(config, steps=steps)
    policy_config = policy_config or PolicyConfig()
    if policy_config.pretrained:
        raise ValueError(f"policy.pretrained is set ({policy_config.pretrained}): a pretrained policy is its own base "
                         "model, there is nothing to pre-train")
    if config.num_threads:
        torch.set_num_threads(config.num_threads)
    out_dir = Path(out_dir)
    checkpoint_dir = out_dir / "checkpoint"
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)

    start_step, state = 0, None
    if resume and (checkpoint_dir / "training_state.pt").exists():
        state = torch.load(checkpoint_dir / "training_state.pt", weights_only=False)
        recipe = _recipe(config, policy_config, tool_names, tool_arguments)
        if state.get("recipe", recipe) != recipe:
            logger.info("%s holds a run of another recipe: pre-training afresh", checkpoint_dir)
            state = None
        elif state["step"] >= config.steps or _out_of_budget(config, state.get("seconds", 0.0),
                                                             state.get("cpu_seconds", 0.0)):
            # a run that reached its steps or budget: asked again (the workflow reruns it after a change of the
            # code), it starts afresh rather than adding a step to the old model
            logger.info("%s holds a finished run: pre-training afresh", checkpoint_dir)
            state = None
    if state is not None:
        model, processor = load_policy(checkpoint_dir)
        optimizer = _make_optimizer(model, config)
        optimizer.load_state_dict(state["optimizer"])
        start_step = state["step"]
        position = tuple(state["position"]) if "position" in state else None
        spent, cpu_spent = state.get("seconds", 0.0), state.get("cpu_seconds", 0.0)
    else:
        position, spent, cpu_spent = None, 0.0, 0.0
        for stale in ("train_log.jsonl", "probe_log.jsonl"):  # an earlier run's
            (out_dir / stale).unlink(missing_ok=True)
        corpus = builtin_tokenizer_corpus(config.tokenizer_corpus_items, seed=config.seed,
                                          extra_texts=list(tokenizer_texts),
                                          compare_scratchpad=config.compare_scratchpad)
        model, processor = build_policy(policy_config, corpus=corpus)
        optimizer = _make_optimizer(model, config)
    tokenizer = processor.tokenizer

    batches = training_batches(tokenizer, config, start_step, position=position, processor=processor,
                               system_prompts=system_prompts if config.context_rate else (), tool_names=tool_names,
                               tool_arguments=tool_arguments,
                               example_prompts=example_prompts)

    logger.info("base model: forwards in %s", describe(config.autocast, model))
    log_path = out_dir / "train_log.jsonl"
    began, cpu_began = time.perf_counter(), time.process_time()
    probing, cpu_probing = 0.0, 0.0  # time of the in-training probes, left out of the training budget
    step, losses, tokens = start_step, [], 0
    bar = tqdm(total=config.steps, initial=start_step, disable=not progress, desc="base model", unit="step")
    with log_path.open("a") as log:
        while step < config.steps:
            batch = next(batches)
            losses.append(train_step(model, optimizer, batch, config.grad_clip, config.autocast))
            tokens += int(batch["attention_mask"].sum())
            step += 1
            bar.update(1)
            if config.probe_every and step % config.probe_every == 0 and step < config.steps:
                probe_start, probe_cpu_start = time.perf_counter(), time.process_time()
                # tool answers only in the final probe: ~7 s a probe of long conversations (+65 s a default base)
                curve = probe(model, processor, n=config.probe_every_items, num_examples=0,
                              system_prompts=system_prompts, tool_prompt=config.tool_prompt,
                              tool_answers=False, compare_scratchpad=config.compare_scratchpad).to_dict()
                curve.pop("examples")
                with (out_dir / "probe_log.jsonl").open("a") as probe_log:
                    probe_log.write(json.dumps({"step": step, **curve}) + "\n")
                probing += time.perf_counter() - probe_start
                cpu_probing += time.process_time() - probe_cpu_start
            # budgets count every invocation of a resumed run
            elapsed = spent + time.perf_counter() - began - probing
            cpu_elapsed = cpu_spent + time.process_time() - cpu_began - cpu_probing
            lr = config.learning_rate * learning_rate_factor(config, step, _budget_used(config, elapsed, cpu_elapsed))
            for group in optimizer.param_groups:
                group["lr"] = lr
            if step % config.log_every == 0 or step == config.steps:
                record = {"step": step, "loss": sum(losses) / len(losses), "lr": lr,
                          "seconds": elapsed, "cpu_seconds": cpu_elapsed, "tokens": tokens}
                log.write(json.dumps(record) + "\n")
                log.flush()
                bar.set_postfix(loss=f"{record['loss']:.3f}")
                losses = []
            out_of_time = _out_of_budget(config, elapsed, cpu_elapsed)
            if step % config.checkpoint_every == 0 or step == config.steps or out_of_time:
                save_policy(model, processor, checkpoint_dir)
                torch.save({"optimizer": optimizer.state_dict(), "step": step, "position": list(batches.position),
                            "seconds": elapsed, "cpu_seconds": cpu_elapsed,
                            "recipe": _recipe(config, policy_config, tool_names, tool_arguments)}, checkpoint_dir / "training_state.pt")
            if out_of_time:
                break
    bar.close()
    train_seconds = time.perf_counter() - began - probing
    train_cpu_seconds = time.process_time() - cpu_began - cpu_probing
    save_policy(model, processor, out_dir)
    probe_began = time.perf_counter()
    report = (probe(model, processor, n=config.probe_items, system_prompts=system_prompts,
                    tool_prompt=config.tool_prompt, compare_scratchpad=config.compare_scratchpad)
              if config.probe_items else None)
    probe_seconds = time.perf_counter() - probe_began
    usage = resource.getrusage(resource.RUSAGE_SELF)
    summary = {
        "steps": step, "start_step": start_step, "train_seconds": train_seconds, "train_cpu_seconds": train_cpu_seconds,
        # over every invocation of a resumed run (what the budget counts)
        "total_train_seconds": spent + train_seconds, "total_train_cpu_seconds": cpu_spent + train_cpu_seconds,
        "stopped_by_budget": step < config.steps,
        # the whole process: tokenizer, model build, training, probes
        "process_cpu_seconds": usage.ru_utime + usage.ru_stime,
        "seconds_per_step": train_seconds / max(1, step - start_step), "tokens": tokens,
        "parameters": count_parameters(model), "threads": torch.get_num_threads(),
        "load_average": list(os.getloadavg()),
        "probe_seconds": probe_seconds, "probe": report.to_dict() if report else None,
        "config": dataclasses.asdict(config), "policy": policy_config.to_dict(),
    }
    write_json_atomic(out_dir / "summary.json", summary)
    if report:
        write_json_atomic(out_dir / "probe.json", report.to_dict())
    return summary


def measure_train_step(model, batch_size: int = 8, sequence_length: int = 512, steps: int = 5, warmup: int = 2,
                       learning_rate: float = 1e-3) -> dict:
    """Median seconds per forward+backward+AdamW step on random text tokens, after warm-up; trains a copy.

    The median, because the first steps (allocator warm-up) and neighbours on a shared CPU give outliers.
    """
    import copy
    import statistics

    model = copy.deepcopy(model).train()
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=learning_rate)
    vocab = model.config.text_config.vocab_size
    generator = torch.Generator().manual_seed(0)
    ids = torch.randint(16, vocab, (batch_size, sequence_length), generator=generator)
    batch = {"input_ids": ids, "attention_mask": torch.ones_like(ids), "labels": ids}
    for _ in range(warmup):
        train_step(model, optimizer, batch)
    timings = []
    for _ in range(steps):
        start = time.perf_counter()
        train_step(model, optimizer, batch)
        timings.append(time.perf_counter() - start)
    seconds = statistics.median(timings)
    return {"batch_size": batch_size, "sequence_length": sequence_length, "seconds_per_step": seconds,
            "tokens_per_second": batch_size * sequence_length / seconds}


def layout_system_prompts(texts: Iterable[str]) -> list[str]:
    """The system prompts that frame the corpus's question-answer items in the real layout (``context_rate``).

    Those with in-prompt tool-use examples (phase 1's) are left out: a layout item answers directly, so under them
    the base would learn to pass the examples by. Measured on a base trained with them: phase-1 IRL made 1-4 tool
    calls in ~350 rollouts. In the corpus, examples appear only in ``tool_example`` items, which follow them.

    >>> from spacetools.agent.prompts import build_system_prompt
    >>> with_examples = build_system_prompt("tools", "<tools>\\n</tools>", examples=True)
    >>> layout_system_prompts([with_examples, "", build_system_prompt("cot")]) == [build_system_prompt("cot")]
    True
    """
    from ..agent.prompts import has_examples

    return [text for text in texts if text and not has_examples(text)]


def profile_prompt_texts(profile) -> list[str]:
    """The system prompts a profile's phases use (tools as served by ``profile.tools.config``), for the tokenizer.

    Every tool phase with its own tool list, in the profile's prompt style, plus the tool-free modes, so tool
    names, signatures and instructions tokenise compactly. No benchmark question or answer is in them.
    """
    from ..agent.prompts import profile_system_prompt
    from ..toolshed.config import method_specs

    specs = method_specs(profile.tools.config)
    texts = [profile_system_prompt(profile, specs, phase) for phase in ("phase1_irl", "stage2_irl", "sft")]
    texts += [profile_system_prompt(profile, None, mode=mode) for mode in ("direct", "cot")]
    return list(dict.fromkeys(texts))
