"""`grasp_generator`: parallel-jaw grasps for a masked object in a scene point cloud.

Default backend ``antipodal``: sample approach directions (the table's downward normal with tilts,
and inward surface normals from local PCA) x closing angles around the masked object, size the
opening from the object points between the fingers, reject grasps whose Franka-like fingers or palm
hit any scene point, and rank the rest by antipodal contact alignment, centring and width margin.
The TCP convention is the scenes' one: origin between the fingertips, z approach, y closing.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from PIL import Image

from spacetools.scenes.catalog import GRIPPER_FINGER_LENGTH, GRIPPER_MAX_WIDTH
from spacetools.tools.bbox3d import TableAlignedFitter
from spacetools.tools.image_ops import mask_selection, project_to_normalised
from spacetools.tools.inputs import (
    ToolInputError,
    as_mask,
    as_point_cloud,
    as_rgb_array,
    guarded,
    positive_number,
    to_pil,
)
from spacetools.tools.overlays import draw_axes
from spacetools.tools.pointclouds import estimate_normals, remove_outliers, voxel_downsample
from spacetools.toolshed.decorator import tool_method
from spacetools.toolshed.outputs import ToolOutput

__all__ = [
    "GraspGenerator",
    "AntipodalSampler",
    "GripperGeometry",
    "GraspCandidate",
    "grasp_keypoints",
    "BACKENDS",
]


@dataclass(frozen=True)
class GripperGeometry:
    """A Franka-like parallel gripper (metres), in the TCP frame (x = y cross z)."""

    max_width: float = GRIPPER_MAX_WIDTH
    finger_length: float = GRIPPER_FINGER_LENGTH
    finger_thickness: float = 0.01  # along the closing axis y
    finger_width: float = 0.02  # along x
    palm_depth: float = 0.05  # along z, behind the finger bases
    palm_width: float = 0.2  # along y
    palm_thickness: float = 0.06  # along x


@dataclass
class GraspCandidate:
    pose: np.ndarray
    width: float
    score: float
    collision_free: bool
    #: Approach within ``TOP_DOWN_DEG`` of the table's downward normal (False when no table was found).
    top_down: bool = False


TOP_DOWN_DEG = 15.0


def grasp_keypoints(
    pose: np.ndarray, width: float, finger_length: float = GRIPPER_FINGER_LENGTH
) -> np.ndarray:
    """The 5 key points in the camera frame: centre, left base, right base, left tip, right tip.

    "Left" is the finger at -y (the caller flips y so that it is further left in the image).

    >>> grasp_keypoints(np.eye(4), 0.08, 0.05).round(3).tolist()[1:4:2]
    [[0.0, -0.04, -0.05], [0.0, -0.04, 0.0]]
    """
    centre, closing, approach = pose[:3, 3], pose[:3, 1], pose[:3, 2]
    tips = [centre - closing * width / 2.0, centre + closing * width / 2.0]
    bases = [tip - approach * finger_length for tip in tips]
    return np.array([centre, bases[0], bases[1], tips[0], tips[1]])


class GraspBackend(Protocol):
    def sample(self, object_points: np.ndarray, scene_points: np.ndarray) -> list[GraspCandidate]:
        """Candidates (collision-checked and scored) for the object among the other scene points."""


def _rotation(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    z = approach / np.linalg.norm(approach)
    y = closing - z * (closing @ z)
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


class AntipodalSampler:
    """Sample, size, collision-check and score parallel-jaw grasps.

    Args:
        num_closing_angles: closing directions tried per approach direction (over 180 degrees).
        num_surface_samples: surface points whose inward normals are tried as approach directions.
        tilts_deg: tilts of the top-down approach away from the table normal.
        grasp_depth: how far (m) the fingertips reach below the object's top, capped by half its height.
        collision_tolerance: scene points allowed inside the gripper (depth noise).
        seed: random seed of the surface-point sampling.
    """

    def __init__(
        self,
        num_closing_angles: int = 12,
        num_surface_samples: int = 24,
        tilts_deg: tuple[float, ...] = (0.0, 20.0),
        grasp_depth: float = 0.02,
        collision_tolerance: int = 2,
        seed: int = 0,
        gripper: GripperGeometry | None = None,
    ):
        self.num_closing_angles = int(num_closing_angles)
        self.num_surface_samples = int(num_surface_samples)
        self.tilts_deg = tuple(float(t) for t in tilts_deg)
        self.grasp_depth = float(grasp_depth)
        self.collision_tolerance = int(collision_tolerance)
        self.seed = int(seed)
        self.gripper = gripper or GripperGeometry()
        self._table = TableAlignedFitter()

    def _approaches(
        self, object_points: np.ndarray, normals: np.ndarray, plane: tuple | None, rng: np.random.Generator
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """(approach direction, a point the TCP is aimed through) pairs."""
        pairs = []
        if plane is not None:
            up, offset = plane
            heights = object_points @ up + offset  # above the table: the hidden bottom is at 0
            depth = min(self.grasp_depth, 0.5 * max(float(heights.max()), 0.01))
            # Aim through the centre of the top surface (seen whole from above), not through the centroid
            # of the visible points, which leans towards the camera and makes off-axis chord grasps slip.
            top_surface = object_points[heights >= heights.max() - 0.01]
            top_centre = top_surface.mean(axis=0)
            aim = top_centre - up * ((top_centre @ up + offset) - (heights.max() - depth))
            helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            side = np.cross(up, helper)
            side /= np.linalg.norm(side)
            for tilt in self.tilts_deg:
                for turn in range(1) if tilt == 0 else range(4):
                    axis = _rotate(side, up, math.pi / 2 * turn)
                    pairs.append((_rotate(-up, axis, math.radians(tilt)), aim))
        count = min(self.num_surface_samples, len(object_points))
        for index in rng.choice(len(object_points), count, replace=False):
            approach = -normals[index]
            pairs.append((approach, object_points[index] + approach * self.grasp_depth))
        return pairs

    def sample(self, object_points: np.ndarray, scene_points: np.ndarray) -> list[GraspCandidate]:
        rng = np.random.default_rng(self.seed)
        g = self.gripper
        object_points = voxel_downsample(object_points, 0.003)
        normals = estimate_normals(object_points)
        plane = self._table.table_plane(object_points, scene_points)
        centre = object_points.mean(axis=0)
        reach = float(np.linalg.norm(object_points - centre, axis=1).max()) + g.palm_width
        others = voxel_downsample(scene_points[np.linalg.norm(scene_points - centre, axis=1) < reach], 0.003)
        # The object itself may sit between the fingers but not inside them or the palm.
        nearby = np.vstack([object_points, others])
        is_object = np.arange(len(nearby)) < len(object_points)
        candidates = []
        for approach, aim in self._approaches(object_points, normals, plane, rng):
            approach = approach / np.linalg.norm(approach)
            top_down = plane is not None and float(-approach @ plane[0]) >= math.cos(math.radians(TOP_DOWN_DEG))
            helper = np.array([1.0, 0.0, 0.0]) if abs(approach[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            base_closing = np.cross(approach, helper)
            for k in range(self.num_closing_angles):
                closing = _rotate(base_closing, approach, math.pi * k / self.num_closing_angles)
                rotation = _rotation(approach, closing)
                candidate = self._evaluate(rotation, aim, object_points, normals, nearby, is_object)
                if candidate is not None:
                    candidate.top_down = top_down
                    candidates.append(candidate)
        return candidates

    def _evaluate(
        self,
        rotation: np.ndarray,
        aim: np.ndarray,
        object_points: np.ndarray,
        normals: np.ndarray,
        nearby: np.ndarray,
        is_object: np.ndarray,
    ) -> GraspCandidate | None:
        g = self.gripper
        local_object = (object_points - aim) @ rotation
        between = (
            (np.abs(local_object[:, 0]) <= g.finger_width / 2)
            & (local_object[:, 2] <= 0)
            & (local_object[:, 2] >= -g.finger_length)
            & (np.abs(local_object[:, 1]) <= g.max_width / 2)
        )
        if between.sum() < 3:
            return None
        low, high = local_object[between, 1].min(), local_object[between, 1].max()
        # Centre the jaws on the object span along the closing axis.
        shift = (low + high) / 2.0
        tcp = aim + rotation[:, 1] * shift
        width = min(g.max_width, (high - low) + 0.01)
        required = high - low
        pose = np.eye(4)
        pose[:3, :3] = rotation
        pose[:3, 3] = tcp
        local = (nearby - tcp) @ rotation
        x, y, z = local[:, 0], local[:, 1], local[:, 2]
        in_fingers = (
            (np.abs(x) <= g.finger_width / 2)
            & (z <= 0)
            & (z >= -g.finger_length)
            & (np.abs(y) >= width / 2)
            & (np.abs(y) <= width / 2 + g.finger_thickness)
        )
        in_palm = (
            (np.abs(x) <= g.palm_thickness / 2)
            & (np.abs(y) <= g.palm_width / 2)
            & (z < -g.finger_length)
            & (z >= -g.finger_length - g.palm_depth)
        )
        in_gap = (
            (np.abs(x) <= g.finger_width / 2)
            & (z <= 0)
            & (z >= -g.finger_length)
            & (np.abs(y) < width / 2)
            & ~is_object
        )
        collisions = int(in_fingers.sum() + in_palm.sum() + in_gap.sum())
        collision_free = required <= g.max_width - 0.005 and collisions <= self.collision_tolerance
        # Antipodal alignment of the normals at the two contact sides (visible ones only).
        inner = local_object[between]
        side_normals = normals[between] @ rotation[:, 1]
        near_low = inner[:, 1] <= low + 0.004
        near_high = inner[:, 1] >= high - 0.004
        alignment = 0.5 * (np.abs(side_normals[near_low]).mean() + np.abs(side_normals[near_high]).mean())
        centring = 1.0 - min(1.0, float(np.linalg.norm(inner.mean(axis=0)[[0, 1]] - [0.0, shift])) / 0.02)
        margin = float(np.clip((g.max_width - required) / g.max_width, 0.0, 1.0))
        facing = float(np.clip(-(normals[between] @ rotation[:, 2]).mean(), 0.0, 1.0))
        score = float(np.clip(0.35 * alignment + 0.25 * centring + 0.2 * margin + 0.2 * facing, 0.0, 1.0))
        return GraspCandidate(pose=pose, width=float(width), score=score, collision_free=bool(collision_free))


def _rotate(vector: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return (
        vector * math.cos(angle)
        + np.cross(axis, vector) * math.sin(angle)
        + axis * (axis @ vector) * (1 - math.cos(angle))
    )


BACKENDS = {"antipodal": AntipodalSampler}


class GraspGenerator:
    """Grasp poses for a segmented object (the paper's ``grasp_generator`` tool).

    Args:
        backend: ``"antipodal"`` (the geometric sampler; the only backend).
        backend_options: keyword arguments of the sampler (``num_closing_angles``, ``seed``, ...).
        axis_length_m: length of the drawn gripper axes.
    """

    def __init__(
        self, backend: str = "antipodal", backend_options: dict | None = None, axis_length_m: float = 0.05
    ):
        if backend not in BACKENDS:
            raise ValueError(
                f"unknown grasp_generator backend {backend!r}; expected one of {sorted(BACKENDS)}"
            )
        self.backend_name = backend
        self.backend: GraspBackend = BACKENDS[backend](**(backend_options or {}))
        self.axis_length_m = float(axis_length_m)

    def _rank(self, candidate: GraspCandidate) -> tuple[bool, float]:
        """Near-vertical (top-down) grasps first, then by score: tilted and side grasps of small tabletop
        objects close on the rim or the camera-facing side and slip while lifting."""
        return (bool(candidate.top_down), candidate.score)

    @tool_method(deterministic=True)
    @guarded
    def compute_grasp(
        self, point_cloud: np.ndarray, mask: np.ndarray, image: Image.Image, focal_length_px: float
    ) -> ToolOutput:
        """Generate the best collision-free parallel-jaw grasp of the masked object.

        Args:
            point_cloud: Nx3 scene points in the OpenCV camera frame (metres), e.g. "$point_cloud".
            mask: boolean HxW mask of the object to grasp, e.g. "$segmentation_mask".
            image: the image the mask belongs to (for the overlay).
            focal_length_px: focal length in pixels, e.g. "$focal_length_px".
        """
        cloud = as_point_cloud(point_cloud)
        rgb = as_rgb_array(image)
        boolean = as_mask(mask, rgb.shape[:2])
        focal = positive_number(focal_length_px, "focal_length_px")
        height, width = boolean.shape
        selection = mask_selection(cloud, boolean, focal)
        points = cloud[selection]
        if len(points) < 10:
            raise ToolInputError(
                f"only {len(points)} valid 3D points fall in the mask (at least 10 are needed); "
                "check that the mask and point cloud come from the same image"
            )
        points = points[remove_outliers(points)]
        finite = np.all(np.isfinite(cloud), axis=1)
        started = time.perf_counter()
        candidates = self.backend.sample(points, cloud[finite & ~selection])
        elapsed = time.perf_counter() - started
        free = [c for c in candidates if c.collision_free]
        if not free:
            raise ToolInputError(
                f"none of {len(candidates)} sampled grasps is collision-free; the object may be "
                "too wide (> 8 cm) or enclosed; try another object or a tighter mask"
            )
        best = max(free, key=self._rank)
        pose = best.pose.copy()
        keypoints_3d = grasp_keypoints(pose, best.width)
        keypoints_2d = project_to_normalised(keypoints_3d, focal, width, height)
        if keypoints_2d[3, 0] > keypoints_2d[4, 0]:  # the first finger is the one further left in the image
            pose = pose @ np.diag([-1.0, -1.0, 1.0, 1.0])
            keypoints_3d = grasp_keypoints(pose, best.width)
            keypoints_2d = project_to_normalised(keypoints_3d, focal, width, height)
        axis_tips = pose[:3, 3] + self.axis_length_m * pose[:3, :3].T
        pixels = project_to_normalised(np.vstack([pose[:3, 3], axis_tips]), focal, width, height) * [
            width,
            height,
        ]
        overlay = to_pil(draw_axes(rgb, pixels[0], pixels[1:]))
        percent_free = 100.0 * len(free) / len(candidates)
        names = ("centre", "left finger base", "right finger base", "left finger tip", "right finger tip")
        listed = "; ".join(f"{n} ({p[0]:.3f}, {p[1]:.3f})" for n, p in zip(names, keypoints_2d, strict=True))
        text = (
            f"Best collision-free grasp: confidence {best.score:.3f}, opening {100 * best.width:.1f} cm. "
            f"Sampled {len(candidates)} grasps, {percent_free:.1f}% collision-free.\n"
            f"Gripper points (normalised): {listed}."
        )
        value = {
            "grasp_pose": pose,
            "confidence": best.score,
            "width_m": best.width,
            "keypoints_2d": keypoints_2d,
            "keypoints_3d": keypoints_3d,
            "num_sampled": len(candidates),
            "collision_free_percent": percent_free,
        }
        return ToolOutput(
            value=value,
            text=text,
            images=[overlay],
            variables={"grasp_pose": pose, "grasp_keypoints_2d": keypoints_2d.tolist()},
            metadata={"backend": self.backend_name, "backend_s": elapsed},
        )
