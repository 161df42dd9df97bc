"""`mock_robot` and `robot`: the paper's robot tools, over a sample's data or a simulated arm.

A tool never sees its session, so per-conversation state rides on session variables: ``load_scene``
stores ``$mock_data`` / ``$robot_world`` and every other method defaults its last argument to that name,
which the router resolves per session (the model still calls ``robot.capture_image()`` bare). `robot`
keeps its worlds in actor memory (serve it with ``num_actors: 1``) and moves only through a
:class:`~spacetools.tools.robot_driver.RobotDriver`; `mock_robot` is stateless and always succeeds.
"""

from __future__ import annotations

import collections
import json
import numbers
import pathlib
import threading
import time
import uuid
from typing import Any

import cv2
import numpy as np
from PIL import Image

from spacetools.scenes.scene import Scene
from spacetools.tools.image_ops import depth_to_point_cloud
from spacetools.tools.inputs import ToolInputError, guarded, normalised_point, to_pil
from spacetools.tools.robot_driver import DRIVERS, ActionResult, Capture, RobotDriver
from spacetools.toolshed.decorator import tool_method
from spacetools.toolshed.outputs import ErrorKind, ToolOutput

__all__ = [
    "MOCK_DATA_KEYS",
    "MockRobot",
    "Robot",
    "as_grasp_pose",
    "as_point_2d",
    "as_point_3d",
    "as_scene",
    "colourise_depth",
    "render_mock_data",
]

MOCK_DATA_KEYS = ("mock_image", "mock_depth_map", "mock_point_cloud", "mock_focal_length_px", "image_width",
                  "image_height")
MAX_DISTANCE_M = 10.0


# --- argument checking ---------------------------------------------------------------------------
def as_scene(scene: Any) -> Scene:
    """A :class:`Scene` from a Scene, its ``to_dict()``, a scene-label JSON (``{"scene": ...}``), JSON text
    or a path to a ``scenes/<id>.json`` file."""
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, (str, pathlib.Path)):
        text = str(scene)
        if text.lstrip().startswith("{"):
            try:
                scene = json.loads(text)
            except json.JSONDecodeError as error:
                raise ToolInputError(f"scene is not valid JSON: {error}") from None
        else:
            path = pathlib.Path(text)
            if path.suffix != ".json" or not path.is_file():
                raise ToolInputError(f"scene must be a scene dict, JSON text or a scenes/<id>.json file; "
                                     f"{text[:80]!r} is none of these")
            scene = json.loads(path.read_text())
    if isinstance(scene, dict) and isinstance(scene.get("scene"), dict):
        scene = scene["scene"]
    if not isinstance(scene, dict):
        raise ToolInputError(f"scene must be a Scene, a scene dict or JSON, got {type(scene).__name__}",
                             ErrorKind.BAD_ARGUMENTS)
    missing = [key for key in ("scene_id", "seed", "objects", "camera") if key not in scene]
    if missing:
        raise ToolInputError(f"scene dict lacks {', '.join(missing)}; pass Scene.to_dict() or a scene-label JSON")
    try:
        return Scene.from_dict(scene)
    except (TypeError, ValueError, KeyError) as error:
        raise ToolInputError(f"scene dict is malformed: {type(error).__name__}: {error}") from None


def _numeric_array(value: Any, name: str, example: str) -> np.ndarray:
    if isinstance(value, dict) and name in value:  # e.g. grasp_generator's raw value
        value = value[name]
    if isinstance(value, (str, bytes)) or value is None or isinstance(value, bool):
        raise ToolInputError(f"{name} must be {example}, got {type(value).__name__} {value!r:.40}",
                             ErrorKind.BAD_ARGUMENTS)
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ToolInputError(f"{name} must be {example} of numbers", ErrorKind.BAD_ARGUMENTS) from None
    return array


