"""Action tokens to jerk-limited joint commands, without ROS: the core of detokenizer_node.

    detok = Detokenizer(DetokenizerParams(robot="ur5"))
    detok.set_joint_state(names, positions)        # every /joint_states message
    detok.submit_chunk(ids, dims=(5, 7), now=t)    # every /vlas/action_tokens message
    cmd = detok.tick(now=t)                        # every control cycle -> /joint_cmd,
                                                   # stamped detok.command_time (None: skip)
    for event in detok.drain_events(): ...         # -> /vlas/status

A chunk is r steps of 7 token ids; it replaces whatever was left of the previous one (the
streamer's state carries over, so the command does not jump). Steps are consumed at the policy
rate: each decodes to a CALVIN-scaled relative action that advances a target TCP pose (anchored
at the measured pose, kept in the workspace box), solved by IK, and streamed by ruckig at the
control rate. The target pose carries over from chunk to chunk, as the demonstrations and the
in-process evaluation accumulate it: a chunk run to its end finishes its last target at rest,
and the next one (however late) continues from that target, not from a measured pose that may
still lag it. No chunk within `chunk_timeout_s` while steps are left: they are dropped and the
arm decelerates to a stop and holds (the next chunk anchors where it stopped). `reset()` (a new
instruction) drops the queue and decelerates to a stop. Bad chunks, bad joint states and IK
failures are rejected with an event; the arm keeps its last good target. At rest, an arm that
has itself been still for `resync_still_s` this far from the command (blocked, or moved by
hand) re-anchors the stream where it is; one still on its way (joint states late or sparse, a
sim behind the clock) does not. Measured joints that jump faster than the arm can move (the
sim reset it, someone moved it) void the trajectory: the queue is dropped and the command
restarts where the arm now is.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from vlas_common.params import param
from vlas_description.ee_action import DEFAULT_ACTION_RATE_HZ, apply_action, gripper_open
from vlas_description.kinematics import Kinematics
from vlas_description.pose import Pose
from vlas_description.robots import ROBOTS, RobotDescription, load_robot

from vlas_policy import action_tokens
from vlas_policy.smoothing import JointCommand, JointStreamer

# A tick later than this many control periods does not catch up: the trajectory falls behind
# the clock instead of jumping.
MAX_CATCH_UP_CYCLES = 5


@dataclass(frozen=True)
class DetokenizerParams:
    """detokenizer_node's parameters (one frozen schema for the node and the core)."""

    robot: str = param("ur5", "robot description: ur5 or panda")
    control_rate_hz: float = param(125.0, "control loop and /joint_cmd rate (Hz); UR5 runs 125")
    action_rate_hz: float = param(
        DEFAULT_ACTION_RATE_HZ, "policy steps consumed per second (one 7-D action per step)"
    )
    chunk_timeout_s: float = param(
        1.0, "no chunk for this long: drop the queue, decelerate to a stop and hold"
    )
    vocab_size: int = param(
        action_tokens.DEFAULT_VOCAB_SIZE, "policy vocabulary size; action ids are its last 256"
    )
    limit_scale: float = param(
        1.0, "fraction (0, 1] of the description's velocity, acceleration and jerk limits"
    )
    max_chunk_steps: int = param(64, "longest chunk (steps) accepted")
    max_joint_step_rad: float = param(
        0.5, "an IK solution farther than this from its seed (any joint) counts as unreachable"
    )
    resync_threshold_rad: float = param(
        0.05, "at rest, measured joints this far from the command re-anchor the stream"
    )
    resync_still_s: float = param(
        0.2,
        "... only once the joint states have shown the arm still (within a tenth of "
        "resync_threshold_rad) for this long: an arm still on its way does not re-anchor",
    )
    jump_threshold_rad: float = param(
        0.1,
        "a joint that moves this much more between two stamped /joint_states than its velocity "
        "limit allows (a sim reset, an arm moved by hand) voids the trajectory: hold there",
    )
    realtime_priority: int = param(
        0, "SCHED_FIFO priority 1..99 of the control loop thread (needs CAP_SYS_NICE); 0: off"
    )

    def __post_init__(self):
        checks = (
            ("robot", self.robot in ROBOTS, f"one of {ROBOTS}"),
            ("control_rate_hz", self.control_rate_hz > 0, "> 0"),
            (
                "action_rate_hz",
                0 < self.action_rate_hz <= self.control_rate_hz,
                "in (0, control_rate_hz]",
            ),
            ("chunk_timeout_s", self.chunk_timeout_s > 0, "> 0"),
            ("vocab_size", self.vocab_size > action_tokens.N_BINS, f"> {action_tokens.N_BINS}"),
            ("limit_scale", 0 < self.limit_scale <= 1, "in (0, 1]"),
            ("max_chunk_steps", self.max_chunk_steps >= 1, ">= 1"),
            ("max_joint_step_rad", self.max_joint_step_rad > 0, "> 0"),
            ("resync_threshold_rad", self.resync_threshold_rad > 0, "> 0"),
            ("resync_still_s", self.resync_still_s >= 0, ">= 0"),
            ("jump_threshold_rad", self.jump_threshold_rad > 0, "> 0"),
            ("realtime_priority", 0 <= self.realtime_priority <= 99, "in 0..99"),
        )
        for name, ok, want in checks:
            if not ok:
                raise ValueError(
                    f"DetokenizerParams.{name} must be {want}, got {getattr(self, name)!r}"
                )


