"""Jerk-limited joint streaming with ruckig: one online trajectory per arm, retargeted each cycle.

    streamer = JointStreamer(robot.limits, control_rate_hz=125.0)
    streamer.reset(q_measured)            # start at rest where the arm is
    streamer.set_target(q_goal)            # arm joints + gripper; clamped into the limits
    cmd = streamer.step()                  # every control cycle: position, velocity, acceleration
    streamer.brake()                       # velocity control to zero, then hold

As the ruckig examples use it: `update()` then `pass_to_input()` on every cycle, the Result
checked (on an error the streamer brakes, and holds if even that fails). The state carries over
between targets, so a new goal never makes the command jump. Every emitted command is checked
against the limits (position, velocity, acceleration, and the step since the previous command)
and clamped as a last guard; `clamps` counts how often that guard had to act.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError
from vlas_description.robots import JointLimits

# Relative slack for the output check: ruckig's own rounding stays far below it.
LIMIT_RTOL = 1e-6
# Targets stay this far inside the position limits (rad or m), so an overshoot-free plan
# cannot graze them.
POSITION_MARGIN = 1e-4


@dataclass(frozen=True)
class JointCommand:
    """One control cycle's output, arm joints then gripper (SI units)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


class JointStreamer:
    def __init__(self, limits: JointLimits, control_rate_hz: float, limit_scale: float = 1.0):
        if not control_rate_hz > 0:
            raise ValueError(f"control_rate_hz must be > 0, got {control_rate_hz}")
        if not 0.0 < limit_scale <= 1.0:
            raise ValueError(f"limit_scale must be in (0, 1], got {limit_scale}")
        self.dofs = len(limits.velocity)
        self.dt = 1.0 / control_rate_hz
        self.lower = np.asarray(limits.lower, dtype=float)
        self.upper = np.asarray(limits.upper, dtype=float)
        # Kinematic limits the trajectory is planned with (scaled) and checked against.
        self.v_max = np.asarray(limits.velocity, dtype=float) * limit_scale
        self.a_max = np.asarray(limits.acceleration, dtype=float) * limit_scale
        self.j_max = np.asarray(limits.jerk, dtype=float) * limit_scale
        self._otg = Ruckig(self.dofs, self.dt)
        self._inp = InputParameter(self.dofs)
        self._out = OutputParameter(self.dofs)
        self._inp.max_velocity = self.v_max.tolist()
        self._inp.max_acceleration = self.a_max.tolist()
        self._inp.max_jerk = self.j_max.tolist()  # ruckig's default is infinite jerk
        self._last: JointCommand | None = None
        self.errors = 0  # ruckig results other than Working/Finished
        self.clamps = 0  # cycles where the output guard had to change the command
        self.braking = False

    @property
    def initialized(self) -> bool:
        return self._last is not None

    @property
    def last(self) -> JointCommand | None:
        return self._last

    def reset(self, position: np.ndarray) -> None:
        """Start at rest at `position` (the measured joints, clipped into the limits), holding."""
        q = np.clip(self._check(position), self.lower, self.upper)
        zero = [0.0] * self.dofs
        self._inp.current_position = q.tolist()
        self._inp.current_velocity = zero
        self._inp.current_acceleration = zero
        self._last = JointCommand(q, np.zeros(self.dofs), np.zeros(self.dofs))
        self.set_target(q)

    def set_target(self, position: np.ndarray) -> None:
        """Stream toward `position` (arriving at rest); replaces any earlier goal."""
        self._inp.control_interface = ControlInterface.Position
        self._inp.target_position = self._clamp_target(position).tolist()
        self._inp.target_velocity = [0.0] * self.dofs
        self._inp.target_acceleration = [0.0] * self.dofs
        self.braking = False

    def brake(self) -> None:
        """Decelerate every joint to zero velocity within the limits, then hold."""
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.target_velocity = [0.0] * self.dofs
        self._inp.target_acceleration = [0.0] * self.dofs
        self.braking = True

    @property
    def target(self) -> np.ndarray:
        return np.array(self._inp.target_position)

    @property
    def at_rest(self) -> bool:
        return bool(
            self._last is not None
            and np.all(np.abs(self._last.velocity) < 1e-9)
            and np.all(np.abs(self._last.acceleration) < 1e-9)
        )

    def step(self) -> JointCommand:
        """One control cycle; the trajectory advances by exactly 1 / control_rate_hz."""
        if self._last is None:
            raise RuntimeError("JointStreamer.step() before reset(): the start state is unknown")
        result = self._update()
        if result is None and not self.braking:
            self.brake()
            result = self._update()
        if result is None:  # even braking failed: hold the last command, at rest
            prev = self._last
            cmd = JointCommand(prev.position, np.zeros(self.dofs), np.zeros(self.dofs))
            self.reset(prev.position)
            return cmd
        cmd = self._guard(result)
        self._last = cmd
        return cmd

    def _update(self) -> JointCommand | None:
        try:
            res = self._otg.update(self._inp, self._out)
        except RuckigError:
            res = Result.ErrorInvalidInput
        if res not in (Result.Working, Result.Finished):
            self.errors += 1
            return None
        self._out.pass_to_input(self._inp)
        return JointCommand(
            np.array(self._out.new_position),
            np.array(self._out.new_velocity),
            np.array(self._out.new_acceleration),
        )

    def _check(self, position: np.ndarray) -> np.ndarray:
        q = np.asarray(position, dtype=float)
        if q.shape != (self.dofs,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint positions must be {self.dofs} finite values, got {q.tolist()}")
        return q

    def _clamp_target(self, position: np.ndarray) -> np.ndarray:
        q = self._check(position)
        margin = np.minimum(POSITION_MARGIN, (self.upper - self.lower) / 4)
        return np.clip(q, self.lower + margin, self.upper - margin)

    def _guard(self, cmd: JointCommand) -> JointCommand:
        """Last line: the command is finite and inside the position, velocity (also as the step
        from the previous command), acceleration and jerk limits."""
        prev = self._last
        p, v, a = cmd.position, cmd.velocity, cmd.acceleration
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
            self.clamps += 1
            self.reset(prev.position)
            return self._last
        slack = 1.0 + LIMIT_RTOL
        step = self.v_max * self.dt * slack
        lo = np.maximum(self.lower, prev.position - step)
        hi = np.minimum(self.upper, prev.position + step)
        p_ok = np.clip(p, lo, hi)
        v_ok = np.clip(v, -self.v_max * slack, self.v_max * slack)
        da = self.j_max * self.dt * slack  # jerk: the acceleration change in one cycle
        a_lo = np.maximum(-self.a_max * slack, prev.acceleration - da)
        a_hi = np.minimum(self.a_max * slack, prev.acceleration + da)
        a_ok = np.clip(a, a_lo, a_hi)
        if np.array_equal(p_ok, p) and np.array_equal(v_ok, v) and np.array_equal(a_ok, a):
            return cmd
        self.clamps += 1
        # Continue the trajectory from what was actually sent.
        self._inp.current_position = p_ok.tolist()
        self._inp.current_velocity = v_ok.tolist()
        self._inp.current_acceleration = a_ok.tolist()
        return JointCommand(p_ok, v_ok, a_ok)
