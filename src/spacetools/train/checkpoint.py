"""Checkpoints of a training run: ``checkpoints/step-N/`` holds the policy (HF dir) and the trainer state.

A checkpoint is written under ``step-N.partial`` and renamed when complete, so a run killed while saving resumes
from the previous one; the two newest are kept. The state holds optimiser, scheduler and RNG states; GRPO's
sampling streams are keyed by (seed, rollout id, turn), so a resumed run draws the same rollouts.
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

__all__ = ["latest_checkpoint", "load_state", "save_state"]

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