def as_grasp_pose(grasp_pose: Any) -> np.ndarray:
    """A rigid 4x4 TCP pose in the OpenCV camera frame (rotation re-orthonormalised).

    >>> pose = np.eye(4)
    >>> pose[2, 3] = 0.8  # 80 cm in front of the camera
    >>> as_grasp_pose(pose)[:3, 3].tolist()
    [0.0, 0.0, 0.8]
    >>> try:
    ...     as_grasp_pose(np.eye(3))
    ... except ToolInputError as error:
    ...     print(error)
    grasp_pose must be a 4x4 matrix (e.g. $grasp_pose from grasp_generator.compute_grasp), got shape (3, 3)
    """
    pose = _numeric_array(grasp_pose, "grasp_pose", "a 4x4 matrix such as $grasp_pose")
    if pose.shape != (4, 4):
        raise ToolInputError(f"grasp_pose must be a 4x4 matrix (e.g. $grasp_pose from "
                             f"grasp_generator.compute_grasp), got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ToolInputError("grasp_pose contains NaN or infinite values")
    if not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-4):
        raise ToolInputError(f"grasp_pose's last row must be [0, 0, 0, 1], got {np.round(pose[3], 4).tolist()}")
    rotation = pose[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=2e-2) or np.linalg.det(rotation) <= 0:
        raise ToolInputError("grasp_pose's 3x3 rotation is not a rotation (columns must be orthonormal, "
                             "det +1: x = y cross z, y closing, z approach)")
    u, _, vt = np.linalg.svd(rotation)
    clean = pose.copy()
    clean[:3, :3] = u @ vt
    translation = pose[:3, 3]
    if translation[2] <= 0 or np.abs(translation).max() > MAX_DISTANCE_M or np.linalg.norm(translation) > MAX_DISTANCE_M:
        raise ToolInputError(f"grasp_pose's position {np.round(translation, 3).tolist()} m is not in front of "
                             f"the camera (need z > 0, distance < {MAX_DISTANCE_M:g} m); pass a pose in the "
                             "camera frame")
    return clean


def as_point_3d(point_3d: Any) -> np.ndarray:
    """A finite [x, y, z] (m) in front of the OpenCV camera.

    >>> as_point_3d([0.1, 0.0, 0.8]).tolist()
    [0.1, 0.0, 0.8]
    """
    point = _numeric_array(point_3d, "point_3d", "[x, y, z] in metres (camera frame)").reshape(-1)
    if point.shape != (3,):
        raise ToolInputError(f"point_3d must be [x, y, z] in metres (camera frame), got {point.size} values")
    if not np.all(np.isfinite(point)):
        raise ToolInputError("point_3d contains NaN or infinite values")
    if point[2] <= 0 or np.abs(point).max() > MAX_DISTANCE_M or np.linalg.norm(point) > MAX_DISTANCE_M:
        raise ToolInputError(f"point_3d {np.round(point, 3).tolist()} is not in front of the camera (need z > 0, "
                             f"distance < {MAX_DISTANCE_M:g} m)")
    return point


def as_point_2d(point_2d: Any) -> tuple[float, float]:
    """A normalised (x, y) in [0, 1]^2 from [x, y] (a list, tuple, array or ``{"x", "y"}``)."""
    if isinstance(point_2d, dict) and {"x", "y"} <= set(point_2d):
        point_2d = [point_2d["x"], point_2d["y"]]
    if isinstance(point_2d, np.ndarray):
        point_2d = point_2d.reshape(-1).tolist()
    if isinstance(point_2d, (list, tuple)) and len(point_2d) == 1 and isinstance(point_2d[0], (list, tuple)):
        point_2d = point_2d[0]  # [[x, y]], e.g. a one-point detection list
    if not isinstance(point_2d, (list, tuple)) or len(point_2d) != 2 or not all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) for v in point_2d):
        raise ToolInputError(f"point_2d must be [x, y] normalised to [0, 1], got {point_2d!r:.60}",
                             ErrorKind.BAD_ARGUMENTS)
    return normalised_point(point_2d[0], point_2d[1], "point_2d")


