"""Stand-in tools that do real work on real-size data, for tests, benchmarks and examples.

They are not the vision tools (those live in ``spacetools.tools``): a latency-bound pointer that
waits like a remote model, a numpy depth-like estimator on 640x480 images, a region-growing
segmenter, array indexing and 1M-point cloud operations, plus small tools that fail, crash or batch
on purpose. Workers import this module by name, so it must stay importable without side effects.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from PIL import Image

from spacetools.toolshed.decorator import tool_method
from spacetools.toolshed.outputs import ToolOutput

__all__ = [
    "BatchSquare",
    "CountingSquare",
    "DepthLike",
    "Echo",
    "Flaky",
    "ImageOps",
    "LatencyPointer",
    "PointCloudOps",
    "RegionSegmenter",
    "make_scene_image",
    "served_toolshed",
    "start_test_cluster",
]


def start_test_cluster(num_cpus: int = 4) -> bool:
    """Start the local Ray cluster every test folder shares (one settings list); False if one runs.

    Fractional-CPU tool actors need more logical CPUs than the 2 cores; the object store is capped
    so that tests do not reserve a third of the machine's memory.
    """
    import tempfile

    import ray

    if ray.is_initialized():
        return False
    ray.init(num_cpus=num_cpus, include_dashboard=False, _temp_dir=tempfile.mkdtemp(prefix="ray_tests_", dir="/tmp"),
             namespace="spacetools", log_to_driver=False, object_store_memory=1 << 30)
    return True


@contextlib.contextmanager
def served_toolshed(config: dict | str) -> Iterator[Any]:
    """Serve ``config`` (replacing a Toolshed of the same name) in this process for a test; stop it on exit.

    A session fixture's body: ``with served_toolshed(CONFIG) as shed: yield shed`` (Ray must be up).
    """
    from spacetools.toolshed import serve

    shed = serve(config, detached=False, replace=True)
    try:
        yield shed
    finally:
        shed.stop()


def make_scene_image(seed: int = 0, width: int = 640, height: int = 480) -> Image.Image:
    """A synthetic RGB scene: a vertical gradient (floor to wall) with coloured boxes.

    >>> image = make_scene_image(1)
    >>> image.size, image.mode
    ((640, 480), 'RGB')
    """
    rng = np.random.default_rng(seed)
    rows = np.linspace(60, 200, height, dtype=np.float32)[:, None, None]
    canvas = np.broadcast_to(rows, (height, width, 3)).copy()
    canvas += rng.normal(0, 4, size=canvas.shape).astype(np.float32)
    for _ in range(6):
        w, h = rng.integers(width // 10, width // 4), rng.integers(height // 10, height // 4)
        x, y = rng.integers(0, width - w), rng.integers(0, height - h)
        canvas[y : y + h, x : x + w] = rng.integers(0, 256, size=3)
    return Image.fromarray(np.clip(canvas, 0, 255).astype(np.uint8))


def _as_array(image: Image.Image | np.ndarray) -> np.ndarray:
    return np.asarray(image.convert("RGB") if isinstance(image, Image.Image) else image)


def _check_unit(name: str, value: float) -> None:
    if not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"{name} must be a normalized coordinate in [0, 1], got {value}")


def _mark(pixels: np.ndarray, x: int, y: int, radius: int = 6) -> np.ndarray:
    marked = pixels.copy()
    height, width = marked.shape[:2]
    marked[max(0, y - radius - 2) : y + radius + 3, max(0, x - radius - 2) : x + radius + 3] = 255
    marked[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1] = (230, 30, 30)
    return marked[:height, :width]


class LatencyPointer:
    """Points at a named object; waits ``latency_s`` like a remote pointing model (RoboRefer-like)."""

    def __init__(self, latency_s: float = 0.3):
        self.latency_s = latency_s

    @tool_method(deterministic=True)
    def detect_one(self, image: Image.Image, obj_name: str) -> ToolOutput:
        """Point at one instance of the named object.

        Args:
            image: the image to look at.
            obj_name: name of the object to find, e.g. "red mug".
        """
        if not obj_name.strip():
            raise ValueError("obj_name must not be empty")
        time.sleep(self.latency_s)
        pixels = _as_array(image)
        colour = np.frombuffer(hashlib.sha256(obj_name.encode()).digest()[:3], np.uint8).astype(np.int32)
        distance = np.abs(pixels[::4, ::4].astype(np.int32) - colour).sum(axis=2)
        row, col = np.unravel_index(int(np.argmin(distance)), distance.shape)
        height, width = pixels.shape[:2]
        x, y = (col * 4 + 2) / width, (row * 4 + 2) / height
        point = (round(float(x), 4), round(float(y), 4))
        key = obj_name.strip().replace(" ", "_") + "_detection"
        return ToolOutput(
            value=str(point),
            text=f"Found 1 {obj_name} at (x, y) = {point}.",
            images=[_mark(pixels, int(x * width), int(y * height))],
            variables={key: point},
        )


class DepthLike:
    """Monocular depth stand-in: blurred inverse brightness, in metres, on full-size images."""

    def __init__(self, latency_s: float = 0.0, kernel: int = 15):
        self.latency_s, self.kernel = latency_s, kernel

    @staticmethod
    def _box_blur(values: np.ndarray, k: int) -> np.ndarray:
        padded = np.pad(values, k, mode="edge")
        summed = padded.cumsum(0).cumsum(1)
        window = (
            summed[2 * k :, 2 * k :]
            - summed[: -2 * k, 2 * k :]
            - summed[2 * k :, : -2 * k]
            + summed[: -2 * k, : -2 * k]
        )
        return window[: values.shape[0], : values.shape[1]] / (2 * k) ** 2

    def depth_map(self, image: Image.Image | np.ndarray) -> np.ndarray:
        grey = _as_array(image).astype(np.float32).mean(axis=2)
        return (1.0 + 9.0 * (1.0 - self._box_blur(grey, self.kernel) / 255.0)).astype(np.float32)

    @tool_method(deterministic=True)
    def estimate_depth(self, image: Image.Image) -> ToolOutput:
        """Estimate metric depth for every pixel.

        Args:
            image: the image to estimate depth for.
        """
        time.sleep(self.latency_s)
        depth = self.depth_map(image)
        height, width = depth.shape
        focal = 0.8 * width
        scaled = ((depth - depth.min()) / max(1e-6, float(np.ptp(depth))) * 255).astype(np.uint8)
        colour = np.stack([255 - scaled, scaled // 2, scaled], axis=2)
        return ToolOutput(
            value={"depth_map": depth, "focal_length_px": focal, "width": width, "height": height},
            text=(
                f"Depth for a {width}x{height} image, focal length {focal:.1f} px; depth range "
                f"{depth.min():.2f}-{depth.max():.2f} m (median {np.median(depth):.2f} m)."
            ),
            images=[colour],
            variables={"depth_map": depth, "focal_length_px": focal},
        )

    @tool_method(deterministic=True, batchable=True, max_batch_size=8, max_wait_ms=20)
    def estimate_depth_batched(self, image: Image.Image) -> list:
        """Estimate metric depth for every pixel (batched: one model pass serves up to 8 calls).

        Args:
            image: the image to estimate depth for.
        """
        time.sleep(self.latency_s)  # one forward pass for the whole batch, as on an accelerator
        saved, self.latency_s = self.latency_s, 0.0
        try:
            return [self.estimate_depth(single) for single in image]
        finally:
            self.latency_s = saved


class RegionSegmenter:
    """Segments the colour region connected to a clicked point (SAM-like interface)."""

    def __init__(self, latency_s: float = 0.0, tolerance: int = 40):
        self.latency_s, self.tolerance = latency_s, tolerance

    @tool_method(deterministic=True)
    def segment_from_point(self, image: Image.Image, x: float, y: float) -> ToolOutput:
        """Segment the object at a point.

        Args:
            image: the image to segment.
            x: normalized x coordinate in [0, 1].
            y: normalized y coordinate in [0, 1].
        """
        from scipy import ndimage

        _check_unit("x", x)
        _check_unit("y", y)
        time.sleep(self.latency_s)
        pixels = _as_array(image)
        height, width = pixels.shape[:2]
        col, row = min(width - 1, int(x * width)), min(height - 1, int(y * height))
        similar = (
            np.abs(pixels.astype(np.int32) - pixels[row, col].astype(np.int32)).sum(axis=2) < self.tolerance
        )
        labels, _ = ndimage.label(similar)
        mask = labels == labels[row, col]
        overlay = pixels.copy()
        overlay[mask] = (0.5 * overlay[mask] + (0, 127, 0)).astype(np.uint8)
        coverage = float(mask.mean())
        return ToolOutput(
            value={"mask": mask, "iou_score": 0.9},
            text=f"Segmented the object at ({x:.3f}, {y:.3f}): {coverage:.1%} of the image.",
            images=[_mark(overlay, col, row)],
            variables={"segmentation_mask": mask},
        )


class ImageOps:
    """Indexing and statistics on arrays held in the session."""

    @tool_method(deterministic=True)
    def index_at(self, data: np.ndarray, x: float, y: float) -> ToolOutput:
        """Read the value of an array at a normalized coordinate.

        Args:
            data: an (H, W) or (H, W, C) array, e.g. "$depth_map".
            x: normalized x coordinate in [0, 1].
            y: normalized y coordinate in [0, 1].
        """
        _check_unit("x", x)
        _check_unit("y", y)
        array = np.asarray(data)
        height, width = array.shape[:2]
        value = array[min(height - 1, int(y * height)), min(width - 1, int(x * width))]
        value = value.tolist() if hasattr(value, "tolist") else value
        return ToolOutput(value=value, text=f"Value at ({x:.3f}, {y:.3f}): {value}")

    @tool_method(deterministic=True)
    def masked_median(self, data: np.ndarray, mask: np.ndarray) -> ToolOutput:
        """Median of an array inside a boolean mask.

        Args:
            data: an (H, W) array, e.g. "$depth_map".
            mask: a boolean (H, W) mask, e.g. "$segmentation_mask".
        """
        data, mask = np.asarray(data), np.asarray(mask, dtype=bool)
        if data.shape[:2] != mask.shape:
            raise ValueError(f"mask shape {mask.shape} does not match data shape {data.shape[:2]}")
        if not mask.any():
            raise ValueError("mask is empty")
        median = float(np.median(data[mask]))
        return ToolOutput(value=median, text=f"Median inside the mask: {median:.3f}")

    @tool_method(deterministic=True)
    def shape(self, data: np.ndarray) -> str:
        """Shape and dtype of an array (costs nothing: measures transport alone).

        Args:
            data: any array.
        """
        array = np.asarray(data)
        return f"{array.dtype} {tuple(array.shape)}"

    @tool_method(deterministic=True)
    def mean(self, data: np.ndarray) -> float:
        """Mean of an array.

        Args:
            data: any numeric array.
        """
        return float(np.asarray(data).mean())


class PointCloudOps:
    """Point-cloud operations on clouds of a million points."""

    @tool_method(deterministic=True)
    def random_cloud(self, num_points: int = 1_000_000, seed: int = 0) -> ToolOutput:
        """Make a random point cloud and store it as $cloud.

        Args:
            num_points: number of points.
            seed: random seed.
        """
        if not 1 <= num_points <= 50_000_000:
            raise ValueError(f"num_points must be in [1, 50000000], got {num_points}")
        cloud = np.random.default_rng(seed).normal(size=(num_points, 3)).astype(np.float32)
        return ToolOutput(
            text=f"Made a cloud of {num_points} points, stored as $cloud.", variables={"cloud": cloud}
        )

    @tool_method(deterministic=True)
    def from_depth(self, depth: np.ndarray, focal_length_px: float) -> ToolOutput:
        """Back-project a depth map to a point cloud (stored as $cloud).

        Args:
            depth: an (H, W) depth map in metres, e.g. "$depth_map".
            focal_length_px: focal length in pixels.
        """
        depth = np.asarray(depth, dtype=np.float32)
        height, width = depth.shape
        rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
        cloud = np.stack(
            [
                (cols - width / 2) * depth / focal_length_px,
                (rows - height / 2) * depth / focal_length_px,
                depth,
            ],
            axis=-1,
        ).reshape(-1, 3)
        return ToolOutput(
            text=f"Back-projected {len(cloud)} points, stored as $cloud.", variables={"cloud": cloud}
        )

    @tool_method(deterministic=True)
    def bounds(self, points: np.ndarray) -> ToolOutput:
        """Axis-aligned bounds of a point cloud.

        Args:
            points: an (N, 3) array, e.g. "$cloud".
        """
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {points.shape}")
        low, high = points.min(axis=0), points.max(axis=0)
        return ToolOutput(
            value={"min": low.tolist(), "max": high.tolist()},
            text=f"{len(points)} points within {np.round(low, 3).tolist()} - {np.round(high, 3).tolist()}",
        )


class Echo:
    """Tiny payloads: measures pure call overhead."""

    @tool_method(deterministic=False)
    def echo(self, text: str, repeat: int = 1) -> str:
        """Repeat a text.

        Args:
            text: the text.
            repeat: how many times.
        """
        if repeat < 0:
            raise ValueError(f"repeat must be >= 0, got {repeat}")
        return text * repeat

    @tool_method(deterministic=False)
    def describe(self, values: dict) -> str:
        """Name each entry's type (shows what an object argument's ``$name`` entries resolved to).

        Args:
            values: named values.
        """
        return ", ".join(f"{key}: {type(value).__name__}" for key, value in sorted(values.items()))

    @tool_method(deterministic=True)
    def add(self, a: float, b: float) -> float:
        """Add two numbers.

        Args:
            a: first number.
            b: second number.
        """
        return a + b


class Flaky:
    """Fails, hangs and crashes on request (failure-mode tests)."""

    @tool_method
    def fail(self, message: str = "boom") -> str:
        """Raise an exception inside the tool.

        Args:
            message: the exception message.
        """
        raise RuntimeError(message)

    @tool_method
    def sleep(self, seconds: float) -> int:
        """Sleep, then return the process id.

        Args:
            seconds: how long to sleep.
        """
        time.sleep(seconds)
        return os.getpid()

    @tool_method
    def pid(self) -> int:
        """Return the process id of the actor."""
        return os.getpid()

    @tool_method
    def env(self, name: str) -> str:
        """Read an environment variable inside the actor.

        Args:
            name: variable name.
        """
        return os.environ.get(name, "")

    @tool_method
    def python(self) -> str:
        """The Python executable running the actor."""
        import sys

        return sys.executable

    @tool_method
    def crash(self) -> str:
        """End the actor process abruptly."""
        os._exit(1)

    @tool_method
    def record(self, tag: str) -> list:
        """Append a tag to this actor's log of executed calls; returns the log.

        Args:
            tag: what to record.
        """
        self.__dict__.setdefault("log", []).append(tag)
        return list(self.log)

    @tool_method
    def recorded(self) -> list:
        """The tags that :meth:`record` executed in this actor."""
        return list(self.__dict__.get("log", []))


class BatchSquare:
    """A batchable method: one invocation receives every argument as a list."""

    def __init__(self) -> None:
        self.invocations = 0

    @tool_method(batchable=True, max_batch_size=8, max_wait_ms=100)
    def square(self, x: float) -> ToolOutput:
        """Square a number.

        Args:
            x: the number.
        """
        self.invocations += 1
        time.sleep(0.05)
        return [
            ToolOutput(
                value={"square": v * v, "batch": len(x), "invocation": self.invocations},
                text=f"{v}^2 = {v * v}",
            )
            for v in x
        ]


class CountingSquare:
    """A deterministic, slow method that counts its executions (cache tests)."""

    def __init__(self, delay_s: float = 0.1) -> None:
        self.delay_s = delay_s
        self.executions = 0
        self._lock = threading.Lock()

    @tool_method(deterministic=True)
    def square(self, x: float) -> dict:
        """Square a number slowly.

        Args:
            x: the number.
        """
        with self._lock:
            self.executions += 1
        time.sleep(self.delay_s)
        return {"square": x * x, "executions": self.executions}

    @tool_method(deterministic=True)
    def square_array(self, data: np.ndarray) -> ToolOutput:
        """Square an array and store it.

        Args:
            data: an array.
        """
        with self._lock:
            self.executions += 1
        return ToolOutput(value=self.executions, text="squared", variables={"squared": np.asarray(data) ** 2})

    @tool_method
    def count(self) -> int:
        """How many times this actor executed a square."""
        return self.executions