@dataclass(frozen=True)
class Event:
    """Something /vlas/status should say: name, level and details."""

    name: str
    level: str = "info"
    details: dict = field(default_factory=dict)


class ChunkError(ValueError):
    """A token chunk that cannot be executed; the message is the reason."""


def parse_chunk(data, dims, vocab_size: int, max_steps: int) -> np.ndarray:
    """Token ids (flat, or already [r, 7]) and the layout dims -> decoded actions [r, 7]."""
    ids = np.asarray(data)
    if ids.size == 0:
        raise ChunkError("empty chunk")
    if not np.issubdtype(ids.dtype, np.integer):
        if not np.all(np.isfinite(ids)):
            raise ChunkError("chunk has non-finite values")
        if not np.all(ids == np.round(ids)):
            raise ChunkError("chunk has non-integer token ids")
        ids = ids.astype(np.int64)
    ids = ids.reshape(-1)
    dim = action_tokens.ACTION_DIM
    if dims:
        dims = tuple(int(d) for d in dims)
        if len(dims) != 2 or dims[1] != dim or dims[0] * dim != ids.size:
            raise ChunkError(f"layout must be [r, {dim}] matching {ids.size} ids, got {list(dims)}")
    elif ids.size % dim:
        raise ChunkError(f"{ids.size} ids is not a whole number of {dim}-token steps")
    steps = ids.size // dim
    if steps > max_steps:
        raise ChunkError(f"chunk of {steps} steps exceeds max_chunk_steps={max_steps}")
    bad = ~action_tokens.is_action_token(ids, vocab_size)
    if np.any(bad):
        lo, hi = action_tokens.action_token_range(vocab_size)
        raise ChunkError(
            f"{int(bad.sum())} id(s) outside the action range [{lo}, {hi}], "
            f"first {int(ids[bad][0])} at index {int(np.flatnonzero(bad)[0])}"
        )
    return action_tokens.decode(ids.reshape(steps, dim), vocab_size)