# --- shared output pieces ------------------------------------------------------------------------
def colourise_depth(depth: np.ndarray) -> np.ndarray:
    """Depth as colours: near is cool (blue/purple), far is warm (red/yellow); invalid pixels black.

    >>> out = colourise_depth(np.array([[1.0, 2.0]], np.float32))
    >>> out.shape, bool(out[0, 0, 2] > out[0, 0, 0]), bool(out[0, 1, 0] > out[0, 1, 2])
    ((1, 2, 3), True, True)
    """
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        return np.zeros(depth.shape + (3,), np.uint8)
    low, high = np.percentile(depth[valid], [1, 99]) if valid.sum() > 10 else (depth[valid].min(), depth[valid].max())
    scaled = np.clip((depth - low) / max(high - low, 1e-6), 0, 1)
    coloured = cv2.applyColorMap((np.nan_to_num(scaled) * 255).astype(np.uint8).reshape(depth.shape[0], -1),
                                 cv2.COLORMAP_PLASMA)[..., ::-1]
    coloured = np.ascontiguousarray(coloured)
    coloured[~valid] = 0
    return coloured


def _depth_summary(depth: np.ndarray, focal: float) -> str:
    valid = depth[np.isfinite(depth) & (depth > 0)]
    height, width = depth.shape
    stats = (f"min {valid.min():.3f} m, max {valid.max():.3f} m, mean {valid.mean():.3f} m, median "
             f"{np.median(valid):.3f} m" if valid.size else "no valid depth")
    return f"Depth map {width}x{height} px, focal length {focal:.1f} px; depth {stats}"


def _depth_output(rgb: np.ndarray, depth: np.ndarray, focal: float, with_cloud: bool, source: str) -> ToolOutput:
    height, width = depth.shape
    image = to_pil(rgb)
    visual = to_pil(colourise_depth(depth))
    value = {"image": image, "depth_map": depth, "depth_map_visualization": visual, "focal_length_px": focal,
             "width": width, "height": height}
    variables = {"depth_map": depth, "focal_length_px": focal}
    text = f"{_depth_summary(depth, focal)} ({source})."
    if with_cloud:
        cloud = depth_to_point_cloud(depth, focal)
        value["point_cloud"] = cloud
        variables["point_cloud"] = cloud
        text += (f" Point cloud: {len(cloud)} points (organised, row-major, one per pixel) in the camera frame "
                 "(x right, y down, z forward, metres).")
    return ToolOutput(value=value, text=text, images=[visual], variables=variables)


def render_mock_data(scene: Scene, shadows: bool = True) -> dict:
    """The ``mock_data`` of a scene: its render (RGB, metric depth, organised cloud) and intrinsics."""
    import pybullet

    from spacetools.scenes.world import build_world, connect, render

    client = connect()
    try:
        observation = render(client, scene.camera, build_world(client, scene, static=True), shadows=shadows)
    finally:
        pybullet.disconnect(client)
    focal = float(observation.intrinsics[0, 0])
    height, width = observation.depth.shape
    return {"mock_image": to_pil(observation.rgb), "mock_depth_map": observation.depth,
            "mock_point_cloud": depth_to_point_cloud(observation.depth, focal), "mock_focal_length_px": focal,
            "image_width": width, "image_height": height, "scene_id": scene.scene_id}


def _check_mock_data(mock_data: Any, keys: tuple[str, ...]) -> dict:
    if isinstance(mock_data, str):
        raise ToolInputError(f"mock_data {mock_data!r} is not loaded; call mock_robot.load_scene(scene) first "
                             "(it stores $mock_data)", ErrorKind.UNKNOWN_VARIABLE)
    if not isinstance(mock_data, dict):
        raise ToolInputError(f"mock_data must be the $mock_data dict from mock_robot.load_scene, got "
                             f"{type(mock_data).__name__}", ErrorKind.BAD_ARGUMENTS)
    missing = [key for key in keys if key not in mock_data]
    if missing:
        raise ToolInputError(f"mock_data lacks {', '.join(missing)}; expected the keys {', '.join(MOCK_DATA_KEYS)}")
    if "mock_depth_map" in keys:
        depth = mock_data["mock_depth_map"]
        if not isinstance(depth, np.ndarray) or depth.ndim != 2 or depth.dtype.kind != "f":
            raise ToolInputError("mock_data['mock_depth_map'] must be an HxW float array of metres")
        focal = mock_data["mock_focal_length_px"]
        if isinstance(focal, bool) or not isinstance(focal, numbers.Real) or not focal > 0:
            raise ToolInputError("mock_data['mock_focal_length_px'] must be a positive number")
    return mock_data


