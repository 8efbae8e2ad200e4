"""Validation of joint commands (/joint_cmd) before they reach the robot, without rclpy.

A command names some or all of the robot's joints (arm joints and the logical gripper joint);
joints it does not name keep their current targets. Anything wrong rejects the whole command
with a reason, and the robot holds its previous targets.
"""

from __future__ import annotations

import math

import numpy as np
from vlas_description.robots import RobotDescription

LIMIT_TOL = 1e-6


class CommandRejected(ValueError):
    """A joint command the robot must not follow; `reason` is a short snake_case name."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def merge_joint_command(
    robot: RobotDescription,
    names: list[str],
    positions: list[float],
    velocities: list[float],
    current: np.ndarray,
) -> np.ndarray:
    """New full target (arm joints then gripper) from a by-name command, or CommandRejected."""
    if not names:
        raise CommandRejected("empty_command", "no joint names")
    if len(positions) != len(names):
        raise CommandRejected(
            "length_mismatch", f"{len(names)} names but {len(positions)} positions"
        )
    if velocities and len(velocities) != len(names):
        raise CommandRejected(
            "length_mismatch", f"{len(names)} names but {len(velocities)} velocities"
        )
    index = {n: i for i, n in enumerate(robot.joint_names)}
    unknown = [n for n in names if n not in index]
    if unknown:
        raise CommandRejected("unknown_joint", f"{unknown} not in {list(robot.joint_names)}")
    if len(set(names)) != len(names):
        raise CommandRejected("duplicate_joint", f"{names}")
    if not all(math.isfinite(v) for v in (*positions, *velocities)):
        raise CommandRejected("non_finite", f"positions {list(positions)}")
    target = np.array(current, dtype=float)
    lim = robot.limits
    for name, value in zip(names, positions, strict=True):
        i = index[name]
        if not lim.lower[i] - LIMIT_TOL <= value <= lim.upper[i] + LIMIT_TOL:
            raise CommandRejected(
                "out_of_limits", f"{name}={value:.4f} outside [{lim.lower[i]}, {lim.upper[i]}]"
            )
        target[i] = value
    return target
