"""Robot drivers behind the `robot` tool: a small interface and a pybullet-simulated Franka Panda.

Poses cross the :class:`RobotDriver` interface in the OpenCV camera frame, so a real arm plugs in by
owning its own calibration. The simulator rebuilds the scene with ``scenes.world.build_world`` (dynamic
objects), mounts the arm beside the table, moves by IK waypoints under position control, and reads
grasp / place success from the physics (what rose with the gripper, what came to rest where).
"""

from __future__ import annotations

import abc
import dataclasses
import math

import numpy as np
import pybullet

from spacetools.scenes.catalog import GRIPPER_MAX_WIDTH, TABLE_RGBA
from spacetools.scenes.geometry import depth_buffer_to_metres, make_pose, matrix_to_quat, quat_to_matrix
from spacetools.scenes.scene import Scene
from spacetools.scenes.world import FLOOR_DEPTH, build_world, connect, view_and_projection

__all__ = [
    "DRIVERS",
    "ActionResult",
    "Capture",
    "PybulletFrankaDriver",
    "RobotDriver",
]


@dataclasses.dataclass
class Capture:
    """One camera frame: RGB (HxWx3 uint8), metric z-depth (HxW float32, m) and the intrinsics."""

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray

    @property
    def focal_length_px(self) -> float:
        return float(self.intrinsics[0, 0])


@dataclasses.dataclass
class ActionResult:
    """What a motion did. ``reason`` says why it failed, in words a model can act on.

    ``simulated_s`` is the robot time the motion took (physics time in simulation); ``details`` holds
    measurements (lift height, placement error, IK residual) for logs and tests.
    """

    success: bool
    reason: str = ""
    object_index: int | None = None
    simulated_s: float = 0.0
    details: dict = dataclasses.field(default_factory=dict)


class RobotDriver(abc.ABC):
    """A robot arm with a parallel gripper and a fixed camera; poses in the OpenCV camera frame.

    A pose is a 4x4 TCP pose (origin between the fingertips, z approach, y closing), a position a
    3-vector in metres. ``reset`` must be called before anything else.
    """

    @abc.abstractmethod
    def reset(self, scene: Scene) -> None:
        """Set up ``scene`` (a simulator rebuilds it; a real robot would check that it matches)."""

    @abc.abstractmethod
    def capture(self) -> Capture:
        """An RGB-D frame from the robot's camera."""

    @abc.abstractmethod
    def move_to(self, pose: np.ndarray) -> ActionResult:
        """Move the TCP to ``pose`` (collision-unaware; the grasp and place motions add waypoints)."""

    @abc.abstractmethod
    def grasp(self, pose: np.ndarray) -> ActionResult:
        """Approach ``pose`` through a pre-grasp point, close the gripper, lift; success = object held."""

    @abc.abstractmethod
    def place(self, position: np.ndarray) -> ActionResult:
        """Carry the held object over ``position`` (a surface point), lower it there and release it."""

    @abc.abstractmethod
    def home(self) -> ActionResult:
        """Open the gripper and return to a pose that leaves the camera's view of the table clear."""

    @property
    @abc.abstractmethod
    def holding(self) -> int | None:
        """Index (in ``scene.objects``) of the object in the gripper, or None."""

    def surface_point(self, x: float, y: float) -> np.ndarray | None:
        """The scene surface point seen at normalised image point (x, y), camera frame; None if none.

        The default shoots the ray against the depth image; simulators may cast it in their world.
        """
        frame = self.capture()
        height, width = frame.depth.shape
        row, column = min(int(y * height), height - 1), min(int(x * width), width - 1)
        depth = float(frame.depth[row, column])
        if not math.isfinite(depth) or depth <= 0:
            return None
        k = frame.intrinsics
        return np.array([(x * width - k[0, 2]) / k[0, 0] * depth, (y * height - k[1, 2]) / k[1, 1] * depth, depth])

    def ground_truth(self) -> dict | None:
        """What a judge may read but a policy may not: true object poses (simulators only; None here)."""
        return None

    def close(self) -> None:
        """Release the robot (disconnect a simulator)."""