def _mock_image(mock_data: dict) -> np.ndarray:
    image = mock_data["mock_image"]
    array = np.asarray(image.convert("RGB")) if isinstance(image, Image.Image) else np.asarray(image)
    if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8:
        raise ToolInputError("mock_data['mock_image'] must be an RGB image")
    return array


class MockRobot:
    """The paper's ``mock_robot``: the sample's own image and depth, and actions that always succeed.

    Args:
        backend: ``"scene"``: ``load_scene`` renders the sample's scene record (the only backend).
        backend_options: ``{"shadows": bool}`` for the render.
    """

    def __init__(self, backend: str = "scene", backend_options: dict | None = None):
        if backend != "scene":
            raise ValueError(f"unknown mock_robot backend {backend!r}; expected 'scene'")
        self.backend_name = backend
        self.shadows = bool((backend_options or {}).get("shadows", True))

    @tool_method(deterministic=True)
    @guarded
    def load_scene(self, scene: dict | str) -> ToolOutput:
        """Load the sample this conversation is about (done by the environment, before the model acts).

        Args:
            scene: the scene record: Scene.to_dict(), a scene-label JSON, JSON text or a scenes/<id>.json path.
        """
        parsed = as_scene(scene)
        data = render_mock_data(parsed, self.shadows)
        return ToolOutput(value=data, text=f"Mock robot ready on scene {parsed.scene_id} "
                          f"({data['image_width']}x{data['image_height']} camera).",
                          images=[data["mock_image"]], variables={"mock_data": data})

    @tool_method(deterministic=True)
    @guarded
    def capture_image(self, mock_data: dict = "$mock_data") -> ToolOutput:
        """Capture an RGB image from the (mock) robot camera.

        Args:
            mock_data: the sample's data; leave out to use this conversation's $mock_data.
        """
        data = _check_mock_data(mock_data, ("mock_image",))
        rgb = _mock_image(data)
        image = to_pil(rgb)
        height, width = rgb.shape[:2]
        return ToolOutput(value={"image": image, "image_shape": [height, width, 3]},
                          text=f"Captured a {width}x{height} image from the robot camera.",
                          images=[image], variables={"captured_image": image})

    @tool_method(deterministic=True)
    @guarded
    def get_depth(self, mock_data: dict = "$mock_data") -> ToolOutput:
        """Read the depth map of the (mock) robot's depth sensor.

        Args:
            mock_data: the sample's data; leave out to use this conversation's $mock_data.
        """
        return self._depth(mock_data, with_cloud=False)

    @tool_method(deterministic=True)
    @guarded
    def get_depth_with_pointcloud(self, mock_data: dict = "$mock_data") -> ToolOutput:
        """Read the depth map of the (mock) robot's depth sensor and its 3D point cloud (camera frame).

        Args:
            mock_data: the sample's data; leave out to use this conversation's $mock_data.
        """
        return self._depth(mock_data, with_cloud=True)

    @staticmethod
    def _depth(mock_data: Any, with_cloud: bool) -> ToolOutput:
        data = _check_mock_data(mock_data, MOCK_DATA_KEYS[:2] + MOCK_DATA_KEYS[3:4])
        return _depth_output(_mock_image(data), data["mock_depth_map"], float(data["mock_focal_length_px"]),
                             with_cloud=with_cloud, source="mock depth sensor")

    @tool_method
    @guarded
    def execute_grasp(self, grasp_pose: np.ndarray) -> ToolOutput:
        """Execute a grasp at a pose (mock: always succeeds on a valid pose).

        Args:
            grasp_pose: 4x4 gripper pose in the camera frame (OpenCV), e.g. "$grasp_pose".
        """
        started = time.perf_counter()
        pose = as_grasp_pose(grasp_pose)
        elapsed = time.perf_counter() - started
        return ToolOutput(value={"success": True, "execution_time_s": elapsed},
                          text=f"Grasp executed successfully at [{pose[0, 3]:.3f}, {pose[1, 3]:.3f}, "
                          f"{pose[2, 3]:.3f}] m (camera frame); the object is held.")

    @tool_method
    @guarded
    def place_object_at_2d_location(self, point_2d: list) -> ToolOutput:
        """Place the held object at a normalised image point (mock: always succeeds on a valid point).

        Args:
            point_2d: [x, y] normalised to [0, 1] where the object should go.
        """
        started = time.perf_counter()
        x, y = as_point_2d(point_2d)
        return ToolOutput(value={"success": True, "execution_time_s": time.perf_counter() - started},
                          text=f"Object placed successfully at image point ({x:.3f}, {y:.3f}).")

    @tool_method
    @guarded
    def place_object_at_3d_location(self, point_3d: list) -> ToolOutput:
        """Place the held object at a 3D point (mock: always succeeds on a valid point).

        Args:
            point_3d: [x, y, z] in metres in the camera frame where the object should go.
        """
        started = time.perf_counter()
        point = as_point_3d(point_3d)
        return ToolOutput(value={"success": True, "execution_time_s": time.perf_counter() - started},
                          text=f"Object placed successfully at [{point[0]:.3f}, {point[1]:.3f}, {point[2]:.3f}] m.")


