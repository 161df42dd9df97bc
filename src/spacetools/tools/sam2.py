"""`sam2`: promptable segmentation from clicked points; classical and SAM/SAM2 backends.

Backends share one interface, ``segment(rgb, pixels) -> (masks K x H x W, scores K)``, best first.
The default ``classical`` backend grows the clicked region in shading-tolerant Lab colour space at
several thresholds (SAM's multi-mask idea), stops where the region leaks, fills holes and ranks the
candidates by the colour contrast along their outline (its relative value is the IoU-like score).
``transformers`` wraps ``Sam2Model`` / ``SamModel`` from a local path or hub id (or a config).
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import cv2
import numpy as np
from PIL import Image

from spacetools.tools.inputs import as_rgb_array, guarded, normalised_point, normalised_points, to_pil
from spacetools.tools.overlays import draw_mask, draw_points
from spacetools.toolshed.decorator import tool_method
from spacetools.toolshed.outputs import ToolOutput

__all__ = [
    "SAM2",
    "SegmentationBackend",
    "ClassicalSegmenter",
    "TransformersSegmenter",
    "mask_iou",
    "BACKENDS",
]


class SegmentationBackend(Protocol):
    def segment(self, rgb: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Masks (K, H, W) bool and scores (K,), best first, for foreground clicks ``pixels`` (N, 2) u, v."""


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (0 when both are empty).

    >>> mask_iou(np.array([1, 1, 0], bool), np.array([0, 1, 1], bool))
    0.3333333333333333
    """
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    padded = np.pad(mask.astype(np.uint8), 1)
    flood = padded.copy()
    cv2.floodFill(flood, np.zeros((padded.shape[0] + 2, padded.shape[1] + 2), np.uint8), (0, 0), 1)
    holes = flood == 0
    return (padded.astype(bool) | holes)[1:-1, 1:-1]


class ClassicalSegmenter:
    """Seeded region growing in Lab space at several colour thresholds, ranked by stability.

    Args:
        thresholds: colour distances (Lab units, lightness down-weighted) tried from tight to loose.
        lightness_weight: weight of L against a and b; low values tolerate shading across faces.
        max_side: images are segmented at most at this size (masks are resized back).
        max_area_fraction: candidates covering more of the image are treated as background leaks.
        contrast_scale: boundary contrast (Lab units per pixel) that counts as a fully confident outline.
        leak_fraction: a sudden growth (4x) to more than this fraction of the image is a leak.
        tie_ratio: candidates whose contrast is within this ratio of the best count as ties (largest wins).
    """

    def __init__(
        self,
        thresholds: tuple[float, ...] = tuple(np.geomspace(4.0, 60.0, 12).round(1)),
        lightness_weight: float = 0.35,
        max_side: int = 512,
        max_area_fraction: float = 0.6,
        contrast_scale: float = 20.0,
        leak_fraction: float = 0.03,
        tie_ratio: float = 0.93,
    ):
        self.thresholds = tuple(float(t) for t in thresholds)
        self.contrast_scale = float(contrast_scale)
        self.leak_fraction = float(leak_fraction)
        self.tie_ratio = float(tie_ratio)
        self.lightness_weight = float(lightness_weight)
        self.max_side = int(max_side)
        self.max_area_fraction = float(max_area_fraction)

    def segment(self, rgb: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        height, width = rgb.shape[:2]
        scale = min(1.0, self.max_side / max(height, width))
        work = (
            rgb
            if scale == 1.0
            else cv2.resize(
                rgb,
                (max(1, round(width * scale)), max(1, round(height * scale))),
                interpolation=cv2.INTER_AREA,
            )
        )
        work_h, work_w = work.shape[:2]
        seeds = np.clip((np.asarray(pixels, np.float64) * scale).astype(int), 0, [work_w - 1, work_h - 1])
        lab = cv2.cvtColor(
            cv2.GaussianBlur(work, (3, 3), 0) if min(work_h, work_w) >= 3 else work, cv2.COLOR_RGB2LAB
        ).astype(np.float32)
        lab[:, :, 0] *= self.lightness_weight * 100.0 / 255.0
        distance = np.full((work_h, work_w), np.inf, np.float32)
        for u, v in seeds:
            patch = lab[max(0, v - 1) : v + 2, max(0, u - 1) : u + 2].reshape(-1, 3)
            seed_colour = np.median(patch, axis=0)
            distance = np.minimum(distance, np.linalg.norm(lab - seed_colour, axis=2))
        gradient = self._gradient(lab)
        kernel = np.ones((3, 3), np.uint8)
        candidates, edge_scores, previous_area = [], [], 0
        for threshold in self.thresholds:
            within = (distance <= threshold).astype(np.uint8)
            _, labels = cv2.connectedComponents(within, connectivity=4)
            keep = [int(labels[v, u]) for u, v in seeds if within[v, u]]
            mask = np.isin(labels, keep) if keep else np.zeros(within.shape, bool)
            mask[seeds[:, 1], seeds[:, 0]] = True  # a clicked pixel always belongs to its mask
            mask = _fill_holes(mask)
            area = int(mask.sum())
            jumped = area > 4 * previous_area + 16 and area > self.leak_fraction * mask.size
            if candidates and (area > self.max_area_fraction * mask.size or jumped):
                break  # the region leaked into the background: looser thresholds only leak more
            previous_area = area
            boundary = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool) & ~cv2.erode(
                mask.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0
            ).astype(bool)
            candidates.append(mask)
            edge_scores.append(float(gradient[boundary].mean()) if boundary.any() else 0.0)
        # The object's outline is where the colour changes most: rank candidates by boundary contrast,
        # and report contrast relative to the best as an IoU-like confidence.
        edges = np.asarray(edge_scores)
        order = list(np.argsort(-edges, kind="stable"))
        # Among near-equal outlines prefer the largest: shading makes the tighter ones fall short.
        near_best = [i for i in order if edges[i] >= self.tie_ratio * edges.max()]
        first = max(near_best, key=lambda i: candidates[i].sum())
        order = [first] + [i for i in order if i != first]
        masks = np.stack([candidates[i] for i in order])
        confidence = edges[order] / (edges.max() + 1e-6) * min(1.0, float(edges.max()) / self.contrast_scale)
        scores = np.clip(confidence, 0.0, 1.0)
        if scale != 1.0:
            masks = np.stack(
                [
                    cv2.resize(m.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST) > 0
                    for m in masks
                ]
            )
        return masks, scores.astype(np.float64)

    def _gradient(self, lab: np.ndarray) -> np.ndarray:
        if min(lab.shape[:2]) < 3:
            return np.zeros(lab.shape[:2], np.float32)
        gx = cv2.Sobel(lab, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(lab, cv2.CV_32F, 0, 1, ksize=3)
        return np.sqrt((gx**2 + gy**2).sum(axis=2)) / 8.0


IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class TransformersSegmenter:
    """SAM / SAM2 through transformers' ``Sam2Model`` / ``SamModel``.

    Pre- and post-processing are done here with torch (transformers' ``Sam2ImageProcessor`` needs
    torchvision, which does not import beside our torch): SAM2 resizes to a square, SAM resizes the
    longest side and pads; both normalise with the checkpoint's mean/std (ImageNet by default).

    Args:
        model: local path or hub id of a checkpoint; ignored when ``config`` is given.
        family: ``"sam2"`` or ``"sam"``.
        config: a config object or dict to build a randomly initialised model (tests, no download).
        device: torch device, e.g. ``"cpu"`` or ``"cuda:0"``.
        local_files_only: never reach the hub.
    """

    def __init__(
        self,
        model: str | None = None,
        family: str = "sam2",
        config: Any = None,
        device: str = "cpu",
        local_files_only: bool = True,
    ):
        import torch
        import transformers

        if family not in ("sam2", "sam"):
            raise ValueError(f"family must be 'sam2' or 'sam', got {family!r}")
        self.family, self.device, self.torch = family, device, torch
        model_class = transformers.Sam2Model if family == "sam2" else transformers.SamModel
        config_class = transformers.Sam2Config if family == "sam2" else transformers.SamConfig
        preprocessing: dict = {}
        if config is not None:
            if isinstance(config, dict):
                config = config_class(**config)
            self.model = model_class(config)
        elif model:
            self.model = model_class.from_pretrained(model, local_files_only=local_files_only)
            preprocessing = _preprocessor_config(model, local_files_only)
        else:
            raise ValueError("TransformersSegmenter needs a model path / hub id or a config")
        self.model.to(device).eval()
        self.input_size = int(self.model.config.prompt_encoder_config.image_size)
        self.mean = torch.tensor(preprocessing.get("image_mean", IMAGENET_MEAN)).view(1, 3, 1, 1)
        self.std = torch.tensor(preprocessing.get("image_std", IMAGENET_STD)).view(1, 3, 1, 1)

    def segment(self, rgb: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        torch = self.torch
        functional = torch.nn.functional
        height, width = rgb.shape[:2]
        size = self.input_size
        image = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
        if self.family == "sam2":
            scale_xy = torch.tensor([size / width, size / height])
            resized_hw = (size, size)
            batch = functional.interpolate(image, size=resized_hw, mode="bilinear", align_corners=False)
        else:
            factor = size / max(height, width)
            resized_hw = (max(1, round(height * factor)), max(1, round(width * factor)))
            scale_xy = torch.tensor([resized_hw[1] / width, resized_hw[0] / height])
            batch = functional.interpolate(image, size=resized_hw, mode="bilinear", align_corners=False)
            batch = functional.pad(batch, (0, size - resized_hw[1], 0, size - resized_hw[0]))
        batch = (batch - self.mean) / self.std
        points = torch.as_tensor(np.asarray(pixels, np.float32)) * scale_xy
        labels = torch.ones(1, 1, len(pixels), dtype=torch.long)
        with torch.no_grad():
            outputs = self.model(
                pixel_values=batch.to(self.device),
                input_points=points[None, None].to(self.device),
                input_labels=labels.to(self.device),
                multimask_output=True,
            )
        logits = outputs.pred_masks[0, 0].float().cpu()[None]  # (1, K, h, w)
        if self.family == "sam":
            logits = functional.interpolate(logits, size=(size, size), mode="bilinear", align_corners=False)
            logits = logits[:, :, : resized_hw[0], : resized_hw[1]]
        logits = functional.interpolate(logits, size=(height, width), mode="bilinear", align_corners=False)
        masks = (logits[0] > 0).numpy()
        scores = outputs.iou_scores[0, 0].float().cpu().numpy().astype(np.float64)
        order = np.argsort(-scores, kind="stable")
        return masks[order], scores[order]


def _preprocessor_config(model: str, local_files_only: bool) -> dict:
    import json
    import pathlib

    candidate = pathlib.Path(model) / "preprocessor_config.json"
    try:
        if not candidate.exists():
            from transformers.utils import cached_file

            candidate = pathlib.Path(
                cached_file(model, "preprocessor_config.json", local_files_only=local_files_only)
            )
        return json.loads(candidate.read_text())
    except Exception:  # checkpoints without one use SAM's ImageNet statistics
        return {}


BACKENDS = {"classical": ClassicalSegmenter, "transformers": TransformersSegmenter}


class SAM2:
    """Segment the object under clicked points (the paper's ``sam2`` tool).

    Args:
        backend: ``"classical"`` (OpenCV region growing, default) or ``"transformers"`` (SAM/SAM2).
        backend_options: keyword arguments of the backend class, e.g.
            ``{"model": "facebook/sam2.1-hiera-tiny", "family": "sam2"}``.
        max_image_pixels: largest image accepted.
    """

    def __init__(
        self,
        backend: str = "classical",
        backend_options: dict | None = None,
        max_image_pixels: int = 4096 * 4096,
    ):
        if backend not in BACKENDS:
            raise ValueError(f"unknown sam2 backend {backend!r}; expected one of {sorted(BACKENDS)}")
        self.backend_name = backend
        self.backend: SegmentationBackend = BACKENDS[backend](**(backend_options or {}))
        self.max_image_pixels = int(max_image_pixels)

    def _segment(self, image: Any, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        rgb = as_rgb_array(image, max_pixels=self.max_image_pixels, min_side=2)
        height, width = rgb.shape[:2]
        pixels = np.stack(
            [np.minimum(xy[:, 0] * width, width - 1), np.minimum(xy[:, 1] * height, height - 1)], axis=1
        )
        started = time.perf_counter()
        masks, scores = self.backend.segment(rgb, pixels)
        elapsed = time.perf_counter() - started
        if masks.ndim != 3 or masks.shape[1:] != (height, width) or len(masks) == 0:
            raise RuntimeError(f"the {self.backend_name} backend returned masks of shape {masks.shape}")
        return rgb, masks, scores, elapsed

    @staticmethod
    def _overlay(rgb: np.ndarray, mask: np.ndarray, xy: np.ndarray) -> Image.Image:
        height, width = rgb.shape[:2]
        return to_pil(draw_points(draw_mask(rgb, mask), xy * np.array([width, height])))

    def _mask_output(self, rgb: np.ndarray, xy: np.ndarray, mask: np.ndarray, scores: dict, text: str,
                     elapsed: float) -> ToolOutput:
        """The chosen mask as value (with ``scores``), overlay image and ``$segmentation_mask``."""
        return ToolOutput(
            value={"mask": mask, **scores},
            text=text,
            images=[self._overlay(rgb, mask, xy)],
            variables={"segmentation_mask": mask},
            metadata={"backend": self.backend_name, "backend_s": elapsed},
        )

    @tool_method(deterministic=True)
    @guarded
    def segment_from_point(self, image: Image.Image, x: float, y: float) -> ToolOutput:
        """Segment the object at one normalised point.

        Args:
            image: the image to segment.
            x: normalised x in [0, 1] of a point on the object.
            y: normalised y in [0, 1] of a point on the object.
        """
        x, y = normalised_point(x, y)
        xy = np.array([[x, y]])
        rgb, masks, scores, elapsed = self._segment(image, xy)
        mask, score = masks[0], float(scores[0])
        text = (
            f"Segmented the object at ({x:.3f}, {y:.3f}): {int(mask.sum())} pixels "
            f"({100 * mask.mean():.1f}% of the image), IoU score {score:.3f}."
        )
        return self._mask_output(rgb, xy, mask, {"iou_score": score}, text, elapsed)

    @tool_method(deterministic=True)
    @guarded
    def segment_from_points(self, image: Image.Image, points: list) -> ToolOutput:
        """Segment one object from several normalised foreground points.

        Args:
            image: the image to segment.
            points: list of [x, y] normalised points on the same object.
        """
        xy = normalised_points(points)
        rgb, masks, scores, elapsed = self._segment(image, xy)
        mask = masks[0]
        text = (
            f"Segmented one object from {len(xy)} point(s): {int(mask.sum())} pixels "
            f"({100 * mask.mean():.1f}% of the image), IoU score {float(scores[0]):.3f} "
            f"(chosen from {len(scores)} candidate masks)."
        )
        return self._mask_output(rgb, xy, mask, {"iou_scores": scores}, text, elapsed)
