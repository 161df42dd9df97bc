"""The two default pointers: text-conditioned heatmap networks trained on our scenes' referring expressions.

``film`` (point1): a CNN whose features are FiLM-modulated by a frozen MiniLM sentence embedding.
``xattn`` (point2): another CNN (dilated, wider stem) whose feature map cross-attends over a bi-GRU
word encoder trained from scratch, with horizontal flips (left/right swapped in the text) and colour
jitter. Both predict a distribution over a 32x32 grid; the target spreads equal mass over each
referred object's mask, so one argmax points at one object and local maxima point at all of them.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional

from .common import finish_metrics, fit, mirror_batch, run_summary, step_budget, to_input
from .data import PointingQuery, SplitArrays, free_space_queries, load_split, normalise_text, pointing_queries
from .loop import load_weights, save_weights
from .settings import PointerTrainConfig
from .text import MiniLMEncoder, WordVocabulary, mirror_text

__all__ = [
    "CrossAttentionPointerNet",
    "FiLMPointerNet",
    "PointerPredictor",
    "PointerTrainConfig",
    "evaluate_pointer",
    "heatmap_peaks",
    "train_pointer",
]



def _conv(channels_in: int, channels_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(channels_in, channels_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(channels_out),
        nn.SiLU(),
    )


def _with_coordinates(image: torch.Tensor) -> torch.Tensor:
    batch, _, height, width = image.shape
    ys = torch.linspace(-1, 1, height).view(1, 1, height, 1).expand(batch, 1, height, width)
    xs = torch.linspace(-1, 1, width).view(1, 1, 1, width).expand(batch, 1, height, width)
    return torch.cat([image, xs, ys], dim=1)


class FiLMPointerNet(nn.Module):
    """Stride-2 CNN to 16x16, FiLM by the sentence embedding at 16x16 and 32x32, logits at 32x32."""

    def __init__(self, width: int = 40, text_dim: int = 384):
        super().__init__()
        self.stem = _conv(5, width // 2, stride=2)  # 64 -> 32
        self.down = _conv(width // 2, width, stride=2)  # 32 -> 16
        self.middle = nn.ModuleList([_conv(width, width), _conv(width, width)])
        self.up = _conv(width + width // 2, width // 2)
        self.text = nn.Sequential(nn.Linear(text_dim, 128), nn.SiLU())
        self.film = nn.ModuleList([nn.Linear(128, 2 * width), nn.Linear(128, 2 * width), nn.Linear(128, width)])
        for layer in self.film:
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)
        self.head = nn.Conv2d(width // 2, 1, 1)

    @staticmethod
    def _modulate(features: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        gamma, beta = film.chunk(2, dim=1)
        return features * (1 + gamma[:, :, None, None]) + beta[:, :, None, None]

    def forward(self, image: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        conditioning = self.text(text)
        skip = self.stem(_with_coordinates(image))
        features = self.down(skip)
        for layer, film in zip(self.middle, self.film[:2], strict=True):
            features = self._modulate(layer(features), film(conditioning))
        features = functional.interpolate(features, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        features = self.up(torch.cat([features, skip], dim=1))
        features = self._modulate(features, self.film[2](conditioning))
        return self.head(features)[:, 0]


class CrossAttentionPointerNet(nn.Module):
    """Dilated CNN to 16x16 whose positions attend over bi-GRU word states; gated fusion, logits at 32x32."""

    def __init__(self, vocabulary_size: int, width: int = 40, word_dim: int = 64):
        super().__init__()
        self.embedding = nn.Embedding(vocabulary_size, word_dim, padding_idx=0)
        self.gru = nn.GRU(word_dim, width // 2, batch_first=True, bidirectional=True)
        self.stem = nn.Sequential(_conv(5, width // 2), _conv(width // 2, width // 2, stride=2))  # 64 -> 32
        self.down = _conv(width // 2, width, stride=2)  # 32 -> 16
        self.context = nn.Sequential(_conv(width, width, dilation=2), _conv(width, width, dilation=4))
        self.attention = nn.MultiheadAttention(width, num_heads=4, batch_first=True)
        self.gate = nn.Linear(width, width)
        self.fuse = _conv(2 * width, width)
        self.up = _conv(width + width // 2, width // 2)
        self.head = nn.Conv2d(width // 2, 1, 1)

    def forward(self, image: torch.Tensor, word_ids: torch.Tensor) -> torch.Tensor:
        lengths = (word_ids > 0).sum(1).clamp(min=1)
        words, _ = self.gru(self.embedding(word_ids))
        padding = torch.arange(word_ids.shape[1])[None] >= lengths[:, None]
        sentence = (words * (~padding)[:, :, None]).sum(1) / lengths[:, None]
        skip = self.stem(_with_coordinates(image))
        features = self.context(self.down(skip))
        batch, channels, height, width = features.shape
        queries = features.flatten(2).transpose(1, 2)
        attended, _ = self.attention(queries, words, words, key_padding_mask=padding)
        attended = attended * torch.sigmoid(self.gate(sentence))[:, None, :]
        attended = attended.transpose(1, 2).reshape(batch, channels, height, width)
        features = self.fuse(torch.cat([features, attended], dim=1))
        features = functional.interpolate(features, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.head(self.up(torch.cat([features, skip], dim=1)))[:, 0]


def _build(config: dict) -> nn.Module:
    if config["architecture"] == "film":
        return FiLMPointerNet(config["width"])
    return CrossAttentionPointerNet(len(config["vocabulary"]) + 2, config["width"])


def heatmap_peaks(probabilities: np.ndarray, relative_threshold: float = 0.2, max_points: int = 10,
                  min_separation: float = 2.0) -> list[tuple[float, float, float]]:
    """Local maxima of a grid distribution as normalised ``(x, y, mass)``, strongest first.

    Each peak is refined to the mass-weighted centre of its 3x3 window (sub-cell precision); peaks
    under ``relative_threshold`` of the strongest window mass, or closer than ``min_separation``
    cells to a stronger one, are dropped.

    >>> grid = np.zeros((8, 8)); grid[2, 2] = 0.6; grid[6, 5] = 0.4
    >>> [(round(x, 4), round(y, 4)) for x, y, _ in heatmap_peaks(grid)]
    [(0.3125, 0.3125), (0.6875, 0.8125)]
    """
    height, width = probabilities.shape
    window = cv2.boxFilter(probabilities.astype(np.float32), -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    window += 1e-4 * probabilities.astype(np.float32)  # break plateaus (a lone spike) towards the spike
    dilated = cv2.dilate(window, np.ones((3, 3), np.uint8))
    rows, columns = np.nonzero((window >= dilated) & (window > 0))
    order = np.argsort(-window[rows, columns], kind="stable")
    strongest = float(window[rows[order[0]], columns[order[0]]]) if len(order) else 0.0
    peaks: list[tuple[float, float, float]] = []
    kept: list[tuple[float, float]] = []
    for k in order:
        row, column = int(rows[k]), int(columns[k])
        mass = float(window[row, column])
        if mass < relative_threshold * strongest or len(peaks) >= max_points:
            break
        top, left = max(0, row - 1), max(0, column - 1)
        patch = probabilities[top : row + 2, left : column + 2].astype(np.float64)
        grid_rows, grid_columns = np.mgrid[top : top + patch.shape[0], left : left + patch.shape[1]]
        total = patch.sum() or 1.0
        centre_row, centre_column = (grid_rows * patch).sum() / total, (grid_columns * patch).sum() / total
        if any((centre_row - r) ** 2 + (centre_column - c) ** 2 < min_separation**2 for r, c in kept):
            continue
        kept.append((centre_row, centre_column))
        peaks.append((float((centre_column + 0.5) / width), float((centre_row + 0.5) / height), mass))
    return peaks


class PointerPredictor:
    """A trained pointer with its text encoder: ``heatmaps(rgb, texts) -> (K, 32, 32)`` probabilities."""

    def __init__(self, model: nn.Module, config: dict, encoder: MiniLMEncoder | None = None):
        self.model, self.config = model.eval(), config
        self.size = int(config["image_size"])
        self.architecture = config["architecture"]
        self.vocabulary = WordVocabulary(config["vocabulary"]) if self.architecture == "xattn" else None
        self.encoder = encoder or (MiniLMEncoder() if self.architecture == "film" else None)

    @classmethod
    def load(cls, directory: str | Path) -> PointerPredictor:
        model, config = load_weights(directory, _build)
        return cls(model, config)

    def encode_texts(self, texts: list[str]) -> torch.Tensor:
        texts = [normalise_text(t) for t in texts]
        if self.architecture == "film":
            return torch.from_numpy(self.encoder.encode(texts))
        return torch.from_numpy(self.vocabulary.encode(texts))

    def heatmaps(self, rgb: np.ndarray, texts: list[str], scene_index: np.ndarray | None = None) -> np.ndarray:
        """Probabilities over the grid for each text; ``rgb`` is one image or (N, H, W, 3) with ``scene_index``."""
        images = torch.from_numpy(to_input(rgb if rgb.ndim == 4 else rgb[None], self.size))
        index = torch.zeros(len(texts), dtype=torch.long) if scene_index is None else torch.as_tensor(scene_index)
        with torch.no_grad():
            logits = self.model(images[index], self.encode_texts(texts))
        return torch.softmax(logits.flatten(1), dim=1).view(logits.shape).numpy()


def _object_fractions(split: SplitArrays, grid: int) -> np.ndarray:
    """(N, K, grid, grid) float16: fraction of each grid cell covered by each object's visible mask."""
    most = max(len(objects) for objects in split.objects)
    fractions = np.zeros((len(split), most, grid, grid), np.float16)
    for scene in range(len(split)):
        for index in range(len(split.objects[scene])):
            mask = (split.instance[scene] == index).astype(np.float32)
            if mask.any():
                fractions[scene, index] = cv2.resize(mask, (grid, grid), interpolation=cv2.INTER_AREA)
    return fractions


