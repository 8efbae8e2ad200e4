"""What the UR5 driver stub does with a command, without ROS: limits, watchdog, emulated arm.

    stub = DriverStub(DriverParams())
    verdict = stub.command(names, positions, velocities, stamp_s, now_s)   # each /joint_cmd
    if verdict.accepted: publish(verdict.forward)                         # UR joint order
    stub.check_watchdog(now_s); stub.emulate(dt)                           # each cycle

A command is accepted only if it names known joints (all six arm joints, the gripper
optional), is finite, lies inside the UR5 position limits, and moves no joint faster than its
velocity limit relative to the previous accepted command over the elapsed time. No accepted
command within `watchdog_s`: the arm holds where it is. In standalone mode the arm is
emulated as a first-order lag on the accepted target (gripper too), velocity-limited.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from vlas_common.params import param
from vlas_description.robots import RobotDescription, load_robot

ROBOT = "ur5"


@dataclass(frozen=True)
class DriverParams:
    """ur5_driver_stub's parameters."""

    standalone: bool = param(True, "emulate the arm and publish /joint_states (no sim needed)")
    watchdog_s: float = param(0.2, "no accepted command for this long: hold where the arm is")
    velocity_tolerance: float = param(
        0.5, "allowed relative excess over the velocity limit (absorbs message timing jitter)"
    )
    control_rate_hz: float = param(125.0, "the UR control loop rate; the shortest command period")
    state_rate_hz: float = param(125.0, "standalone: /joint_states publish and emulation rate")
    tracking_time_constant_s: float = param(0.03, "standalone: first-order lag of the arm")

    def __post_init__(self):
        checks = (
            ("watchdog_s", self.watchdog_s > 0, "> 0"),
            ("velocity_tolerance", self.velocity_tolerance >= 0, ">= 0"),
            ("control_rate_hz", self.control_rate_hz > 0, "> 0"),
            ("state_rate_hz", self.state_rate_hz > 0, "> 0"),
            ("tracking_time_constant_s", self.tracking_time_constant_s > 0, "> 0"),
        )
        for name, ok, want in checks:
            if not ok:
                raise ValueError(f"DriverParams.{name} must be {want}, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str = ""
    forward: list[float] | None = None  # arm joints in UR order, for the forward controller


class DriverStub:
    def __init__(self, params: DriverParams, robot: RobotDescription | None = None):
        self.params = params
        self.robot = robot or load_robot(ROBOT)
        self.names = self.robot.joint_names  # arm joints (UR order) then the gripper
        self.n_arm = self.robot.n_arm
        self.limits = self.robot.limits
        start = np.append(self.robot.home, self.robot.gripper_open)  # emulated arm starts here
        self.measured = start.copy()  # emulated, or the last /joint_states
        self.target = start.copy()
        self._last_accept: tuple[float, float] | None = None  # (stamp_s, now_s)
        self.holding = True  # no fresh command: hold
        self.accepted = 0
        self.rejected = 0

    def command(self, names, positions, velocities, stamp_s: float, now_s: float) -> Verdict:
        """Check one /joint_cmd; on success it becomes the target."""
        reason = self._check(list(names), list(positions), list(velocities), stamp_s, now_s)
        if reason:
            self.rejected += 1
            return Verdict(False, reason)
        self.accepted += 1
        self._last_accept = (stamp_s, now_s)
        self.holding = False
        return Verdict(True, forward=self.target[: self.n_arm].tolist())

    def _check(self, names, positions, velocities, stamp_s, now_s) -> str:
        if len(names) != len(positions):
            return f"{len(names)} names but {len(positions)} positions"
        if velocities and len(velocities) != len(names):
            return f"{len(names)} names but {len(velocities)} velocities"
        if len(set(names)) != len(names):
            return "duplicate joint names"
        unknown = [n for n in names if n not in self.names]
        if unknown:
            return f"unknown joints {unknown}"
        missing = [n for n in self.names[: self.n_arm] if n not in names]
        if missing:
            return f"missing arm joints {missing}"
        q = self.target.copy()
        idx = [self.names.index(n) for n in names]
        pos = np.asarray(positions, dtype=float)
        if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(np.asarray(velocities, float))):
            return "non-finite values"
        q[idx] = pos
        lo, hi = self.limits.lower, self.limits.upper
        outside = [self.names[i] for i in range(len(q)) if not lo[i] <= q[i] <= hi[i]]
        if outside:
            return f"positions outside the limits: {outside}"
        v_allowed = self.limits.velocity * (1.0 + self.params.velocity_tolerance)
        if velocities:
            vel = np.zeros(len(q))
            vel[idx] = np.abs(velocities)
            fast = [self.names[i] for i in range(len(q)) if vel[i] > v_allowed[i]]
            if fast:
                return f"velocities over the limits: {fast}"
        # Step against the previous accepted command (or, when holding, the arm itself).
        ref = self.measured if self.holding or self._last_accept is None else self.target
        elapsed = self._elapsed(stamp_s, now_s)
        step = np.abs(q - ref)
        fast = [self.names[i] for i in range(len(q)) if step[i] > v_allowed[i] * elapsed + 1e-9]
        if fast:
            return f"step faster than the velocity limit over {elapsed * 1e3:.1f} ms: {fast}"
        self.target = q
        return ""

    def _elapsed(self, stamp_s: float, now_s: float) -> float:
        """Time since the previous accepted command: sender stamps if both set, else arrival;
        at least one control period (the arm takes one command per cycle), at most the watchdog."""
        period = 1.0 / self.params.control_rate_hz
        if self.holding or self._last_accept is None:
            return period
        prev_stamp, prev_now = self._last_accept
        dt = stamp_s - prev_stamp if stamp_s > 0 and prev_stamp > 0 else now_s - prev_now
        return float(np.clip(dt, period, self.params.watchdog_s))

    def check_watchdog(self, now_s: float) -> bool:
        """True once when the watchdog trips; the arm then holds where it is."""
        if self.holding or self._last_accept is None:
            return False
        if now_s - self._last_accept[1] <= self.params.watchdog_s:
            return False
        self.holding = True
        self.target = self.measured.copy()
        return True

    def set_measured(self, names, positions) -> bool:
        """Not standalone: the arm's /joint_states (by name)."""
        if len(names) != len(positions):
            return False
        got = dict(zip(names, positions, strict=True))
        q = self.measured.copy()
        for i, n in enumerate(self.names):
            if n in got and np.isfinite(got[n]):
                q[i] = got[n]
        self.measured = q
        return True

    def emulate(self, dt: float) -> np.ndarray:
        """Standalone: advance the emulated arm by `dt` toward the target."""
        alpha = 1.0 - np.exp(-dt / self.params.tracking_time_constant_s)
        move = (self.target - self.measured) * alpha
        max_move = self.limits.velocity * dt
        self.measured = self.measured + np.clip(move, -max_move, max_move)
        return self.measured
