"""The 7-D relative end-effector action of the cell, CALVIN-scaled: one definition for the
scripted expert, the data, the model's labels and the detokenizer.

    a = [dx, dy, dz, droll, dpitch, dyaw, gripper] in [-1, 1]
    target.pos += 0.02 m * a[0:3]                (base_link axes)
    target.rot  = R(0.05 rad * a[3:6]) @ target.rot   (small rotation about base axes)
    gripper: a[6] > 0 open, <= 0 close           (CALVIN: -1 close, +1 open)

Deltas accumulate on a target pose that starts from the measured pose; the target is kept
inside the robot's workspace box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlas_description.pose import Pose, rot_to_rotvec, rotvec_to_rot

ACTION_DIM = 7
POS_SCALE_M = 0.02
ROT_SCALE_RAD = 0.05
GRIPPER_OPEN = 1.0
GRIPPER_CLOSE = -1.0
DEFAULT_ACTION_RATE_HZ = 10.0  # policy steps per second (one 7-D action per step)


def check_action(action: np.ndarray) -> np.ndarray:
    """A finite (7,) float array clipped to [-1, 1]; ValueError names what is wrong."""
    a = np.asarray(action, dtype=float)
    if a.shape != (ACTION_DIM,):
        raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action has non-finite values: {a.tolist()}")
    return np.clip(a, -1.0, 1.0)


def gripper_open(action: np.ndarray) -> bool:
    return bool(action[6] > 0.0)


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box (base_link, m) the TCP target is kept in."""

    lower: np.ndarray
    upper: np.ndarray

    def clamp(self, pos: np.ndarray) -> np.ndarray:
        return np.clip(pos, self.lower, self.upper)


def apply_action(target: Pose, action: np.ndarray, workspace: Workspace | None = None) -> Pose:
    """Advance the target pose by one relative action."""
    a = check_action(action)
    pos = target.pos + POS_SCALE_M * a[:3]
    if workspace is not None:
        pos = workspace.clamp(pos)
    rot = rotvec_to_rot(ROT_SCALE_RAD * a[3:6]) @ target.rot
    return Pose(pos, rot)


def action_toward(current: Pose, goal: Pose, gripper: float, gain: float = 1.0) -> np.ndarray:
    """The relative action that moves `current` toward `goal` as far as one step allows.

    Used by the scripted expert: the translation and rotation are scaled down together so
    the step stays within [-1, 1] without changing direction.
    """
    dpos = (goal.pos - current.pos) * gain / POS_SCALE_M
    drot = rot_to_rotvec(goal.rot @ current.rot.T) * gain / ROT_SCALE_RAD
    m = max(1.0, float(np.max(np.abs(dpos))), float(np.max(np.abs(drot))))
    return np.concatenate([dpos / m, drot / m, [GRIPPER_OPEN if gripper > 0 else GRIPPER_CLOSE]])
