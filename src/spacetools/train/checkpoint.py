"""Checkpoints of a training run: ``checkpoints/step-N/`` holds the policy (HF dir) and the trainer state.

A checkpoint is written under ``step-N.partial`` and renamed when complete, so a run killed while saving resumes
from the previous one; the two newest are kept. The state holds optimiser, scheduler and RNG states; GRPO's
sampling streams are keyed by (seed, rollout id, turn), so a resumed run draws the same rollouts.

SFT's checkpoints are the HF Trainer's ``checkpoint-N/``, which it writes in place, ``trainer_state.json`` last:
:func:`last_trainer_checkpoint` resumes from the newest one that has it and sets newer, unfinished ones aside.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["last_trainer_checkpoint", "latest_checkpoint", "load_state", "save_state"]

_STEP = re.compile(r"^step-(\d+)$")
STATE_FILE = "trainer_state.pt"


def _checkpoints(out_dir: str | os.PathLike) -> list[tuple[int, Path]]:
    folder = Path(out_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    found = []
    for child in folder.iterdir():
        match = _STEP.match(child.name)
        if match and (child / STATE_FILE).exists():
            found.append((int(match.group(1)), child))
    return sorted(found)


def latest_checkpoint(out_dir: str | os.PathLike) -> Path | None:
    """The newest complete checkpoint of a run, or None."""
    found = _checkpoints(out_dir)
    return found[-1][1] if found else None


_TRAINER_STEP = re.compile(r"^checkpoint-(\d+)$")
#: The file the HF Trainer writes last into a checkpoint.
TRAINER_STATE_FILE = "trainer_state.json"


def last_trainer_checkpoint(folder: str | os.PathLike, set_aside: bool = True) -> Path | None:
    """The newest complete HF Trainer checkpoint (``checkpoint-N/`` with its ``trainer_state.json``) in ``folder``.

    ``transformers.trainer_utils.get_last_checkpoint`` takes the newest ``checkpoint-N/`` whatever it holds, and
    the Trainer writes one in place (weights, optimiser, RNG, then its state): a run killed while saving left one
    that every later resume failed on. Newer unfinished ones move to ``folder/stale-<time>/`` (never deleted), so
    the Trainer's rotation of old checkpoints does not count them (``set_aside``: the main process only).
    """
    import logging

    from spacetools.io import stale_path

    folder = Path(folder)
    if not folder.is_dir():
        return None
    steps = sorted((int(m.group(1)), child) for child in folder.iterdir()
                   if child.is_dir() and (m := _TRAINER_STEP.match(child.name)))
    complete = [(step, path) for step, path in steps if (path / TRAINER_STATE_FILE).is_file()]
    last = complete[-1] if complete else None
    unfinished = [path for step, path in steps
                  if not (path / TRAINER_STATE_FILE).is_file() and (last is None or step > last[0])]
    if unfinished and set_aside:
        aside = stale_path(folder, "stale")
        aside.mkdir(parents=True)
        for path in unfinished:
            os.replace(path, aside / path.name)
        logging.getLogger(__name__).warning("%s: %s had no %s (a save cut off); moved to %s", folder,
                                            ", ".join(p.name for p in unfinished), TRAINER_STATE_FILE, aside)
    return last[1] if last else None


LOG_ROWS_FILE = "log_rows.json"


def save_state(out_dir: str | os.PathLike, step: int, model: Any, processor: Any, optimizer: Any, scheduler: Any,
               keep: int = 2, log_rows: list[dict] | None = None) -> Path:
    """Write ``checkpoints/step-<step>/`` atomically (policy + trainer state + the log's rows so far) and prune
    older ones."""
    from spacetools.policy import save_policy

    folder = Path(out_dir) / "checkpoints"
    final = folder / f"step-{step:06d}"
    partial = folder / f"step-{step:06d}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    save_policy(model, processor, partial)
    state = {"step": step, "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
             "rng": {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}}
    torch.save(state, partial / STATE_FILE)
    if log_rows is not None:
        (partial / LOG_ROWS_FILE).write_text(json.dumps(log_rows))
    shutil.rmtree(final, ignore_errors=True)
    os.replace(partial, final)
    for _, old in _checkpoints(out_dir)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def saved_log_rows(checkpoint: str | os.PathLike) -> list[dict]:
    """The log rows a checkpoint holds (empty for checkpoints written before they held them)."""
    path = Path(checkpoint) / LOG_ROWS_FILE
    return json.loads(path.read_text()) if path.exists() else []


def load_weights(checkpoint: str | os.PathLike, model: Any) -> None:
    """A saved policy's weights into ``model`` in place, through ``from_pretrained``'s key mapping (strict).

    A Qwen2.5-VL folder holds its keys in the hub layout (``model.layers.*``, ``visual.*``), which the model names
    ``model.language_model.layers.*`` and ``model.visual.*`` in memory: a plain ``load_state_dict`` of the file's
    tensors loads none of them.
    """
    from spacetools.policy import load_policy

    saved, _ = load_policy(checkpoint)
    model.load_state_dict(saved.state_dict())


def load_state(checkpoint: str | os.PathLike, model: Any, optimizer: Any, scheduler: Any) -> int:
    """Load a checkpoint into ``model``/``optimizer``/``scheduler`` in place; returns its step."""
    checkpoint = Path(checkpoint)
    load_weights(checkpoint, model)
    state = torch.load(checkpoint / STATE_FILE, weights_only=False)
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    rng = state.get("rng", {})
    if "python" in rng:
        random.setstate(rng["python"])
    if "numpy" in rng:
        np.random.set_state(rng["numpy"])
    if "torch" in rng:
        torch.set_rng_state(rng["torch"])
    return int(state["step"])
