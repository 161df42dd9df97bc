"""What the depth and pointer trainers share around the loop: input normalisation, the step budget, the
mirror augmentation, and a run's fit / report / test-and-write tail.

The networks and their losses stay in ``depth`` and ``pointing``; only code both run identically lives
here, so a change to the normalisation, the metrics fields or the metrics file reaches both tool models.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from .data import SplitArrays, load_split
from .loop import run_training, write_json

__all__ = ["MEAN", "STD", "finish_metrics", "fit", "mirror_batch", "run_summary", "step_budget", "to_input"]

MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


def to_input(rgb: np.ndarray, size: int) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, 3, size, size) float32, area-resized and ImageNet-normalised.

    >>> to_input(np.zeros((2, 8, 6, 3), np.uint8), 4).shape
    (2, 3, 4, 4)
    """
    resized = np.stack([cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA) for image in rgb])
    return ((resized.astype(np.float32) / 255.0 - MEAN) / STD).transpose(0, 3, 1, 2)


def step_budget(steps: int, max_epochs: float, examples: int, batch_size: int) -> int:
    """``steps``, capped at ``max_epochs`` passes over ``examples`` (at least one step).

    >>> step_budget(400, 40.0, 30, 12), step_budget(400, 1.0, 5, 12), step_budget(50, 40.0, 30, 12)
    (100, 1, 50)
    """
    return max(1, min(steps, int(max_epochs * examples / batch_size)))


def mirror_batch(rng: np.random.Generator, image: torch.Tensor,
                 target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mirror a random half of a batch left-right: images (B, C, H, W) with their targets (B, H, W).

    Returns the batch and the (B,) flip mask (for what else must follow the mirror, e.g. the wording).

    >>> image = torch.arange(4.0).view(1, 1, 2, 2).repeat(4, 1, 1, 1)
    >>> image, target, flip = mirror_batch(np.random.default_rng(0), image, image[:, 0].clone())
    >>> flip.tolist(), image[flip][0, 0].tolist(), bool((target[flip] == image[flip][:, 0]).all())
    ([False, True, True, True], [[1.0, 0.0], [3.0, 2.0]], True)
    """
    flip = torch.from_numpy(rng.random(len(image)) < 0.5)
    image = torch.where(flip[:, None, None, None], image.flip(-1), image)
    target = torch.where(flip[:, None, None], target.flip(-1), target)
    return image, target, flip


def fit(model: torch.nn.Module, loss_fn: Callable, out_dir: Path, steps: int, config: Any, desc: str,
        progress: bool) -> dict:
    """:func:`~.loop.run_training` with a train config's optimiser, seed and checkpoint knobs."""
    return run_training(model, loss_fn, out_dir, steps, config.learning_rate, config.weight_decay, config.seed,
                        config.checkpoint_every, desc=desc, progress=progress)


def run_summary(history: dict, load_seconds: float, config: Any) -> dict:
    """The metrics fields every tool-model training reports on its run: times, resume point, loss, config."""
    return {"train_seconds": history["seconds"], "load_seconds": round(load_seconds, 2),
            "resumed_from": history["resumed_from"], "final_loss": history["final_loss"],
            "config": dataclasses.asdict(config)}


def finish_metrics(metrics: dict, evaluate: Callable[[SplitArrays], dict], test_dir: str | Path | None,
                   max_test_scenes: int | None, metrics_path: str | Path | None) -> dict:
    """Add ``"test": evaluate(test split)`` given a ``test_dir``; write to ``metrics_path`` if given."""
    if test_dir is not None:
        metrics["test"] = evaluate(load_split(test_dir, max_test_scenes))
    if metrics_path is not None:
        write_json(metrics, metrics_path)
    return metrics
