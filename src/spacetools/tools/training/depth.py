"""The default monocular depth model: a tiny U-Net predicting log metric depth, trained on our renders.

Input is RGB plus two pixel-coordinate channels (the table's perspective is a strong metric cue);
the loss is L1 on log depth plus a scale-invariant term. Focal length is not learned: every render
shares one vertical field of view, so the model stores the training split's FOV and scales it to the
input size (a focal head would only learn that constant; Depth Pro estimates it because photos vary).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional

from .common import MEAN, STD, finish_metrics, fit, mirror_batch, run_summary, step_budget, to_input
from .data import SplitArrays, load_split
from .loop import load_weights, save_weights
from .settings import DepthTrainConfig

__all__ = [
    "DepthPredictor",
    "DepthTrainConfig",
    "TinyDepthUNet",
    "depth_metrics",
    "evaluate_depth_model",
    "train_depth_model",
]

def _block(channels_in: int, channels_out: int) -> nn.Sequential:
    # One conv per level keeps a training step near 0.1 s on two CPU cores.
    return nn.Sequential(nn.Conv2d(channels_in, channels_out, 3, padding=1, bias=False),
                         nn.BatchNorm2d(channels_out), nn.SiLU())


class TinyDepthUNet(nn.Module):
    """Four-level U-Net (RGB + x/y coordinates in, log depth out at the input resolution)."""

    def __init__(self, base_channels: int = 16, initial_log_depth: float = 0.0):
        super().__init__()
        widths = [base_channels, base_channels * 2, base_channels * 4, base_channels * 6]
        self.encoders = nn.ModuleList()
        channels = 5
        for width in widths:
            self.encoders.append(_block(channels, width))
            channels = width
        self.decoders = nn.ModuleList(
            _block(widths[i + 1] + widths[i], widths[i]) for i in reversed(range(len(widths) - 1))
        )
        self.head = nn.Conv2d(widths[0], 1, 1)
        nn.init.zeros_(self.head.weight)
        nn.init.constant_(self.head.bias, initial_log_depth)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        batch, _, height, width = image.shape
        ys = torch.linspace(-1, 1, height, device=image.device).view(1, 1, height, 1).expand(batch, 1, height, width)
        xs = torch.linspace(-1, 1, width, device=image.device).view(1, 1, 1, width).expand(batch, 1, height, width)
        features, skips = torch.cat([image, xs, ys], dim=1), []
        for level, encoder in enumerate(self.encoders):
            if level:
                features = functional.max_pool2d(features, 2)
            features = encoder(features)
            skips.append(features)
        for decoder, skip in zip(self.decoders, reversed(skips[:-1]), strict=True):
            features = functional.interpolate(features, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            features = decoder(torch.cat([features, skip], dim=1))
        return self.head(features)[:, 0]


def _log_depth_targets(depth: np.ndarray, size: int) -> np.ndarray:
    return np.stack([cv2.resize(np.log(np.clip(d, 1e-3, None)), (size, size), interpolation=cv2.INTER_AREA)
                     for d in depth]).astype(np.float32)


class DepthPredictor:
    """A trained depth network with its preprocessing: ``predict(rgb) -> (depth m, focal px)``."""

    def __init__(self, model: TinyDepthUNet, config: dict):
        self.model, self.config = model.eval(), config
        self.size = int(config["image_size"])
        self.fov_deg = float(config["vertical_fov_deg"])
        self.max_depth = float(config.get("max_depth_m", 10.0))

    @classmethod
    def load(cls, directory: str | Path) -> DepthPredictor:
        model, config = load_weights(directory, lambda c: TinyDepthUNet(c["base_channels"]))
        return cls(model, config)

    def focal_length_px(self, height: int) -> float:
        return (height / 2.0) / math.tan(math.radians(self.fov_deg) / 2.0)

    def predict_batch(self, rgb: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, H, W) metric depth, predicted at the model size and resized back."""
        height, width = rgb.shape[1:3]
        with torch.no_grad():
            log_depth = self.model(torch.from_numpy(to_input(rgb, self.size)))[:, None]
            log_depth = functional.interpolate(log_depth, size=(height, width), mode="bilinear", align_corners=False)
        return np.clip(np.exp(log_depth[:, 0].numpy()), 1e-3, self.max_depth).astype(np.float32)

    def predict(self, rgb: np.ndarray) -> tuple[np.ndarray, float]:
        return self.predict_batch(rgb[None])[0], self.focal_length_px(rgb.shape[0])


