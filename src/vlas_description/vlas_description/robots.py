"""Robot descriptions: the one place that says where each URDF is and what its limits are.

    robot = load_robot("ur5")
    robot.urdf_path, robot.arm_joints, robot.limits.velocity, robot.home

The sim, the detokenizer (IK, ruckig) and the UR5 driver stub all read these.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from vlas_description.ee_action import Workspace

ROBOTS = ("ur5", "panda")


JAWS_OPEN = 0.8  # share of the full opening above which the jaws count as open
JAWS_EMPTY = 0.25  # share of the full opening at or below which closed jaws hold nothing


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, arm joints then the logical gripper joint (SI units)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def within(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))


@dataclass(frozen=True)
class RobotDescription:
    name: str
    urdf_path: Path
    base_link: str
    ee_link: str
    camera_link: str
    control_rate_hz: float
    arm_joints: tuple[str, ...]
    gripper_joint: str  # the logical gripper joint on /joint_cmd and /joint_states
    gripper_urdf_joints: tuple[str, ...]  # the URDF finger joints it drives
    limits: JointLimits  # arm joints then gripper
    home: np.ndarray  # arm joints
    workspace: Workspace  # box the TCP target is kept in

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names on /joint_cmd and /joint_states: arm joints then the gripper."""
        return (*self.arm_joints, self.gripper_joint)

    @property
    def n_arm(self) -> int:
        return len(self.arm_joints)

    @property
    def gripper_open(self) -> float:
        return float(self.limits.upper[-1])

    @property
    def gripper_closed(self) -> float:
        return float(self.limits.lower[-1])

    @property
    def jaws_open_above(self) -> float:
        """The gripper opening (m) above which the jaws count as open (JAWS_OPEN of full)."""
        return self.gripper_closed + JAWS_OPEN * (self.gripper_open - self.gripper_closed)

    @property
    def jaws_empty_below(self) -> float:
        """The gripper opening (m) at or below which closed jaws hold nothing (JAWS_EMPTY of
        full): the cell's objects stop them at about half (a push closes them on nothing)."""
        return self.gripper_closed + JAWS_EMPTY * (self.gripper_open - self.gripper_closed)


def data_path(name: str) -> Path:
    return Path(str(resources.files("vlas_description") / "data" / name))


def _resolve_urdf(spec: str) -> Path:
    if spec.startswith("pybullet_data:"):
        import pybullet_data

        return Path(pybullet_data.getDataPath()) / spec.split(":", 1)[1]
    return data_path(spec)


@cache
def load_robot(name: str) -> RobotDescription:
    if name not in ROBOTS:
        raise ValueError(f"robot must be one of {ROBOTS}, got {name!r}")
    cfg = yaml.safe_load(data_path(f"{name}.yaml").read_text())
    joints = cfg["arm_joints"] + [cfg["gripper"]]
    limits = JointLimits(
        **{
            key: np.array([float(j[key]) for j in joints])
            for key in ("lower", "upper", "velocity", "acceleration", "jerk")
        }
    )
    home = np.array(cfg["home"], dtype=float)
    if home.shape != (len(cfg["arm_joints"]),) or not limits.within(
        np.append(home, limits.lower[-1])
    ):
        raise ValueError(f"{name}.yaml: home {cfg['home']} is not a valid arm configuration")
    return RobotDescription(
        name=name,
        urdf_path=_resolve_urdf(cfg["urdf"]),
        base_link=cfg["base_link"],
        ee_link=cfg["ee_link"],
        camera_link=cfg["camera_link"],
        control_rate_hz=float(cfg["control_rate_hz"]),
        arm_joints=tuple(j["name"] for j in cfg["arm_joints"]),
        gripper_joint=cfg["gripper"]["name"],
        gripper_urdf_joints=tuple(cfg["gripper"]["urdf_joints"]),
        limits=limits,
        home=home,
        workspace=Workspace(
            np.array(cfg["workspace"]["lower"], dtype=float),
            np.array(cfg["workspace"]["upper"], dtype=float),
        ),
    )