# --- the simulated (or real) robot ---------------------------------------------------------------
class _World:
    """One conversation's robot: its driver, its scene and a lock (calls of one world never interleave)."""

    def __init__(self, driver: RobotDriver, scene: Scene):
        self.driver = driver
        self.scene = scene
        self.lock = threading.Lock()
        #: What each motion did (for judges and failure attribution; a model reads only the tool text).
        self.events: list[dict] = []

    def record(self, action: str, result: ActionResult, **fields: Any) -> None:
        details = {k: v for k, v in result.details.items() if isinstance(v, (bool, int, float, str))}
        name = None if result.object_index is None else self.scene.objects[result.object_index].name
        self.events.append({"action": action, "success": bool(result.success), "reason": result.reason,
                            "object_index": result.object_index, "object_name": name,
                            "simulated_s": float(result.simulated_s), "details": details, **fields})


class Robot:
    """The paper's ``robot`` tool over a :class:`RobotDriver` (default: the pybullet Franka Panda).

    Args:
        backend: a key of ``robot_driver.DRIVERS`` (``"pybullet"``).
        backend_options: keyword arguments of the driver (``gripper_force``, ``place_tolerance``, ...).
        max_worlds: worlds kept per actor; loading one more closes the least recently used.
    """

    def __init__(self, backend: str = "pybullet", backend_options: dict | None = None, max_worlds: int = 8):
        if backend not in DRIVERS:
            raise ValueError(f"unknown robot backend {backend!r}; expected one of {sorted(DRIVERS)}")
        self.backend_name = backend
        self.backend_options = dict(backend_options or {})
        DRIVERS[backend](**self.backend_options)  # fail at start-up on a bad option, not on first use
        self.max_worlds = int(max_worlds)
        self.worlds: collections.OrderedDict[str, _World] = collections.OrderedDict()
        self._spare: list[RobotDriver] = []
        self._lock = threading.Lock()

    def close(self) -> None:
        with self._lock:
            for driver in [w.driver for w in self.worlds.values()] + self._spare:
                driver.close()
            self.worlds.clear()
            self._spare.clear()

    def _world(self, world: Any) -> _World:
        with self._lock:
            if isinstance(world, str) and world.startswith("$") and len(self.worlds) == 1:
                world = next(iter(self.worlds))  # in-process use: the only world there is
            if not isinstance(world, str) or world not in self.worlds:
                loaded = ", ".join(self.worlds) or "none"
                raise ToolInputError(
                    f"robot world {world!r:.60} is not loaded here (loaded: {loaded}); call "
                    "robot.load_scene(scene) first, it stores $robot_world", ErrorKind.UNKNOWN_VARIABLE)
            self.worlds.move_to_end(world)
            return self.worlds[world]

    def world_driver(self, world: str = "$robot_world") -> RobotDriver:
        """The driver behind a world (for evaluation code that reads the physics)."""
        return self._world(world).driver

    @tool_method
    @guarded
    def load_scene(self, scene: dict | str) -> ToolOutput:
        """Set up the robot in the sample's scene (done by the environment, before the model acts).

        Args:
            scene: the scene record: Scene.to_dict(), a scene-label JSON, JSON text or a scenes/<id>.json path.
        """
        parsed = as_scene(scene)
        started = time.perf_counter()
        with self._lock:  # a released world's driver is reused: its physics servers are already up
            driver = self._spare.pop() if self._spare else DRIVERS[self.backend_name](**self.backend_options)
        driver.reset(parsed)
        world_id = f"{parsed.scene_id}#{uuid.uuid4().hex[:8]}"
        with self._lock:
            self.worlds[world_id] = _World(driver, parsed)
            evicted = [self.worlds.popitem(last=False)[1] for _ in range(len(self.worlds) - self.max_worlds)]
        for old in evicted:  # the least recently used worlds, once any call on them has finished
            with old.lock:
                old.driver.close()
        image = to_pil(driver.capture().rgb)
        return ToolOutput(value={"world": world_id, "image": image},
                          text=f"Robot ready in scene {parsed.scene_id} (world {world_id}).", images=[image],
                          variables={"robot_world": world_id, "captured_image": image},
                          metadata={"load_s": time.perf_counter() - started})

    @tool_method
    @guarded
    def inspect_world(self, world: str = "$robot_world") -> ToolOutput:
        """The simulator's true state, for evaluation harnesses only (never offer it to a model).

        Args:
            world: the world to read; leave out for this conversation's $robot_world.
        """
        entry = self._world(world)
        with entry.lock:
            driver = entry.driver
            truth = driver.ground_truth() or {}
            value = {"scene_id": entry.scene.scene_id, "events": [dict(e) for e in entry.events],
                     "held": truth.get("held"), "simulated_s": float(getattr(driver, "simulated_s", 0.0))}
            if hasattr(driver, "object_pose_world"):
                value["object_poses_world"] = [driver.object_pose_world(i).tolist()
                                               for i in range(len(entry.scene.objects))]
                value["at_rest"] = driver.objects_at_rest()
            if hasattr(driver, "segmentation"):
                value["instance_mask"] = driver.segmentation()
        text = (f"World {world}: {len(value['events'])} motions, holding "
                f"{value['held'] or 'nothing'}.")
        return ToolOutput(value=value, text=text)

    @tool_method
    @guarded
    def release_world(self, world: str = "$robot_world") -> ToolOutput:
        """Free this conversation's simulated world (done by the environment at the end of an episode).

        Args:
            world: the world to free; leave out for this conversation's $robot_world.
        """
        entry = self._world(world)
        with self._lock:
            for key in [k for k, w in self.worlds.items() if w is entry]:
                del self.worlds[key]
        with entry.lock, self._lock:
            if len(self._spare) < 2:
                self._spare.append(entry.driver)
            else:
                entry.driver.close()
        return ToolOutput(value=True, text="Robot world released.")

    @tool_method
    @guarded
    def capture_image(self, world: str = "$robot_world") -> ToolOutput:
        """Capture an RGB image from the robot camera.

        Args:
            world: leave out (this conversation's robot, $robot_world).
        """
        entry = self._world(world)
        with entry.lock:
            frame = entry.driver.capture()
        image = to_pil(frame.rgb)
        height, width = frame.rgb.shape[:2]
        return ToolOutput(value={"image": image, "image_shape": [height, width, 3]},
                          text=f"Captured a {width}x{height} image from the robot camera.",
                          images=[image], variables={"captured_image": image})

    @tool_method
    @guarded
    def get_depth(self, world: str = "$robot_world") -> ToolOutput:
        """Read the depth map from the robot's depth sensor.

        Args:
            world: leave out (this conversation's robot, $robot_world).
        """
        return self._depth(world, with_cloud=False)

    @tool_method
    @guarded
    def get_depth_with_pointcloud(self, world: str = "$robot_world") -> ToolOutput:
        """Read the depth map from the robot's depth sensor and its 3D point cloud (camera frame).

        Args:
            world: leave out (this conversation's robot, $robot_world).
        """
        return self._depth(world, with_cloud=True)

    def _depth(self, world: Any, with_cloud: bool) -> ToolOutput:
        entry = self._world(world)
        with entry.lock:
            frame: Capture = entry.driver.capture()
        return _depth_output(frame.rgb, frame.depth, frame.focal_length_px, with_cloud, "robot depth sensor")

    def _act(self, entry: _World, result: ActionResult, started: float, done: str, what: str) -> ToolOutput:
        frame = entry.driver.capture()
        image = to_pil(frame.rgb)
        elapsed = time.perf_counter() - started
        value = {"success": bool(result.success), "execution_time_s": elapsed, "simulated_time_s": result.simulated_s,
                 "image": image, "object_index": result.object_index, "details": dict(result.details)}
        if result.object_index is not None:
            value["object_name"] = entry.scene.objects[result.object_index].name
        value["ground_truth"] = entry.driver.ground_truth()  # for judges; the model reads only the text
        timing = f"(execution {elapsed:.2f} s, robot time {result.simulated_s:.1f} s)"
        text = f"{done} {timing}." if result.success else f"{what} failed: {result.reason} {timing}."
        return ToolOutput(value=value, text=text, images=[image], variables={"captured_image": image})

    @tool_method
    @guarded
    def execute_grasp(self, grasp_pose: np.ndarray, world: str = "$robot_world") -> ToolOutput:
        """Move the gripper to a grasp pose via a pre-grasp point, close it and lift.

        Args:
            grasp_pose: 4x4 gripper pose in the camera frame (OpenCV: origin between the fingertips,
                z approach, y closing), e.g. "$grasp_pose".
            world: leave out (this conversation's robot, $robot_world).
        """
        pose = as_grasp_pose(grasp_pose)
        entry = self._world(world)
        started = time.perf_counter()
        with entry.lock:
            if entry.driver.holding is not None:
                raise ToolInputError("the gripper already holds an object; place it before grasping again")
            result = entry.driver.grasp(pose)
            entry.record("grasp", result, pose_camera=pose.tolist())
            lift = result.details.get("lift_m", 0.0)
            return self._act(entry, result, started, f"Grasp succeeded: the object is held, lifted {100 * lift:.0f} cm",
                             "Grasp")

    @tool_method
    @guarded
    def place_object_at_2d_location(self, point_2d: list, world: str = "$robot_world") -> ToolOutput:
        """Place the held object where a normalised image point lands in the scene (a ray is cast from
        the camera through the point).

        Args:
            point_2d: [x, y] normalised to [0, 1] where the object should go.
            world: leave out (this conversation's robot, $robot_world).
        """
        x, y = as_point_2d(point_2d)
        entry = self._world(world)
        started = time.perf_counter()
        with entry.lock:
            if entry.driver.holding is None:
                raise ToolInputError("the gripper holds nothing; execute a grasp first")
            point = entry.driver.surface_point(x, y)
            if point is None:
                raise ToolInputError(f"the ray through ({x:.3f}, {y:.3f}) hits no surface; pick a point on the table")
            result = entry.driver.place(point)
            entry.record("place", result, point_camera=[float(v) for v in point], point_2d=[x, y])
            done = (f"Placed the object at ({x:.3f}, {y:.3f}) = [{point[0]:.3f}, {point[1]:.3f}, {point[2]:.3f}] m; "
                    "it is at rest and released")
            return self._act(entry, result, started, done, "Placement")

    @tool_method
    @guarded
    def place_object_at_3d_location(self, point_3d: list, world: str = "$robot_world") -> ToolOutput:
        """Move the held object over a 3D point (a surface point, camera frame), lower it and release it.

        Args:
            point_3d: [x, y, z] in metres in the camera frame where the object should rest.
            world: leave out (this conversation's robot, $robot_world).
        """
        point = as_point_3d(point_3d)
        entry = self._world(world)
        started = time.perf_counter()
        with entry.lock:
            if entry.driver.holding is None:
                raise ToolInputError("the gripper holds nothing; execute a grasp first")
            result = entry.driver.place(point)
            entry.record("place", result, point_camera=[float(v) for v in point])
            done = f"Placed the object at [{point[0]:.3f}, {point[1]:.3f}, {point[2]:.3f}] m; it is at rest and released"
            return self._act(entry, result, started, done, "Placement")