class Detokenizer:
    def __init__(
        self,
        params: DetokenizerParams,
        robot: RobotDescription | None = None,
        kinematics: Kinematics | None = None,
    ):
        self.params = params
        self.robot = robot or load_robot(params.robot)
        self.kin = kinematics or Kinematics(self.robot)
        self.n_arm = self.robot.n_arm
        self.joint_names = self.robot.joint_names
        self.streamer = JointStreamer(self.robot.limits, params.control_rate_hz, params.limit_scale)
        self.step_period = 1.0 / params.action_rate_hz
        self.queue: deque[np.ndarray] = deque(maxlen=params.max_chunk_steps)
        self.measured: np.ndarray | None = None  # arm joints + gripper
        self._measured_stamp: float | None = None  # its /joint_states stamp (s), if any
        self._still_ref: tuple[np.ndarray, float] | None = None  # arm joints, since when (s)
        self._still_s = 0.0  # how long the joint states have shown the arm near them
        self.joint_target: np.ndarray | None = None
        self.target_pose: Pose | None = None  # None: re-anchor at the measured pose
        self.active = False  # a chunk is being executed (timeout applies)
        self._last_chunk_t = -np.inf
        self._next_step_t = -np.inf
        self._last_now = -np.inf
        self.command_time: float | None = None
        self._bad_state = False
        self._events: list[Event] = []
        self._clamps_seen = 0
        self.counts = {"chunks": 0, "rejected_chunks": 0, "steps": 0, "ik_failures": 0}

    # -- inputs ---------------------------------------------------------------------------

    def set_joint_state(self, names, positions, stamp: float | None = None) -> bool:
        """Take the measured joints by name; the gripper is optional. False if rejected.
        `stamp` (the message's, s) lets a jump faster than the velocity limits be told."""
        reason = None
        if len(names) != len(positions):
            reason = f"{len(names)} names but {len(positions)} positions"
        else:
            got = dict(zip(names, positions, strict=True))
            missing = [n for n in self.robot.arm_joints if n not in got]
            if missing:
                reason = f"missing joints {missing}"
            else:
                # No gripper reading: assume it is where it was last sent.
                gripper = got.get(self.robot.gripper_joint, self._gripper_guess())
                q = np.array([got[n] for n in self.robot.arm_joints] + [gripper], dtype=float)
                if not np.all(np.isfinite(q)):
                    reason = "non-finite joint positions"
        if reason is not None:
            if not self._bad_state:  # one event per bad spell, not one per message
                self._emit("bad_joint_state", "warn", reason=reason)
            self._bad_state = True
            return False
        self._bad_state = False
        jumped = self._jumped(q, stamp)
        self.measured, self._measured_stamp = q, stamp
        self._track_stillness(q[: self.n_arm], stamp)
        if jumped is not None:
            self._emit(
                "joint_jump", "warn", jump_rad=round(jumped, 4), dropped_steps=len(self.queue)
            )
            self._stop(brake=False)
            self._start_at_measured()
        return True

    def _jumped(self, q: np.ndarray, stamp: float | None) -> float | None:
        """The largest arm joint move since the last stamped state, if more than the velocity
        limits allow in the time between them (plus `jump_threshold_rad`); else None."""
        last, last_stamp = self.measured, self._measured_stamp
        if last is None or stamp is None or last_stamp is None or not self.streamer.initialized:
            return None
        dt = max(stamp - last_stamp, 0.0)
        move = np.abs(q - last)[: self.n_arm]
        reach = self.robot.limits.velocity[: self.n_arm] * dt + self.params.jump_threshold_rad
        return float(move.max()) if np.any(move > reach) else None

    def _track_stillness(self, q: np.ndarray, stamp: float | None) -> None:
        """How long the states (by their stamps, else the last tick's time) have kept the arm
        within a tenth of `resync_threshold_rad`: a stream that stops or lags shows no rest."""
        t = stamp if stamp is not None else max(self._last_now, 0.0)
        ref = self._still_ref
        if ref is None or np.max(np.abs(q - ref[0])) > self.params.resync_threshold_rad / 10:
            self._still_ref = ref = (q.copy(), t)
        self._still_s = t - ref[1]

    def submit_chunk(self, data, dims=None, now: float = 0.0) -> bool:
        """Queue a chunk of token ids, replacing the rest of the current one."""
        try:
            actions = parse_chunk(data, dims, self.params.vocab_size, self.params.max_chunk_steps)
        except ChunkError as err:
            self.counts["rejected_chunks"] += 1
            self._emit("chunk_rejected", "warn", reason=str(err))
            return False
        if self.measured is None:
            self.counts["rejected_chunks"] += 1
            self._emit("chunk_rejected", "warn", reason="no /joint_states received yet")
            return False
        self.queue.clear()
        self.queue.extend(actions)
        self.counts["chunks"] += 1
        self._last_chunk_t = now
        if not self.active:
            self._next_step_t = now  # from rest: the first step is due now
        self.active = True
        return True

    def reset(self, reason: str = "new instruction") -> None:
        """Drop the queue and stop: the next chunk starts again from the measured pose."""
        had_work = self.active or bool(self.queue)
        self._stop()
        if had_work:
            self._emit("queue_flushed", "info", reason=reason)

    # -- the control cycle ----------------------------------------------------------------

    def tick(self, now: float) -> JointCommand | None:
        """One control cycle: maybe consume a step, then the ruckig updates due by `now`.

        The trajectory is kept on the clock: each update advances it by one control period,
        and a late tick (a loaded machine, a sim clock coarser than the loop) runs the updates
        it missed, up to MAX_CATCH_UP_CYCLES; `command_time` is the time the returned command
        is for (the /joint_cmd stamp). None: no joint state yet, or nothing due yet.
        """
        if self.measured is None:
            return None
        if now < self._last_now:  # the clock jumped back (a sim reset): old schedules are void
            self.reset("clock jumped back")
            self.command_time = None
        self._last_now = now
        dt = self.streamer.dt
        if self.command_time is None or now - self.command_time > MAX_CATCH_UP_CYCLES * dt:
            self.command_time = now - dt  # (re)start: one update due now; a stall falls behind
        updates = 0
        while self.command_time + dt <= now + dt / 2 and updates < MAX_CATCH_UP_CYCLES:
            self.command_time += dt
            updates += 1
        if not updates:
            return None
        if not self.streamer.initialized:
            self._start_at_measured()
        elif (
            not self.active
            and self.streamer.at_rest
            and self._still_s >= self.params.resync_still_s
        ):
            drift = np.max(np.abs(self.measured - self.streamer.last.position)[: self.n_arm])
            if drift > self.params.resync_threshold_rad:
                self._emit("resynced", "info", drift_rad=float(drift))
                self._start_at_measured()
        if self.active and now - self._last_chunk_t > self.params.chunk_timeout_s:
            # Warn only when steps were cut off; an executed chunk going quiet is the normal end.
            dropped = len(self.queue)
            level = "warn" if dropped else "info"
            timeout = self.params.chunk_timeout_s
            self._emit("chunk_timeout", level, timeout_s=timeout, dropped_steps=dropped)
            if dropped:
                self._stop()
            else:  # run to its end: it arrives at its last target, where the next one goes on
                self.active = False
        if self.queue and now >= self._next_step_t:
            self._apply(self.queue.popleft())
            # Keep the step schedule, unless the loop fell more than a step behind.
            self._next_step_t = max(self._next_step_t + self.step_period, now)
        for _ in range(updates):
            cmd = self.streamer.step()
        if self.streamer.clamps != self._clamps_seen:
            self._clamps_seen = self.streamer.clamps
            self._emit("command_clamped", "warn", total=self.streamer.clamps)
        return cmd

    def drain_events(self) -> list[Event]:
        events, self._events = self._events, []
        return events

    # -- internals ------------------------------------------------------------------------

    def _start_at_measured(self) -> None:
        self.streamer.reset(self.measured)
        self.joint_target = self.streamer.last.position.copy()
        self.target_pose = None

    def _stop(self, brake: bool = True) -> None:
        """Drop the queue; the next chunk re-anchors at the measured pose. Without `brake` the
        arm still arrives at its last target (where it comes to rest anyway)."""
        self.queue.clear()
        self.active = False
        self.target_pose = None
        self.joint_target = None
        if brake and self.streamer.initialized:
            self.streamer.brake()

    def _gripper_guess(self) -> float:
        if self.streamer.initialized:
            return float(self.streamer.last.position[-1])
        return self.robot.gripper_open

    def _apply(self, action: np.ndarray) -> None:
        """Advance the target pose by one relative action and retarget the streamer."""
        self.counts["steps"] += 1
        if self.target_pose is None or self.joint_target is None:
            # Anchor at the measured pose; the streamer continues from where it is.
            seed = self.measured[: self.n_arm].copy()
            self.target_pose = self.kin.fk(seed)
            self.joint_target = np.append(seed, self.measured[-1])
        seed = self.joint_target[: self.n_arm]
        goal = apply_action(self.target_pose, action, self.robot.workspace)
        res = self.kin.ik(goal, seed)
        jump = float(np.max(np.abs(res.q - seed)))
        if res.success and jump <= self.params.max_joint_step_rad:
            self.target_pose = goal
            self.joint_target[: self.n_arm] = res.q
        else:
            self.counts["ik_failures"] += 1
            self._emit(
                "ik_failed",
                "warn",
                reason="no IK solution" if not res.success else "solution jumps",
                pos_err_m=res.pos_err,
                rot_err_rad=res.rot_err,
                joint_jump_rad=jump,
                goal_xyz=goal.pos,
            )
        g = self.robot.gripper_open if gripper_open(action) else self.robot.gripper_closed
        self.joint_target[-1] = g
        self.streamer.set_target(self.joint_target)

    def _emit(self, name: str, level: str, **details) -> None:
        self._events.append(Event(name, level, details))