def _targets(fractions: np.ndarray, queries: list[PointingQuery]) -> np.ndarray:
    grid = fractions.shape[2:]
    targets = np.zeros((len(queries), *grid), np.float32)
    for row, query in enumerate(queries):
        if query.region is not None:  # free space: equal mass over the region's cells
            cells = cv2.resize(query.region.astype(np.float32), grid[::-1], interpolation=cv2.INTER_AREA)
            targets[row] = cells / max(cells.sum(), 1e-6)
            continue
        for index in query.targets:
            cells = fractions[query.scene, index].astype(np.float32)
            targets[row] += cells / max(cells.sum(), 1e-6) / len(query.targets)
    return targets


def _flip_cells(fractions: np.ndarray) -> np.ndarray:
    return fractions[..., ::-1]


def train_pointer(train_dir: str | Path, out_dir: str | Path, config: PointerTrainConfig | dict | None = None,
                  test_dir: str | Path | None = None, metrics_path: str | Path | None = None,
                  name: str = "pointer", progress: bool = True) -> dict:
    """Train one pointer on ``train_dir``'s queries; weights to ``out_dir``, accuracy on ``test_dir``.

    Resumes from ``out_dir/checkpoint.pt``; returns (and writes to ``metrics_path``) the accuracy dict.
    """
    config = config if isinstance(config, PointerTrainConfig) else PointerTrainConfig.from_dict(config)
    torch.manual_seed(config.seed)
    loaded = time.perf_counter()
    train = load_split(train_dir, config.max_train_scenes)
    queries = pointing_queries(train)
    if not queries:
        raise ValueError(f"{train_dir}: no pointing queries (no visible objects with referring expressions)")
    queries += free_space_queries(train, config.free_space_per_scene, seed=config.seed)
    grid = config.image_size // 2
    images = torch.from_numpy(to_input(train.rgb, config.image_size))
    fractions = _object_fractions(train, grid)
    targets = torch.from_numpy(_targets(fractions, queries))
    scenes = torch.tensor([q.scene for q in queries])
    texts = [q.text for q in queries]
    model_config = {"architecture": config.architecture, "image_size": config.image_size, "width": config.width,
                    "grid": grid, "vocabulary": []}
    if config.architecture == "film":
        encoder = MiniLMEncoder()
        text_inputs = torch.from_numpy(encoder.encode(texts))
        mirrored_inputs = None
    else:
        encoder = None
        vocabulary = WordVocabulary.build(texts + [mirror_text(t) for t in texts])
        model_config["vocabulary"] = vocabulary.words
        text_inputs = torch.from_numpy(vocabulary.encode(texts))
        mirrored_inputs = torch.from_numpy(vocabulary.encode([mirror_text(t) for t in texts]))
    loaded = time.perf_counter() - loaded
    steps = step_budget(config.steps, config.max_epochs, len(queries), config.batch_size)
    model = _build(model_config)

    def loss_fn(net: nn.Module, rng: np.random.Generator):
        pick = torch.from_numpy(rng.integers(0, len(queries), config.batch_size))
        image, target, text = images[scenes[pick]], targets[pick], text_inputs[pick]
        if mirrored_inputs is not None:  # point2's augmentation: mirror image, target and wording
            image, target, flip = mirror_batch(rng, image, target)
            text = torch.where(flip[:, None], mirrored_inputs[pick], text)
            jitter = torch.from_numpy(rng.normal(0.0, 0.15, (config.batch_size, 3, 1, 1)).astype(np.float32))
            image = image + jitter
        log_probabilities = functional.log_softmax(net(image, text).flatten(1), dim=1)
        loss = -(target.flatten(1) * log_probabilities).sum(1).mean()
        return loss, {}

    out_dir = Path(out_dir)
    history = fit(model, loss_fn, out_dir, steps, config, name, progress)
    model_config.update({"train_scenes": len(train), "train_queries": len(queries),
                         "free_space_queries": sum(q.region is not None for q in queries), "steps": steps,
                         "parameters": sum(p.numel() for p in model.parameters())})
    save_weights(model, model_config, out_dir)
    metrics = {"tool": name, "backend": f"learned_{config.architecture}", "model": str(out_dir),
               **{k: v for k, v in model_config.items() if k != "vocabulary"},
               "vocabulary_size": len(model_config["vocabulary"]), **run_summary(history, loaded, config)}

    def evaluate(test: SplitArrays) -> dict:
        return evaluate_pointer(PointerPredictor(model, model_config, encoder), test)

    return finish_metrics(metrics, evaluate, test_dir, config.max_test_scenes, metrics_path)


