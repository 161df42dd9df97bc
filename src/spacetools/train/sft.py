"""Supervised fine-tuning on multi-turn (tool) dialogues with TRL's ``SFTTrainer`` and our collator.

TRL's own vision collator puts images only where its placeholders are (``prepare_multimodal_messages`` skips
tool turns) and builds the assistant mask from the template; our teaching traces carry images in tool turns
too. So the trainer gets :class:`ConversationCollator`, which encodes each dialogue with
:func:`~spacetools.train.sequences.encode_conversation`: labels on every assistant turn (its ``<|im_end|>``
included), user/tool/system tokens and images masked (-100). The vision encoder and projector are frozen
(``trainable: llm``, as in the paper). The model ignores the batches' right-padding attention mask
(:func:`~spacetools.policy.scoring.right_padding_mask_dropped`), so SDPA runs its causal kernel. Checkpoints,
resume, schedulers and multi-GPU come from the HF Trainer.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from spacetools.policy.precision import autocast_dtype, describe
from spacetools.policy.scoring import right_padding_mask_dropped
from spacetools.train.checkpoint import last_trainer_checkpoint, load_weights
from spacetools.train.sequences import collate_sequences, encode_conversation

__all__ = ["ConversationCollator", "SFTRunConfig", "prepare_sft_dataset", "train_sft"]

logger = logging.getLogger(__name__)


class ConversationCollator:
    """Rows ``{"messages": json}`` -> padded ``input_ids``/``labels``/pixels; labels only on assistant tokens."""

    def __init__(self, processor: Any):
        self.processor = processor

    def __call__(self, rows: Sequence[dict]) -> dict:
        sequences = [encode_conversation(self.processor, _messages(row)) for row in rows]
        pad = self.processor.tokenizer.pad_token_id or 0
        batch = collate_sequences(sequences, padding_side="right", pad_id=pad)
        labels = batch["input_ids"].clone()
        labels[batch.pop("loss_mask") == 0] = -100
        batch["labels"] = labels
        return batch


def _messages(row: dict) -> list[dict]:
    value = row["messages"]
    return json.loads(value) if isinstance(value, str) else value


def prepare_sft_dataset(conversations: Sequence[list[dict]], processor: Any, max_length: int, limit: int = 0):
    """A ``datasets.Dataset`` of conversations that fit ``max_length`` tokens (longer ones are dropped, logged)."""
    from datasets import Dataset

    rows, dropped, no_target = [], 0, 0
    for conversation in conversations:
        try:
            sequence = encode_conversation(processor, conversation)
        except Exception as error:  # noqa: BLE001 (a broken row never stops training)
            logger.warning("skipped a conversation that could not be encoded: %s", error)
            dropped += 1
            continue
        if sequence.num_targets == 0:
            no_target += 1
            continue
        if len(sequence) > max_length:
            dropped += 1
            continue
        rows.append({"messages": json.dumps(conversation, ensure_ascii=False), "length": len(sequence),
                     "targets": sequence.num_targets})
        if limit and len(rows) >= limit:
            break
    if dropped or no_target:
        logger.warning("SFT data: kept %d, dropped %d over %d tokens or unreadable, %d without assistant turns",
                       len(rows), dropped, max_length, no_target)
    if not rows:
        raise ValueError("no SFT example fits: check the data path and max_prompt_length + max_response_length")
    return Dataset.from_list(rows)


class SFTRunConfig:
    """The SFT knobs of a profile's ``sft`` section (``TrainPhaseConfig``) plus run options."""

    #: Fields taken from the phase as they are (``max_length`` is the phase's prompt + response budget).
    PHASE_FIELDS = ("batch_size", "learning_rate", "epochs", "max_steps", "warmup_ratio", "lr_scheduler",
                    "gradient_accumulation_steps", "samples", "trainable", "save_every", "weight_decay",
                    "max_grad_norm", "log_every", "gradient_checkpointing", "autocast")

    def __init__(self, phase: Any, seed: int = 0, **overrides: Any):
        for name in self.PHASE_FIELDS:
            setattr(self, name, getattr(phase, name))
        self.max_length = phase.max_prompt_length + phase.max_response_length
        self.seed = seed
        for key, value in overrides.items():
            setattr(self, key, value)


def _log_callback(log: Any):
    from transformers import TrainerCallback

    class CSVLogCallback(TrainerCallback):
        """Trainer logs -> ``log.csv`` (step, loss, lr, grad norm, step time)."""

        def __init__(self):
            self.step_started = time.perf_counter()
            self.step_seconds: list[float] = []

        def on_step_begin(self, args, state, control, **kwargs):
            self.step_started = time.perf_counter()

        def on_step_end(self, args, state, control, **kwargs):
            self.step_seconds.append(time.perf_counter() - self.step_started)

        def on_train_begin(self, args, state, control, **kwargs):
            # A resume: the checkpoint's own history (trainer_state.json) restores the rows up to its step when the
            # CSV lost them (a workflow manager deletes a rerun job's log.csv before it starts).
            kept = [row for row in log.rows if row.get("step", 0) <= state.global_step]
            saved = [self._row(entry) for entry in state.log_history if "loss" in entry]
            log.resume(state.global_step, saved if len(saved) > len(kept) else None)

        @staticmethod
        def _row(entry: dict) -> dict:
            row = {"step": entry.get("step"), "epoch": entry.get("epoch"), "loss": entry.get("loss"),
                   "learning_rate": entry.get("learning_rate"), "grad_norm": entry.get("grad_norm"),
                   "token_accuracy": entry.get("mean_token_accuracy")}
            return {k: float(v) if isinstance(v, (int, float)) else v for k, v in row.items() if v is not None}

        def on_log(self, args, state, control, logs=None, **kwargs):
            if not state.is_world_process_zero or not logs or "loss" not in logs:
                return
            row = self._row({**logs, "step": state.global_step})
            if self.step_seconds:
                row["time_step_s"] = sum(self.step_seconds) / len(self.step_seconds)
                self.step_seconds = []
            log.append(row)

    return CSVLogCallback()


