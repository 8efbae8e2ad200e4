"""A rigid pose (position + rotation matrix) and the rotation conventions of the cell.

Euler angles are roll, pitch, yaw about the fixed base axes x, y, z (R = Rz(yaw) Ry(pitch)
Rx(roll)), REP-103, as CALVIN's tcp orientation; small rotations compose as rotation vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pose:
    pos: np.ndarray  # (3,) m
    rot: np.ndarray  # (3, 3)

    def euler(self) -> np.ndarray:
        return rot_to_euler(self.rot)

    def as_vector(self) -> np.ndarray:
        """[x, y, z, roll, pitch, yaw]."""
        return np.concatenate([self.pos, self.euler()])


def rotvec_to_rot(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrix of rotation vector `w` (rad)."""
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * (kx @ kx)


def rot_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Inverse of rotvec_to_rot (angle in [0, pi])."""
    r = np.asarray(r, dtype=float)
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos))
    if theta < 1e-9:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        # Near pi: axis from the diagonal.
        axis = np.sqrt(np.maximum((np.diag(r) + 1.0) / 2.0, 0.0))
        i = int(np.argmax(axis))
        axis = r[:, i] + np.eye(3)[:, i]
        return theta * axis / np.linalg.norm(axis)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return theta * w / (2.0 * np.sin(theta))


def euler_to_rot(rpy: np.ndarray) -> np.ndarray:
    roll, pitch, yaw = np.asarray(rpy, dtype=float)
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rot_to_euler(r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    pitch = float(np.arcsin(np.clip(-r[2, 0], -1.0, 1.0)))
    if abs(r[2, 0]) < 1.0 - 1e-9:
        roll = float(np.arctan2(r[2, 1], r[2, 2]))
        yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = float(np.arctan2(-r[0, 1], r[1, 1]))
    return np.array([roll, pitch, yaw])


def wrap_angle(a: float) -> float:
    """An angle (rad) in [-pi, pi)."""
    return float((a + np.pi) % (2 * np.pi) - np.pi)