def _distance_to_mask(x: float, y: float, mask: np.ndarray) -> float:
    height, width = mask.shape
    rows, columns = np.nonzero(mask)
    return float(np.min(np.hypot((columns + 0.5) / width - x, (rows + 0.5) / height - y)))


def evaluate_pointer(predictor: PointerPredictor, split: SplitArrays, batch_size: int = 128,
                     free_space_per_scene: int = 3) -> dict:
    """Point-in-mask rate and distances (detect-one on referring expressions), recall/precision of detect-all, and
    the free-space hit rate (detect-one's point inside the asked free region; how often it lands on an anchor).

    Distances are in normalised image units: to the nearest pixel of the target (0 when inside) and
    to the target's centroid. Free-space queries are drawn with a seed apart from training's.
    """
    queries = pointing_queries(split) + free_space_queries(split, free_space_per_scene, seed=10_000)
    hits, distances, centroid_distances, recalls, precisions = [], [], [], [], []
    free_hits, on_anchor = [], []
    for start in range(0, len(queries), batch_size):
        chunk = queries[start : start + batch_size]
        maps = predictor.heatmaps(split.rgb, [q.text for q in chunk], np.array([q.scene for q in chunk]))
        for query, probabilities in zip(chunk, maps, strict=True):
            height, width = split.instance.shape[1:]
            masks = [split.instance[query.scene] == index for index in query.targets]
            if query.region is not None:
                x, y, _ = heatmap_peaks(probabilities, max_points=1)[0]
                row, column = min(int(y * height), height - 1), min(int(x * width), width - 1)
                free_hits.append(bool(query.region[row, column]))
                on_anchor.append(int(split.instance[query.scene][row, column]) in query.anchors)
            elif query.expression:
                x, y, _ = heatmap_peaks(probabilities, max_points=1)[0]
                mask = masks[0]
                inside = bool(mask[min(int(y * height), height - 1), min(int(x * width), width - 1)])
                hits.append(inside)
                distances.append(0.0 if inside else _distance_to_mask(x, y, mask))
                rows, columns = np.nonzero(mask)
                centroid = ((columns.mean() + 0.5) / width, (rows.mean() + 0.5) / height)
                centroid_distances.append(float(np.hypot(x - centroid[0], y - centroid[1])))
            else:
                peaks = heatmap_peaks(probabilities)
                cells = [(min(int(py * height), height - 1), min(int(px * width), width - 1)) for px, py, _ in peaks]
                found = [any(m[r, c] for r, c in cells) for m in masks]
                recalls.append(float(np.mean(found)))
                union = np.any(masks, axis=0)
                precisions.append(float(np.mean([union[r, c] for r, c in cells])) if cells else 0.0)
    return {
        "point_in_mask_rate": float(np.mean(hits)) if hits else float("nan"),
        "mean_distance_to_mask": float(np.mean(distances)) if distances else float("nan"),
        "mean_distance_to_centroid": float(np.mean(centroid_distances)) if centroid_distances else float("nan"),
        "expression_queries": len(hits),
        "detect_all_recall": float(np.mean(recalls)) if recalls else float("nan"),
        "detect_all_precision": float(np.mean(precisions)) if precisions else float("nan"),
        "phrase_queries": len(recalls),
        "free_space_hit_rate": float(np.mean(free_hits)) if free_hits else float("nan"),
        "free_space_on_anchor_rate": float(np.mean(on_anchor)) if on_anchor else float("nan"),
        "free_space_queries": len(free_hits),
        "scenes": len(split),
    }