def train_sft(model: Any, processor: Any, conversations: Sequence[list[dict]], config: SFTRunConfig,
              out_dir: str | os.PathLike, progress: bool = True) -> Path:
    """Fine-tune ``model`` on ``conversations``; resumes from ``out_dir/checkpoints``; writes ``out_dir/final``."""
    from trl import SFTConfig, SFTTrainer

    from spacetools.policy import freeze_vision_tower, save_policy
    from spacetools.train.metrics import TrainingLog, plot_curves

    out_dir = Path(out_dir)
    if config.trainable == "llm":
        freeze_vision_tower(model)
    dataset = prepare_sft_dataset(conversations, processor, config.max_length, limit=config.samples)
    logger.info("SFT on %d conversations (%d target tokens), forwards in %s", len(dataset), sum(dataset["targets"]),
                describe(config.autocast, "cuda" if torch.cuda.is_available() else "cpu"))
    checkpoints = out_dir / "checkpoints"
    arguments = SFTConfig(
        output_dir=str(checkpoints), per_device_train_batch_size=config.batch_size,
        gradient_accumulation_steps=config.gradient_accumulation_steps, learning_rate=config.learning_rate,
        num_train_epochs=config.epochs, max_steps=config.max_steps if config.max_steps > 0 else -1,
        lr_scheduler_type=config.lr_scheduler, warmup_steps=config.warmup_ratio, weight_decay=config.weight_decay,
        max_grad_norm=config.max_grad_norm, logging_steps=config.log_every, save_steps=config.save_every,
        save_total_limit=2, save_only_model=False, report_to=[],
        use_cpu=not torch.cuda.is_available(), seed=config.seed, data_seed=config.seed,
        dataset_kwargs={"skip_prepare_dataset": True}, remove_unused_columns=False, packing=False,
        dataloader_num_workers=0, disable_tqdm=not progress, max_length=None,
        # Mixed precision through accelerate: the forward under autocast, float32 weights and optimiser.
        bf16=autocast_dtype(config.autocast, "cuda" if torch.cuda.is_available() else "cpu") is not None, fp16=False,
        gradient_checkpointing=config.gradient_checkpointing,
        # Batches of similar lengths (the dataset's "length" column): dialogues range 0.4k-2k tokens, and padding
        # every batch to its longest costs a CPU run about a quarter of its tokens.
        train_sampling_strategy="group_by_length", length_column_name="length",
    )
    # Our log (not HF's callback) writes TensorBoard scalars, so SFT and GRPO runs share out_dir/tensorboard/.
    log = TrainingLog(out_dir, tensorboard=int(os.environ.get("RANK", "0")) == 0)
    trainer = SFTTrainer(model=model, args=arguments, train_dataset=dataset, processing_class=processor,
                         data_collator=ConversationCollator(processor), callbacks=[_log_callback(log)])
    resume = last_trainer_checkpoint(checkpoints, set_aside=trainer.is_world_process_zero())
    if resume:
        logger.info("resuming SFT from %s", resume)
        # The Trainer's own resume reads the checkpoint's tensors with load_state_dict(strict=False) and no key
        # mapping, which for a Qwen2.5-VL loads none of them (one warning): a killed SFT went on from its initial
        # weights. DeepSpeed and FSDP restore their own sharded state.
        if not (trainer.is_deepspeed_enabled or trainer.is_fsdp_enabled):
            load_weights(resume, trainer.accelerator.unwrap_model(trainer.model))
            logger.info("weights of %s loaded through from_pretrained's key mapping; the Trainer's 'missing keys' "
                        "warning that follows is its own second load, which maps no key and changes nothing",
                        resume.name)
    # Right-padded batches need no attention mask under the causal one (same loss; 1.3-1.5x a step here).
    try:
        with right_padding_mask_dropped(model):
            trainer.train(resume_from_checkpoint=str(resume) if resume else None)
    finally:
        if arguments.bf16:
            # accelerate keeps one AcceleratorState a process: every later Accelerator() (GRPO's, in the same
            # process) would inherit bf16 and wrap its model's forward, generation included, in autocast.
            from accelerate.state import AcceleratorState

            AcceleratorState._reset_state(reset_partial_state=False)  # the distributed state stays
    final = out_dir / "final"
    if trainer.is_world_process_zero():
        temporary = out_dir / "final.partial"
        shutil.rmtree(temporary, ignore_errors=True)
        save_policy(trainer.accelerator.unwrap_model(trainer.model), processor, temporary)
        shutil.rmtree(final, ignore_errors=True)
        os.replace(temporary, final)
        plot_curves(log.rows, out_dir / "curves.png", title=f"SFT {out_dir.name}")
    log.close()
    trainer.accelerator.wait_for_everyone()
    return final
