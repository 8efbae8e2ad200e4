"""Forward and inverse kinematics of the arm on its URDF (pinocchio), gripper joints locked.

    kin = Kinematics(load_robot("ur5"))
    pose = kin.fk(q)                          # Pose of the TCP in base_link
    res = kin.ik(goal_pose, q_seed)            # damped least squares, joint limits respected
    if res.success: q = res.q

The sim's scripted expert, data generation and the detokenizer share this one solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from vlas_description.pose import Pose
from vlas_description.robots import RobotDescription


@dataclass(frozen=True)
class IkResult:
    q: np.ndarray  # arm joints, within limits
    success: bool  # converged within tolerance
    pos_err: float  # m
    rot_err: float  # rad
    iterations: int


class Kinematics:
    def __init__(self, robot: RobotDescription):
        self.robot = robot
        full = pin.buildModelFromUrdf(str(robot.urdf_path))
        keep = set(robot.arm_joints)
        lock = [full.getJointId(n) for n in full.names[1:] if n not in keep]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        names = list(self.model.names[1:])
        if names != list(robot.arm_joints):
            raise ValueError(f"{robot.name}: URDF arm joints {names} != {robot.arm_joints}")
        self.frame_id = self.model.getFrameId(robot.ee_link)
        self.base_id = self.model.getFrameId(robot.base_link)
        self.lower = robot.limits.lower[: robot.n_arm]
        self.upper = robot.limits.upper[: robot.n_arm]

    def _base_T_world(self) -> pin.SE3:
        return self.data.oMf[self.base_id].inverse()

    def fk(self, q: np.ndarray) -> Pose:
        """TCP pose in the robot's base_link frame."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        m = self._base_T_world() * self.data.oMf[self.frame_id]
        return Pose(m.translation.copy(), m.rotation.copy())

    def ik(
        self,
        goal: Pose,
        q_seed: np.ndarray,
        max_iterations: int = 60,
        pos_tol: float = 5e-4,
        rot_tol: float = 5e-3,
        damping: float = 1e-2,
        max_step: float = 0.2,
    ) -> IkResult:
        """Damped least squares from `q_seed`; each step clipped to `max_step` rad and the limits."""
        q = np.clip(np.asarray(q_seed, dtype=float), self.lower, self.upper)
        pin.framesForwardKinematics(self.model, self.data, q)
        world_T_base = self.data.oMf[self.base_id]
        goal_w = world_T_base * pin.SE3(np.asarray(goal.rot), np.asarray(goal.pos))
        pos_err = rot_err = np.inf
        for it in range(1, max_iterations + 1):
            pin.framesForwardKinematics(self.model, self.data, q)
            current = self.data.oMf[self.frame_id]
            # Error in the world-aligned frame at the TCP: [linear; angular].
            err_pos = goal_w.translation - current.translation
            err_rot = current.rotation @ pin.log3(current.rotation.T @ goal_w.rotation)
            pos_err, rot_err = float(np.linalg.norm(err_pos)), float(np.linalg.norm(err_rot))
            if pos_err < pos_tol and rot_err < rot_tol:
                return IkResult(q, True, pos_err, rot_err, it)
            jac = pin.computeFrameJacobian(
                self.model, self.data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED
            )
            err = np.concatenate([err_pos, err_rot])
            jjt = jac @ jac.T + (damping**2) * np.eye(6)
            dq = jac.T @ np.linalg.solve(jjt, err)
            scale = max(1.0, float(np.max(np.abs(dq))) / max_step)
            q = np.clip(q + dq / scale, self.lower, self.upper)
        return IkResult(
            q, pos_err < pos_tol and rot_err < rot_tol, pos_err, rot_err, max_iterations
        )