def depth_metrics(predicted: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> dict:
    """AbsRel, δ<1.25 (and 1.25², 1.25³), RMSE and log10 error over ``valid`` pixels.

    >>> truth = np.ones((2, 2)); m = depth_metrics(truth * 1.1, truth, truth > 0)
    >>> round(m["abs_rel"], 3), m["delta_1.25"]
    (0.1, 1.0)
    """
    p, t = predicted[valid].astype(np.float64), truth[valid].astype(np.float64)
    ratio = np.maximum(p / t, t / p)
    return {
        "abs_rel": float(np.mean(np.abs(p - t) / t)),
        "delta_1.25": float(np.mean(ratio < 1.25)),
        "delta_1.25^2": float(np.mean(ratio < 1.25**2)),
        "delta_1.25^3": float(np.mean(ratio < 1.25**3)),
        "rmse_m": float(np.sqrt(np.mean((p - t) ** 2))),
        "log10": float(np.mean(np.abs(np.log10(p) - np.log10(t)))),
        "pixels": int(valid.sum()),
    }


def _valid_pixels(split: SplitArrays) -> np.ndarray:
    """Pixels that saw geometry (the far-plane background has no true depth)."""
    return (split.depth > 0) & (split.depth < split.far_m[:, None, None] - 0.01)


def evaluate_depth_model(predictor: DepthPredictor, split: SplitArrays, train_median_m: float | None = None,
                         batch_size: int = 64) -> dict:
    """Metrics on a split at its full resolution, with a constant-depth baseline for context."""
    predictions = np.concatenate([predictor.predict_batch(split.rgb[i : i + batch_size])
                                  for i in range(0, len(split), batch_size)])
    valid = _valid_pixels(split)
    metrics = depth_metrics(predictions, split.depth, valid)
    baseline = train_median_m if train_median_m is not None else float(np.median(split.depth[valid]))
    metrics["baseline_constant_abs_rel"] = depth_metrics(np.full_like(split.depth, baseline), split.depth, valid)["abs_rel"]
    focal = np.array([predictor.focal_length_px(split.rgb.shape[1])] * len(split))
    metrics["focal_abs_rel"] = float(np.mean(np.abs(focal - split.focal_length_px) / split.focal_length_px))
    metrics["scenes"] = len(split)
    return metrics


def train_depth_model(train_dir: str | Path, out_dir: str | Path, config: DepthTrainConfig | dict | None = None,
                      test_dir: str | Path | None = None, metrics_path: str | Path | None = None,
                      progress: bool = True) -> dict:
    """Train the depth U-Net on ``train_dir``'s renders; weights to ``out_dir``, metrics on ``test_dir``.

    Resumes from ``out_dir/checkpoint.pt``. Returns (and writes to ``metrics_path`` when given) the
    accuracy dict: AbsRel, δ<1.25, ... on the test split plus training time and sizes.
    """
    config = config if isinstance(config, DepthTrainConfig) else DepthTrainConfig.from_dict(config)
    torch.manual_seed(config.seed)
    loaded = time.perf_counter()
    train = load_split(train_dir, config.max_train_scenes)
    inputs = to_input(train.rgb, config.image_size)
    targets = _log_depth_targets(train.depth, config.image_size)
    loaded = time.perf_counter() - loaded
    steps = step_budget(config.steps, config.max_epochs, len(train), config.batch_size)
    fov = np.degrees(2.0 * np.arctan(train.rgb.shape[1] / 2.0 / train.focal_length_px))
    if np.ptp(fov) > 0.5:
        raise ValueError(f"{train_dir}: renders with different fields of view ({fov.min():.1f}-{fov.max():.1f} deg); "
                         "the default depth model assumes one camera")
    model = TinyDepthUNet(config.base_channels, initial_log_depth=float(np.median(targets)))
    inputs_t, targets_t = torch.from_numpy(inputs), torch.from_numpy(targets)

    def loss_fn(net: nn.Module, rng: np.random.Generator):
        index = torch.from_numpy(rng.integers(0, len(inputs_t), config.batch_size))
        image, target, _ = mirror_batch(rng, inputs_t[index], targets_t[index])
        gain = torch.from_numpy(rng.uniform(0.85, 1.15, (config.batch_size, 1, 1, 1)).astype(np.float32))
        image = image * gain + (gain - 1.0) * torch.from_numpy(MEAN / STD).view(1, 3, 1, 1)  # brightness jitter
        difference = net(image) - target
        l1 = difference.abs().mean()
        scale_invariant = torch.sqrt((difference**2).mean() - 0.85 * difference.mean() ** 2 + 1e-8)
        return l1 + 0.5 * scale_invariant, {"l1_log": float(l1.detach())}

    out_dir = Path(out_dir)
    history = fit(model, loss_fn, out_dir, steps, config, "depth", progress)
    model_config = {
        "kind": "tiny_depth_unet",
        "image_size": config.image_size,
        "base_channels": config.base_channels,
        "vertical_fov_deg": float(np.median(fov)),
        "max_depth_m": float(train.far_m.max()),
        "train_scenes": len(train),
        "steps": steps,
        "parameters": sum(p.numel() for p in model.parameters()),
    }
    save_weights(model, model_config, out_dir)
    metrics = {"tool": "depth_estimator", "backend": "learned", "model": str(out_dir), **model_config,
               **run_summary(history, loaded, config)}

    def evaluate(test: SplitArrays) -> dict:
        train_median = float(np.median(train.depth[_valid_pixels(train)]))
        return evaluate_depth_model(DepthPredictor(model, model_config), test, train_median)

    return finish_metrics(metrics, evaluate, test_dir, config.max_test_scenes, metrics_path)