# --- the simulated Franka Panda ------------------------------------------------------------------

ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
GRASP_LINK = 11
LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
# Elbow up, hand down over the robot's front: IK's null-space rest posture.
READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])
ARM_FORCES = (87.0,) * 4 + (12.0,) * 3
# The pedestal is a wooden extension of the table: a dark box beside the table reads as a black bin to a
# pointing model (it did, in the robot study), which real mounts avoid by sitting outside the view.
PEDESTAL_RGBA = TABLE_RGBA
# The arm's collision group: it still collides with everything, but scene rays pass through it.
ROBOT_GROUP = 1 << 5


class PybulletFrankaDriver(RobotDriver):
    """A Franka Panda (``pybullet_data/franka_panda``) acting in a rebuilt scene, headless.

    Args:
        time_step: physics step (s).
        tcp_offset: fingertip centre beyond the URDF's ``panda_grasptarget`` link along approach (m).
        pre_grasp_distance: the pre-grasp point lies this far back along the approach (m).
        lift_height: how far the object is lifted after closing (m).
        success_lift: an object counts as held when it rose at least this much (m) ...
        hold_s: ... and still touches both fingers after this much more time (s).
        gripper_force: closing force per finger (N).
        place_clearance: the held object's bottom stops this far above the target before release (m).
        place_tolerance: a placement succeeds when the object rests within this horizontal distance (m).
        ik_tolerance: largest TCP position error (m) accepted from IK before a motion is refused.
        finger_friction: lateral friction of the finger pads.
        speed: joint-space speed limit (rad/s) used to time the interpolated motions.
        shadows: render shadows in captures.
    """

    def __init__(
        self,
        time_step: float = 1.0 / 240.0,
        tcp_offset: float = 0.009,
        pre_grasp_distance: float = 0.10,
        lift_height: float = 0.15,
        success_lift: float = 0.05,
        hold_s: float = 0.5,
        gripper_force: float = 40.0,
        place_clearance: float = 0.01,
        place_tolerance: float = 0.05,
        ik_tolerance: float = 0.01,
        finger_friction: float = 1.5,
        speed: float = 1.5,
        mount_height: float = 0.15,
        mount_offset: float = 0.12,
        shadows: bool = True,
    ):
        self.time_step = float(time_step)
        self.tcp_offset = float(tcp_offset)
        self.pre_grasp_distance = float(pre_grasp_distance)
        self.lift_height = float(lift_height)
        self.success_lift = float(success_lift)
        self.hold_s = float(hold_s)
        self.gripper_force = float(gripper_force)
        self.place_clearance = float(place_clearance)
        self.place_tolerance = float(place_tolerance)
        self.ik_tolerance = float(ik_tolerance)
        self.finger_friction = float(finger_friction)
        self.speed = float(speed)
        self.mount_height = float(mount_height)
        self.mount_offset = float(mount_offset)
        self.shadows = bool(shadows)
        self.client: int | None = None
        self._ik_client: int | None = None
        self.scene: Scene | None = None
        self.bodies: dict = {}
        self.robot = -1
        self._ik_robot = -1
        self._ik_base: np.ndarray | None = None
        self._held: int | None = None
        self._steps = 0
        self.base_pose = np.eye(4)

    # ------------------------------------------------------------------ set-up
    def reset(self, scene: Scene) -> None:
        if self.client is None:
            self.client = connect()
            self._ik_client = connect()
        self.scene = scene
        self.bodies = build_world(self.client, scene, static=False)
        pybullet.setTimeStep(self.time_step, physicsClientId=self.client)
        self.base_pose = self.mount_pose(scene)
        hx, hy, hz = 0.09, 0.09, 0.5 * (FLOOR_DEPTH + self.mount_height)
        base_xyz = self.base_pose[:3, 3]
        pybullet.createMultiBody(
            0, pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=self.client),
            pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=PEDESTAL_RGBA,
                                       physicsClientId=self.client),
            basePosition=[base_xyz[0], base_xyz[1], base_xyz[2] - hz], physicsClientId=self.client)
        quat = matrix_to_quat(self.base_pose[:3, :3])
        self.robot = pybullet.loadURDF("franka_panda/panda.urdf", base_xyz.tolist(), quat, useFixedBase=True,
                                       physicsClientId=self.client)
        # The kinematic twin that IK iterates on (loadURDF, not a base reset: that would place the
        # base's inertial frame, 5 cm off the link frame).
        if self._ik_base is None or not np.allclose(self._ik_base, self.base_pose):
            pybullet.resetSimulation(physicsClientId=self._ik_client)
            self._ik_robot = pybullet.loadURDF("franka_panda/panda.urdf", base_xyz.tolist(), quat,
                                               useFixedBase=True, physicsClientId=self._ik_client)
            self._ik_base = self.base_pose.copy()
        for link in range(-1, pybullet.getNumJoints(self.robot, physicsClientId=self.client)):
            pybullet.setCollisionFilterGroupMask(self.robot, link, ROBOT_GROUP, -1, physicsClientId=self.client)
        for finger in FINGER_JOINTS:
            pybullet.changeDynamics(self.robot, finger, lateralFriction=self.finger_friction,
                                    spinningFriction=0.01, physicsClientId=self.client)
        self._held = None
        self._steps = 0
        self._set_joints(self._home_joints(), opening=GRIPPER_MAX_WIDTH)

    def mount_pose(self, scene: Scene) -> np.ndarray:
        """The arm's base: on a pedestal ``mount_height`` above the table top, ``mount_offset`` beyond
        the middle of the long edge that the camera looks at least from (so the arm rarely hides the
        table), facing the table centre. 15 cm up and 12 cm out, IK reaches 95% of a top-down grid over
        the table (the rest: right under the base and the two far corners)."""
        _, hy, _ = scene.table_half_extents
        side = -1.0 if scene.camera.eye[1] >= 0 else 1.0
        yaw = -side * math.pi / 2.0  # base x axis points at the table
        rotation = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        return make_pose(rotation, (0.0, side * (hy + self.mount_offset), self.mount_height))

    @staticmethod
    def _home_joints() -> np.ndarray:
        # Turned away from the table and folded: out of the camera's view of the objects.
        home = READY.copy()
        home[0], home[1], home[3] = 2.85, -0.6, -2.6
        return home

    def close(self) -> None:
        for client in (self.client, self._ik_client):
            if client is not None:
                try:
                    pybullet.disconnect(client)
                except pybullet.error:
                    pass
        self.client = self._ik_client = None
        self._ik_base = None

    def _require(self) -> None:
        if self.client is None or self.scene is None:
            raise RuntimeError("the robot has no scene; call reset(scene) first")

    # ------------------------------------------------------------------ frames
    @property
    def camera_to_world(self) -> np.ndarray:
        return self.scene.camera.camera_to_world

    def to_world(self, pose_camera: np.ndarray) -> np.ndarray:
        return self.camera_to_world @ pose_camera

    def to_camera(self, pose_world: np.ndarray) -> np.ndarray:
        return self.scene.camera.world_to_camera @ pose_world

    def point_to_world(self, point_camera) -> np.ndarray:
        return (self.camera_to_world @ np.append(np.asarray(point_camera, dtype=np.float64), 1.0))[:3]

    # ------------------------------------------------------------------ state
    def _joints(self) -> np.ndarray:
        states = pybullet.getJointStates(self.robot, ARM_JOINTS, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def _set_joints(self, joints: np.ndarray, opening: float) -> None:
        for j, q in zip(ARM_JOINTS, joints):
            pybullet.resetJointState(self.robot, j, float(q), physicsClientId=self.client)
        for j in FINGER_JOINTS:
            pybullet.resetJointState(self.robot, j, opening / 2.0, physicsClientId=self.client)
        self._command(joints, opening / 2.0)

    def tcp_pose_world(self) -> np.ndarray:
        state = pybullet.getLinkState(self.robot, GRASP_LINK, computeForwardKinematics=True,
                                      physicsClientId=self.client)
        pose = make_pose(quat_to_matrix(state[5]), state[4])
        pose[:3, 3] += pose[:3, 2] * self.tcp_offset
        return pose

    def tcp_pose(self) -> np.ndarray:
        """The TCP pose in the camera frame."""
        return self.to_camera(self.tcp_pose_world())

    def object_pose_world(self, index: int) -> np.ndarray:
        """World pose of object ``index``'s 3D box, read from the physics."""
        spec = self.scene.objects[index]
        position, orientation = pybullet.getBasePositionAndOrientation(self.bodies["objects"][index],
                                                                      physicsClientId=self.client)
        moved = dataclasses.replace(spec, position=tuple(position), orientation=tuple(orientation))
        return moved.box_pose()

    def object_positions_world(self) -> np.ndarray:
        """(N, 3) world centres of every object's 3D box."""
        return np.array([self.object_pose_world(i)[:3, 3] for i in range(len(self.scene.objects))]).reshape(-1, 3)

    def _object_bottom(self, index: int) -> float:
        low, _ = pybullet.getAABB(self.bodies["objects"][index], physicsClientId=self.client)
        return float(low[2])

    @property
    def holding(self) -> int | None:
        return self._held

    def ground_truth(self) -> dict:
        """Every object's true 3D-box pose in the camera frame (by name) and the held object's name."""
        return {"object_poses_camera": {spec.name: self.to_camera(self.object_pose_world(i))
                                        for i, spec in enumerate(self.scene.objects)},
                "held": None if self._held is None else self.scene.objects[self._held].name}

    @property
    def simulated_s(self) -> float:
        """Physics time since the last reset (s)."""
        return self._steps * self.time_step

    # ------------------------------------------------------------------ low-level motion
    def _command(self, joints: np.ndarray, finger: float) -> None:
        pybullet.setJointMotorControlArray(self.robot, ARM_JOINTS, pybullet.POSITION_CONTROL,
                                           targetPositions=[float(q) for q in joints], forces=ARM_FORCES,
                                           physicsClientId=self.client)
        pybullet.setJointMotorControlArray(self.robot, FINGER_JOINTS, pybullet.POSITION_CONTROL,
                                           targetPositions=[finger, finger],
                                           forces=[self.gripper_force, self.gripper_force],
                                           physicsClientId=self.client)

    def _step(self, count: int) -> None:
        for _ in range(count):
            pybullet.stepSimulation(physicsClientId=self.client)
        self._steps += count

    def _finger_target(self) -> float:
        """Keep squeezing a held object; otherwise stay open."""
        return 0.0 if self._held is not None else GRIPPER_MAX_WIDTH / 2.0

    def _drive(self, target: np.ndarray, finger: float, settle_steps: int = 60) -> float:
        """Interpolate the arm from its current joints to ``target``; returns the final joint error."""
        start = self._joints()
        duration = float(np.max(np.abs(target - start))) / self.speed
        steps = max(2, math.ceil(duration / self.time_step))
        for k in range(1, steps + 1):
            self._command(start + (target - start) * (k / steps), finger)
            self._step(1)
        for _ in range(settle_steps // 10):
            if float(np.max(np.abs(self._joints() - target))) < 2e-3:
                break
            self._step(10)
        return float(np.max(np.abs(self._joints() - target)))

    def _aimed(self, position_world: np.ndarray) -> np.ndarray:
        """The ready posture with the base joint turned towards a world position."""
        local = np.linalg.inv(self.base_pose) @ np.append(position_world, 1.0)
        aimed = READY.copy()
        aimed[0] = float(np.clip(math.atan2(local[1], local[0]), LOWER[0], UPPER[0]))
        return aimed

    def _ik(self, pose_world: np.ndarray, seed: np.ndarray) -> tuple[np.ndarray, float]:
        """Joint solution for a TCP world pose, iterated on a kinematic twin; returns (joints, error m).

        Tries the given seed, then the ready posture turned towards the target (pybullet's damped
        least squares converges to a nearby solution, so the seed decides the branch).
        """
        flange = pose_world.copy()
        flange[:3, 3] -= flange[:3, 2] * self.tcp_offset
        aimed = self._aimed(flange[:3, 3])
        best = (None, math.inf)
        for start in (np.asarray(seed, dtype=np.float64), aimed):
            joints, error = self._solve(flange, start, aimed)
            if error < best[1]:
                best = (joints, error)
            if error <= self.ik_tolerance / 4:
                break
        return best

    def _solve(self, flange: np.ndarray, seed: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, float]:
        position, quat = flange[:3, 3].tolist(), matrix_to_quat(flange[:3, :3])
        client, robot = self._ik_client, self._ik_robot
        joints = seed
        for _ in range(5):
            for j, q in zip(ARM_JOINTS, joints):
                pybullet.resetJointState(robot, j, float(q), physicsClientId=client)
            solution = pybullet.calculateInverseKinematics(
                robot, GRASP_LINK, position, quat, lowerLimits=LOWER.tolist(), upperLimits=UPPER.tolist(),
                jointRanges=(UPPER - LOWER).tolist(), restPoses=rest.tolist() + [0.04, 0.04],
                maxNumIterations=200, residualThreshold=1e-5, physicsClientId=client)
            joints = np.clip(np.asarray(solution[:7]), LOWER, UPPER)
        for j, q in zip(ARM_JOINTS, joints):
            pybullet.resetJointState(robot, j, float(q), physicsClientId=client)
        state = pybullet.getLinkState(robot, GRASP_LINK, computeForwardKinematics=True, physicsClientId=client)
        error = float(np.linalg.norm(np.asarray(state[4]) - flange[:3, 3]))
        achieved = quat_to_matrix(state[5])
        angle = math.degrees(math.acos(np.clip((np.trace(achieved.T @ flange[:3, :3]) - 1) / 2, -1, 1)))
        return joints, error + 0.001 * max(0.0, angle - 2.0)  # 1 mm per degree beyond 2 degrees

    def _plan(self, poses_world: list[np.ndarray], seed: np.ndarray | None = None, transit: int = 0,
              prefix: bool = False) -> tuple[list[np.ndarray] | None, float]:
        """IK for a chain of waypoints, each seeded by the previous; None when one is out of reach.

        The first ``transit`` waypoints only keep the arm clear of the table on the way: one that is
        out of reach is dropped instead of failing the plan. With ``prefix`` the reachable start of
        the chain is returned (a lift that goes as high as the arm allows).
        """
        seed = self._joints() if seed is None else seed
        chain, worst = [], 0.0
        for position, pose in enumerate(poses_world):
            joints, error = self._ik(pose, seed)
            if error > self.ik_tolerance:
                if position < transit:
                    continue
                if prefix:
                    return chain, worst
                return None, max(worst, error)
            worst = max(worst, error)
            chain.append(joints)
            seed = joints
        return chain, worst

    def _plan_either_wrist(self, pose: np.ndarray, build, seed: np.ndarray, transit: int = 0
                           ) -> tuple[list[np.ndarray] | None, float, np.ndarray]:
        """Plan the waypoints ``build(pose)`` for a pose and its 180-degree twin about the approach axis
        (a parallel gripper is symmetric); keep the reachable one that turns the wrist least.

        Returns (joint chain or None, IK residual of the best plan, the pose variant planned)."""
        plans = []
        for variant in (pose, pose @ np.diag([-1.0, -1.0, 1.0, 1.0])):
            chain, error = self._plan(build(variant), seed, transit)
            turn = math.inf if chain is None else abs(chain[-1][6] - seed[6])
            plans.append((chain is None, turn, error, chain, variant))
        _, _, error, chain, variant = min(plans, key=lambda p: p[:3])
        return chain, error, variant

    def _linear(self, start: np.ndarray, end: np.ndarray, spacing: float = 0.02) -> list[np.ndarray]:
        count = max(1, math.ceil(np.linalg.norm(end[:3, 3] - start[:3, 3]) / spacing))
        poses = []
        for k in range(1, count + 1):
            pose = end.copy()
            pose[:3, 3] = start[:3, 3] + (end[:3, 3] - start[:3, 3]) * (k / count)
            poses.append(pose)
        return poses

    def _contacts(self, index: int) -> tuple[bool, bool]:
        body = self.bodies["objects"][index]
        return tuple(bool(pybullet.getContactPoints(self.robot, body, linkIndexA=link, physicsClientId=self.client))
                     for link in FINGER_JOINTS)

    def _open(self, steps: int = 60) -> None:
        self._command(self._joints(), GRIPPER_MAX_WIDTH / 2.0)
        self._step(steps)

    # ------------------------------------------------------------------ the interface
    def capture(self) -> Capture:
        self._require()
        camera = self.scene.camera
        view, projection = view_and_projection(camera)
        _, _, rgba, depth_buffer, _ = pybullet.getCameraImage(
            camera.width, camera.height, view, projection, renderer=pybullet.ER_TINY_RENDERER,
            shadow=int(self.shadows), lightDirection=[-0.4, 0.3, 1.0], physicsClientId=self.client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(camera.height, camera.width, 4)[..., :3]
        depth = depth_buffer_to_metres(np.asarray(depth_buffer).reshape(camera.height, camera.width),
                                       camera.near, camera.far).astype(np.float32)
        return Capture(rgb=np.ascontiguousarray(rgb), depth=depth, intrinsics=camera.intrinsics.copy())

    def segmentation(self) -> np.ndarray:
        """The camera's per-pixel object index (``scene.objects`` order; -1 for table, arm and background).

        For judges: unlike ``scenes.world.render`` it copes with the arm's bodies, added after the scene.
        """
        self._require()
        camera = self.scene.camera
        view, projection = view_and_projection(camera)
        *_, segmentation = pybullet.getCameraImage(camera.width, camera.height, view, projection,
                                                   renderer=pybullet.ER_TINY_RENDERER, physicsClientId=self.client)
        segmentation = np.asarray(segmentation, dtype=np.int64).reshape(camera.height, camera.width)
        body = segmentation & ((1 << 24) - 1)  # pybullet packs the link index above bit 24
        body[segmentation < 0] = -1
        lookup = {b: i for i, b in enumerate(self.bodies["objects"])}
        instance = np.full(body.shape, -1, dtype=np.int16)
        for b, i in lookup.items():
            instance[body == b] = i
        return instance

    def objects_at_rest(self, linear: float = 0.01, angular: float = 0.1) -> list[bool]:
        """Whether each object is (nearly) still: for judging a placement."""
        self._require()
        rest = []
        for body in self.bodies["objects"]:
            v, w = pybullet.getBaseVelocity(body, physicsClientId=self.client)
            rest.append(bool(np.linalg.norm(v) < linear and np.linalg.norm(w) < angular))
        return rest

    def move_to(self, pose: np.ndarray) -> ActionResult:
        self._require()
        started = self._steps
        target = self.to_world(np.asarray(pose, dtype=np.float64))
        chain, error = self._plan([target])
        if chain is None:
            return ActionResult(False, f"the pose is out of the arm's reach (IK residual {100 * error:.1f} cm)",
                                details={"ik_error_m": error})
        final = self._drive(chain[0], self._finger_target())
        reached = float(np.linalg.norm(self.tcp_pose_world()[:3, 3] - target[:3, 3]))
        return ActionResult(reached < 2 * self.ik_tolerance, "" if reached < 2 * self.ik_tolerance else
                            f"the arm stopped {100 * reached:.1f} cm from the pose (blocked)",
                            simulated_s=(self._steps - started) * self.time_step,
                            details={"ik_error_m": error, "tracking_error_m": reached, "joint_error": final})

    def grasp(self, pose: np.ndarray) -> ActionResult:
        self._require()
        if self._held is not None:
            return ActionResult(False, f"the gripper already holds {self.scene.objects[self._held].name}; "
                                "place it first", object_index=self._held)
        started = self._steps
        grasp_world = self.to_world(np.asarray(pose, dtype=np.float64))
        approach = grasp_world[:3, 2]
        safe_z = grasp_world[2, 3] + self.pre_grasp_distance + 0.1

        def waypoints(target: np.ndarray) -> list[np.ndarray]:
            pre = target.copy()
            pre[:3, 3] -= approach * self.pre_grasp_distance
            above = pre.copy()
            above[2, 3] = max(pre[2, 3], safe_z)
            return [above, pre] + self._linear(pre, target, 0.02)

        chain, error, chosen = self._plan_either_wrist(grasp_world, waypoints, self._aimed(grasp_world[:3, 3]),
                                                       transit=1)
        if chain is None:
            return ActionResult(False, f"the grasp pose is out of the arm's reach (IK residual {100 * error:.1f} "
                                "cm); choose a grasp closer to the robot or approaching more from above",
                                details={"ik_error_m": error})
        heights_before = self.object_positions_world()[:, 2].copy()
        open_half = GRIPPER_MAX_WIDTH / 2.0
        self._open(30)
        self._drive(self._aimed(grasp_world[:3, 3]), open_half, settle_steps=0)  # face the target first
        for joints in chain:  # above, pre-grasp, then the straight approach
            self._drive(joints, open_half, settle_steps=30)
        reached = float(np.linalg.norm(self.tcp_pose_world()[:3, 3] - grasp_world[:3, 3]))
        self._command(chain[-1], 0.0)  # close
        self._step(int(0.6 / self.time_step))
        finger = pybullet.getJointState(self.robot, FINGER_JOINTS[0], physicsClientId=self.client)[0]
        lifted = chosen.copy()
        lifted[2, 3] += self.lift_height
        lift_chain, _ = self._plan(self._linear(chosen, lifted, 0.03), prefix=True)
        if len(lift_chain) < 2:  # straight up is out of reach: back out along the approach instead
            lift_chain = chain[-2::-1][:5]
        for joints in lift_chain:
            self._drive(joints, 0.0, settle_steps=10)
        self._step(int(self.hold_s / self.time_step))
        rises = self.object_positions_world()[:, 2] - heights_before
        candidates = [i for i in np.argsort(-rises) if rises[i] >= self.success_lift and all(self._contacts(int(i)))
                      and not self.scene.objects[int(i)].fixed]
        details = {"ik_error_m": error, "approach_error_m": reached, "finger_opening_m": 2 * finger,
                   "max_rise_m": float(rises.max(initial=0.0))}
        elapsed = (self._steps - started) * self.time_step
        if candidates:
            self._held = int(candidates[0])
            details["lift_m"] = float(rises[self._held])
            return ActionResult(True, "", object_index=self._held, simulated_s=elapsed, details=details)
        self._open(60)
        self.home()  # out of the camera's view, so that the next look sees the scene, not the arm
        elapsed = (self._steps - started) * self.time_step
        reason = ("the gripper closed on nothing" if 2 * finger < 0.003 else
                  "the object slipped out of the gripper while lifting")
        if reached > 0.02:
            reason = f"the gripper was blocked {100 * reached:.1f} cm before the grasp pose; " + reason
        return ActionResult(False, reason, simulated_s=elapsed, details=details)

    def place(self, position: np.ndarray) -> ActionResult:
        self._require()
        if self._held is None:
            return ActionResult(False, "the gripper holds nothing; execute a grasp first")
        started = self._steps
        index = self._held
        target = self.point_to_world(position)
        tcp = self.tcp_pose_world()
        centre = self.object_pose_world(index)[:3, 3]
        offset = tcp[:3, 3] - centre  # keep the object's centre over the target
        drop = tcp[2, 3] - self._object_bottom(index)  # TCP height above the object's bottom
        release = tcp.copy()
        release[:3, 3] = [target[0] + offset[0], target[1] + offset[1], target[2] + drop + self.place_clearance]
        above = release.copy()
        above[2, 3] = max(release[2, 3] + 0.12, tcp[2, 3])
        carry = tcp.copy()
        carry[2, 3] = above[2, 3]
        chain, error = self._plan([carry, above] + self._linear(above, release, 0.02), transit=2)
        if chain is None:
            return ActionResult(False, f"the place location is out of the arm's reach (IK residual "
                                f"{100 * error:.1f} cm); choose a point closer to the robot",
                                object_index=index, details={"ik_error_m": error})
        finger = pybullet.getJointState(self.robot, FINGER_JOINTS[0], physicsClientId=self.client)[0]
        for joints in chain:
            self._drive(joints, 0.0, settle_steps=10)
        self._open(int(0.4 / self.time_step))
        self._held = None
        retreat = self.tcp_pose_world()
        retreat[2, 3] += 0.12
        back, _ = self._plan([retreat])
        if back is not None:
            self._drive(back[0], GRIPPER_MAX_WIDTH / 2.0, settle_steps=10)
        self._drive(self._home_joints(), GRIPPER_MAX_WIDTH / 2.0, settle_steps=20)
        # Let the object come to rest before judging where it landed.
        body = self.bodies["objects"][index]
        for _ in range(20):
            self._step(12)
            linear, angular = pybullet.getBaseVelocity(body, physicsClientId=self.client)
            if np.linalg.norm(linear) < 0.005 and np.linalg.norm(angular) < 0.05:
                break
        linear, angular = pybullet.getBaseVelocity(body, physicsClientId=self.client)
        at_rest = bool(np.linalg.norm(linear) < 0.01 and np.linalg.norm(angular) < 0.1)
        landed = self.object_pose_world(index)[:3, 3]
        distance = float(np.linalg.norm(landed[:2] - target[:2]))
        details = {"ik_error_m": error, "distance_m": distance, "at_rest": at_rest,
                   "bottom_above_target_m": self._object_bottom(index) - float(target[2]),
                   "finger_opening_m": 2 * finger}
        elapsed = (self._steps - started) * self.time_step
        success = at_rest and distance <= self.place_tolerance
        reason = "" if success else (
            f"the object came to rest {100 * distance:.1f} cm from the target" if at_rest
            else "the object did not come to rest (it may have toppled or rolled)")
        return ActionResult(success, reason, object_index=index, simulated_s=elapsed, details=details)

    def home(self) -> ActionResult:
        self._require()
        started = self._steps
        self._open(30)
        self._held = None
        up = self.tcp_pose_world()
        up[2, 3] += 0.1
        chain, _ = self._plan([up])
        if chain is not None:
            self._drive(chain[0], GRIPPER_MAX_WIDTH / 2.0, settle_steps=10)
        self._drive(self._home_joints(), GRIPPER_MAX_WIDTH / 2.0)
        return ActionResult(True, simulated_s=(self._steps - started) * self.time_step)

    def surface_point(self, x: float, y: float) -> np.ndarray | None:
        """Cast the camera ray through (x, y) into the world, passing through the robot and held object."""
        self._require()
        camera = self.scene.camera
        k = camera.intrinsics
        direction = np.array([(x * camera.width - k[0, 2]) / k[0, 0], (y * camera.height - k[1, 2]) / k[1, 1], 1.0])
        held = self.bodies["objects"][self._held] if self._held is not None else None
        if held is not None:  # the held object joins the arm's group while the ray is cast
            pybullet.setCollisionFilterGroupMask(held, -1, ROBOT_GROUP, -1, physicsClientId=self.client)
        start, end = self.point_to_world(direction * camera.near), self.point_to_world(direction * camera.far)
        hit = pybullet.rayTestBatch([start.tolist()], [end.tolist()], collisionFilterMask=~ROBOT_GROUP,
                                    physicsClientId=self.client)[0]
        if held is not None:
            pybullet.setCollisionFilterGroupMask(held, -1, 1, -1, physicsClientId=self.client)
        if hit[0] < 0:
            return None
        return (self.scene.camera.world_to_camera @ np.append(hit[3], 1.0))[:3]


DRIVERS = {"pybullet": PybulletFrankaDriver}
