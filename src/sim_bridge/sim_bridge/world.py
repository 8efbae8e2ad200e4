"""The physical cell: pybullet (DIRECT unless `gui`), a table whose top is the plane z = 0 of
the robot's base frame, one robot from `vlas_description`, joint position control and two
TinyRenderer cameras. World frame = robot base frame (REP-103: x forward, y left, z up).

    world = World("ur5")
    world.set_joint_targets(q_arm, gripper=0.04)
    world.step(24)                      # 0.1 s at 240 Hz
    world.tcp_pose(), world.joint_positions(), world.render("static")

Rendering is on demand only, so stepping the physics stays cheap.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import pybullet as p
from vlas_description.kinematics import Kinematics
from vlas_description.pose import Pose
from vlas_description.robots import load_robot

CAMERAS = ("static", "gripper")
TABLE_HALF_EXTENTS = (0.55, 0.65, 0.02)  # m; top at z = 0
TABLE_CENTER_XY = (0.40, 0.0)
FINGER_FRICTION = 2.0
FINGER_SPINNING_FRICTION = 1.0  # combined by product: keeps a held cup from pivoting
# Links the URDFs leave without inertia get 1 kg from pybullet; they are frames, not masses.
FRAME_LINK_MASS = 1e-3
ARM_POSITION_GAIN = 0.3
ARM_VELOCITY_GAIN = 1.0
GRIPPER_FORCE_N = 25.0
FINGER_GEAR_FORCE_N = 50.0


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera: vertical field of view and clipping planes (m)."""

    fov_deg: float
    near: float
    far: float

    def intrinsics(self, width: int, height: int) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels, as sensor_msgs/CameraInfo wants them."""
        fy = 0.5 * height / np.tan(np.radians(self.fov_deg) / 2.0)
        return fy, fy, (width - 1) / 2.0, (height - 1) / 2.0


# The static view looks at the table from in front of the robot, like CALVIN's static camera.
STATIC_EYE = (1.05, 0.0, 0.62)
STATIC_TARGET = (0.42, 0.0, 0.0)
CAMERA_SPECS = {
    "static": CameraSpec(fov_deg=55.0, near=0.05, far=3.0),
    "gripper": CameraSpec(fov_deg=75.0, near=0.01, far=2.0),
}


def static_view_uv(points: np.ndarray, aspect: float = 1.0) -> np.ndarray:
    """(N, 3) points (m, base frame) -> (N, 2) where the static camera sees them: (u, v) in
    [0, 1] of the image's width and height, v from the top row (the images' row order)."""
    spec = CAMERA_SPECS["static"]
    view = np.asarray(p.computeViewMatrix(STATIC_EYE, STATIC_TARGET, (0, 0, 1))).reshape(4, 4).T
    proj = p.computeProjectionMatrixFOV(spec.fov_deg, aspect, spec.near, spec.far)
    proj = np.asarray(proj).reshape(4, 4).T  # pybullet's matrices are column-major
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    clip = np.concatenate([pts, np.ones((len(pts), 1))], 1) @ (proj @ view).T
    ndc = clip[:, :2] / clip[:, 3:]
    return np.stack([(ndc[:, 0] + 1) / 2, (1 - ndc[:, 1]) / 2], 1)


class World:
    def __init__(
        self,
        robot: str = "ur5",
        gui: bool = False,
        physics_hz: float = 240.0,
        camera_size: tuple[int, int] = (128, 128),
    ):
        if physics_hz <= 0:
            raise ValueError(f"physics_hz must be > 0, got {physics_hz}")
        self.robot = load_robot(robot)
        self.kin = Kinematics(self.robot)
        self.physics_hz = float(physics_hz)
        self.camera_size = (int(camera_size[0]), int(camera_size[1]))  # (width, height)
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        self._renderer = p.ER_BULLET_HARDWARE_OPENGL if gui else p.ER_TINY_RENDERER
        self._steps = 0
        self._urdf = light_visual_urdf(self.robot.urdf_path)  # once: it writes a file
        self._static_view = p.computeViewMatrix(STATIC_EYE, STATIC_TARGET, (0, 0, 1))
        self.rebuild()

    # --- construction -------------------------------------------------------------------
    def rebuild(self) -> None:
        """A fresh physics world: the table and the robot (at home) loaded anew, nothing
        else. Bullet keeps state across bodies removed and added (contact caches, body
        order), so the same scene run after others drifted from the same scene run first
        (2e-5 m after two episodes, enough to flip an outcome); from here it does not."""
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1.0 / self.physics_hz, physicsClientId=c)
        self._build_table()
        self._load_robot()
        self.reset_robot()

    def _build_table(self) -> None:
        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=TABLE_HALF_EXTENTS, physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=TABLE_HALF_EXTENTS,
            rgbaColor=(0.62, 0.50, 0.38, 1.0),
            physicsClientId=c,
        )
        pos = (*TABLE_CENTER_XY, -TABLE_HALF_EXTENTS[2])
        self.table_id = p.createMultiBody(0, col, vis, pos, physicsClientId=c)
        p.changeDynamics(self.table_id, -1, lateralFriction=0.6, physicsClientId=c)

    def _load_robot(self) -> None:
        c = self.client
        with _quiet_stdout():  # pybullet prints a warning per frame link without inertia
            self.robot_id = p.loadURDF(
                str(self._urdf),
                useFixedBase=True,
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=c,
            )
        joints, links = {}, {}
        for j in range(p.getNumJoints(self.robot_id, physicsClientId=c)):
            info = p.getJointInfo(self.robot_id, j, physicsClientId=c)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
            dyn = p.getDynamicsInfo(self.robot_id, j, physicsClientId=c)
            if dyn[0] == 1.0 and tuple(dyn[2]) == (1.0, 1.0, 1.0):  # pybullet's placeholder
                p.changeDynamics(
                    self.robot_id,
                    j,
                    mass=FRAME_LINK_MASS,
                    localInertiaDiagonal=(1e-6, 1e-6, 1e-6),
                    physicsClientId=c,
                )
        self._links = links
        self._arm_idx = [joints[n] for n in self.robot.arm_joints]
        self._finger_idx = [joints[n] for n in self.robot.gripper_urdf_joints]
        self._arm_force = [
            p.getJointInfo(self.robot_id, j, physicsClientId=c)[10] for j in self._arm_idx
        ]
        for j in self._finger_idx:
            p.changeDynamics(
                self.robot_id,
                j,
                lateralFriction=FINGER_FRICTION,
                spinningFriction=FINGER_SPINNING_FRICTION,
                frictionAnchor=True,
                physicsClientId=c,
            )
        self.link_index = links
        self._couple_fingers()

    def _couple_fingers(self) -> None:
        """Gear the two jaws together (the real grippers are one mechanism). With two
        independent fingers both saturate at their force limit on a grasped object, which
        then floats along the jaw axis and slides out of place whenever the arm accelerates."""
        if len(self._finger_idx) != 2:
            return
        c = self.client
        left, right = self._finger_idx
        gear = p.createConstraint(
            self.robot_id,
            left,
            self.robot_id,
            right,
            jointType=p.JOINT_GEAR,
            jointAxis=(1, 0, 0),
            parentFramePosition=(0, 0, 0),
            childFramePosition=(0, 0, 0),
            physicsClientId=c,
        )
        p.changeConstraint(
            gear, gearRatio=-1, erp=0.1, maxForce=FINGER_GEAR_FORCE_N, physicsClientId=c
        )

    # --- robot state and control --------------------------------------------------------
    def reset_robot(self, q_arm: np.ndarray | None = None, gripper: float | None = None) -> None:
        """Teleport the joints (no dynamics) and hold them there."""
        q = self.robot.home if q_arm is None else np.asarray(q_arm, dtype=float)
        g = self.robot.gripper_open if gripper is None else float(gripper)
        for j, v in zip(self._arm_idx, q, strict=True):
            p.resetJointState(self.robot_id, j, float(v), 0.0, physicsClientId=self.client)
        for j in self._finger_idx:
            p.resetJointState(self.robot_id, j, g, 0.0, physicsClientId=self.client)
        self.set_joint_targets(q, g)

    def set_joint_targets(self, q_arm: np.ndarray, gripper: float) -> None:
        """Position control toward arm joint targets and a per-finger opening (m)."""
        q = np.asarray(q_arm, dtype=float)
        n = len(self._arm_idx)
        p.setJointMotorControlArray(
            self.robot_id,
            self._arm_idx,
            p.POSITION_CONTROL,
            targetPositions=q.tolist(),
            targetVelocities=[0.0] * n,
            forces=self._arm_force,
            positionGains=[ARM_POSITION_GAIN] * n,
            velocityGains=[ARM_VELOCITY_GAIN] * n,
            physicsClientId=self.client,
        )
        g = float(np.clip(gripper, self.robot.gripper_closed, self.robot.gripper_open))
        self.gripper_target = g
        p.setJointMotorControlArray(
            self.robot_id,
            self._finger_idx,
            p.POSITION_CONTROL,
            targetPositions=[g] * len(self._finger_idx),
            forces=[GRIPPER_FORCE_N] * len(self._finger_idx),
            positionGains=[0.2] * len(self._finger_idx),
            physicsClientId=self.client,
        )
        self.arm_target = q.copy()

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
        self._steps += n

    @contextmanager
    def lookahead(self):
        """What is stepped inside is undone on exit: every body's state, the motor targets
        and the clock (pybullet saveState / restoreState)."""
        c = self.client
        state = p.saveState(physicsClientId=c)
        arm, grip, steps = self.arm_target.copy(), self.gripper_target, self._steps
        try:
            yield
        finally:
            p.restoreState(state, physicsClientId=c)
            p.removeState(state, physicsClientId=c)
            self.set_joint_targets(arm, grip)
            self._steps = steps

    @property
    def time(self) -> float:
        """Simulated seconds since the world was created."""
        return self._steps / self.physics_hz

    def joint_positions(self) -> np.ndarray:
        """Arm joints then the logical gripper joint (mean finger opening, m)."""
        states = p.getJointStates(
            self.robot_id, self._arm_idx + self._finger_idx, physicsClientId=self.client
        )
        q = [s[0] for s in states]
        n = len(self._arm_idx)
        return np.array([*q[:n], float(np.mean(q[n:]))])

    def joint_velocities(self) -> np.ndarray:
        states = p.getJointStates(
            self.robot_id, self._arm_idx + self._finger_idx, physicsClientId=self.client
        )
        v = [s[1] for s in states]
        n = len(self._arm_idx)
        return np.array([*v[:n], float(np.mean(v[n:]))])

    def gripper_opening(self) -> float:
        return float(self.joint_positions()[-1])

    def tcp_pose(self) -> Pose:
        """TCP (robot.ee_link) in the base frame from the measured arm joints (shared FK)."""
        return self.kin.fk(self.joint_positions()[: self.robot.n_arm])

    def link_pose(self, link: str) -> Pose:
        """Pose of a robot link as pybullet computes it (world = base frame)."""
        state = p.getLinkState(
            self.robot_id,
            self._links[link],
            computeForwardKinematics=True,
            physicsClientId=self.client,
        )
        return Pose(np.array(state[4]), quat_to_rot(state[5]))

    def touching(self, body_id: int) -> bool:
        """True if any robot link is in contact with `body_id`."""
        return bool(p.getContactPoints(self.robot_id, body_id, physicsClientId=self.client))

    def fingers_touching(self, body_id: int) -> int:
        """How many finger links touch `body_id` (2 = held between the jaws)."""
        return sum(
            bool(p.getContactPoints(self.robot_id, body_id, j, -1, physicsClientId=self.client))
            for j in self._finger_idx
        )

    # --- cameras ------------------------------------------------------------------------
    def render(self, camera: str, size: tuple[int, int] | None = None) -> np.ndarray:
        """(H, W, 3) uint8 RGB of one camera ("static" or "gripper")."""
        return self._capture(camera, size, segmentation=False)[0]

    def render_segmented(
        self, camera: str, size: tuple[int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """RGB as `render`, plus (H, W) int32 the body id seen at each pixel (-1: none)."""
        return self._capture(camera, size, segmentation=True)

    def _capture(self, camera: str, size, segmentation: bool):
        width, height = size or self.camera_size
        spec = CAMERA_SPECS[camera]
        view = self._static_view if camera == "static" else self._gripper_view()
        proj = p.computeProjectionMatrixFOV(spec.fov_deg, width / height, spec.near, spec.far)
        _, _, rgba, _, seg = p.getCameraImage(
            width,
            height,
            view,
            proj,
            renderer=self._renderer,
            flags=0 if segmentation else p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
        bodies = np.asarray(seg, dtype=np.int32).reshape(height, width) if segmentation else None
        return rgb, bodies

    def _gripper_view(self):
        """At robot.camera_link, looking along the tool axis (link z), image up = link x."""
        cam = self.link_pose(self.robot.camera_link)
        eye = cam.pos
        target = eye + 0.1 * cam.rot[:, 2]
        return p.computeViewMatrix(eye.tolist(), target.tolist(), cam.rot[:, 0].tolist())

    def camera_intrinsics(self, camera: str, size: tuple[int, int] | None = None):
        width, height = size or self.camera_size
        return CAMERA_SPECS[camera].intrinsics(width, height)

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)


@contextmanager
def _quiet_stdout():
    """Silence C-level writes to stdout (file descriptor 1) for the duration."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


@cache
def light_visual_urdf(urdf_path: Path) -> Path:
    """The URDF with each detailed visual mesh swapped for its collision mesh, if it has one.

    TinyRenderer's cost grows with triangles: the Panda's visual meshes (about 10 MB of OBJ)
    make a 64x64 frame take ~50 ms, the collision meshes ~2 ms. Kinematics and collision
    geometry are untouched (the shared description stays the one source); only looks change.
    """
    text = urdf_path.read_text()
    if "meshes/visual/" not in text:
        return urdf_path
    root = urdf_path.parent

    def swap(match: re.Match) -> str:
        rel = match.group(1)
        light = root / rel.replace("meshes/visual/", "meshes/collision/")
        return f'filename="{light if light.exists() else root / rel}"'

    text = re.sub(r'filename="package://([^"]+)"', swap, text)
    out = Path(tempfile.mkdtemp(prefix="vlas_urdf_")) / urdf_path.name
    out.write_text(text)
    return out


def quat_to_rot(q) -> np.ndarray:
    """Rotation matrix of a pybullet (x, y, z, w) quaternion."""
    return np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)
