"""The scripted expert: one 7-D relative action per step (vlas_description.ee_action) from
ground truth, closed loop: every waypoint comes from the object poses and the measured TCP
pose now, and the step toward it from the commanded target pose the actions accumulate on
(stepping from the measured pose would wind the target up whenever the arm lags, and a
lagging arm then overshoots and oscillates).

Each stage is a list of waypoint phases (approach above, descend, close, lift, move, lower,
open, retreat, ...); a phase ends when the TCP is within tolerance of its waypoint (or after
a fixed number of steps for close/open, or a timeout). If the object slips out of the jaws
while carried, the expert goes back to the approach and grasps again.

    expert = ScriptedExpert(cell)          # cell.task set by cell.reset(...)
    while not expert.done:
        cell.step_action(expert.act())
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from vlas_description.ee_action import GRIPPER_CLOSE, GRIPPER_OPEN, action_toward
from vlas_description.pose import Pose, wrap_angle

from sim_bridge.cell import Observation, SimCell
from sim_bridge.scene import REGIONS, TRAY_TOP
from sim_bridge.tasks import PUSH_TRAVEL, Stage, drop_spot, yaw_change

POS_TOL = 0.007  # m: waypoint reached
YAW_TOL = 0.05  # rad
PHASE_TIMEOUT = 30  # steps before a motion phase gives up waiting and moves on
GRIP_STEPS = 5  # steps to close or open the jaws (0.5 s at 10 Hz)
HOLD_STEPS = 3  # steps to show a lifted object
MAX_REGRASPS = 3
SLIP_DISTANCE = 0.05  # m between TCP and a held object's center: it fell out
APPROACH_HEIGHT = 0.09  # above the grasp
ALIGNED_XY = 0.01  # m from the grasp point: a take-over goes on with the descent or the close
OVER_DEST_XY = 0.02  # m from the drop point: a take-over holding the object goes on lowering
CARRY_Z = 0.16  # TCP height while carrying: a held cup clears the others
LIFT_UP = 0.12
RELEASE_GAP = 0.008  # drop from this far above the support
RETREAT_UP = 0.08
ROTATE_BY = 0.9  # rad for "rotate left/right"
PUSH_Z = 0.02
PUSH_CLEAR_Z = 0.06  # below this the pre-push rises with the jaws open (never in a demo)
GRASP_OFFSET = {"block": 0.0, "cup": 0.01}  # TCP above the object's center when grasping

# Phases per primitive; "close"/"open"/"hold" wait, the others move to a waypoint.
PICK = ("approach", "descend", "close")
PHASES = {
    "lift": (*PICK, "lift", "hold"),
    "place_tray": (*PICK, "lift", "carry", "lower", "open", "retreat", "settle"),
    "place_region": (*PICK, "lift", "carry", "lower", "open", "retreat", "settle"),
    "stack": (*PICK, "lift", "carry", "lower", "open", "retreat", "settle"),
    "rotate": (*PICK, "raise", "turn", "lower", "open", "retreat", "settle"),
    "push": ("pre_push", "descend", "push", "retreat", "settle"),
}
HELD_PHASES = ("lift", "carry", "raise", "turn", "hold")
SETTLE_STEPS = 4  # let a released object come to rest before the next stage
WAIT_PHASES = {"close": GRIP_STEPS, "open": GRIP_STEPS, "hold": HOLD_STEPS, "settle": SETTLE_STEPS}


def down_rotation(robot_home_rot: np.ndarray) -> np.ndarray:
    """The tool pointing straight down, its x axis as close to the home pose's as possible."""
    z = np.array([0.0, 0.0, -1.0])
    x = robot_home_rot[:, 0] - np.dot(robot_home_rot[:, 0], z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class _Waypoint:
    pos: np.ndarray
    yaw: float
    gripper: float


class ScriptedExpert:
    def __init__(self, cell: SimCell):
        self.cell = cell
        kin, robot = cell.world.kin, cell.robot
        self.r0 = down_rotation(kin.fk(robot.home).rot)
        self.reset()

    def reset(self) -> None:
        """Start over on the cell's current task."""
        self.stage_index = 0
        self.regrasps = 0
        self._start_stage()

    def _start_stage(self) -> None:
        self.phase_index = 0
        self.phase_steps = 0
        self._grasp_yaw: float | None = None
        self._dest: np.ndarray | None = None
        self._push_start: np.ndarray | None = None
        self._release_z: float | None = None

    def take_over(self) -> None:
        """Go on from the state the cell is in now (a policy's, say) instead of from home: at
        the stage the task monitor is at; past the grasp when that stage's object is held
        between both fingers (lowering when already over its drop point below the carry
        height, else lifting, which goes on to the carry; a rotation turns on from the
        grasp's yaw: the jaws' yaw less what the object has turned); from the descent when
        the TCP is over the object with the jaws open, from the close when it is at the
        grasp; else from the approach, which opens the jaws first (a missed grasp is retried
        from above, as after a slip; a push's pre-push opens them while low)."""
        self.stage_index = self.cell.monitor.stage_index if self.cell.monitor else 0
        self.regrasps = 0
        self._start_stage()
        if self.done or "close" not in PHASES[self.stage.primitive]:
            return
        phases = PHASES[self.stage.primitive]
        world, tcp = self.cell.world, self.cell.world.tcp_pose()
        if world.fingers_touching(self.cell.scene.objects[self.stage.obj].body_id) == 2:
            self.phase_index = phases.index("close") + 1
            if self.stage.primitive == "rotate" and self.cell.monitor:
                # the jaws' yaw at the grasp: the object has turned with them since then
                obj = self.stage.obj
                turned = yaw_change(self.cell.monitor.start_pose(obj), self.cell.scene.pose(obj))
                self._grasp_yaw = self._tool_yaw(tcp) - turned
            if "carry" in phases and self._over_destination(tcp):
                self.phase_index = phases.index("lower")
            return
        # Already over the object, on the way down (jaws open) or closing at the grasp: go on
        # from there, as the expert itself would, rather than back up to the approach.
        grasp = self.grasp_pos(self.stage.obj)
        if np.linalg.norm(tcp.pos[:2] - grasp[:2]) > ALIGNED_XY:
            return
        height = tcp.pos[2] - grasp[2]
        robot = self.cell.robot
        if (
            world.gripper_opening() > robot.jaws_open_above
            and -POS_TOL < height < APPROACH_HEIGHT + POS_TOL
        ):
            self.phase_index = phases.index("descend")
        elif abs(height) < ALIGNED_XY:
            self.phase_index = phases.index("close")

    @property
    def done(self) -> bool:
        task = self.cell.task
        return task is None or self.stage_index >= len(task.stages)

    @property
    def stage(self) -> Stage:
        return self.cell.task.stages[self.stage_index]

    @property
    def phase(self) -> str:
        return PHASES[self.stage.primitive][self.phase_index]

    # --- the loop -----------------------------------------------------------------------
    def act(self) -> np.ndarray:
        """The next relative action: waypoint from the ground truth and the measured TCP pose,
        step from the commanded target."""
        tcp = self.cell.world.tcp_pose()
        if self.done:
            return np.array([0, 0, 0, 0, 0, 0, GRIPPER_OPEN], dtype=float)
        self._check_slip(tcp)
        for _ in range(len(PHASES[self.stage.primitive]) + 1):
            wp = self._waypoint(self.phase, tcp)
            if not self._phase_finished(wp, tcp):
                break
            if not self._advance():
                return np.array([0, 0, 0, 0, 0, 0, wp.gripper], dtype=float)
        self.phase_steps += 1
        goal = Pose(wp.pos, rot_z(wp.yaw) @ self.r0)
        return action_toward(self.cell.target, goal, wp.gripper)

    def _phase_finished(self, wp: _Waypoint, tcp: Pose) -> bool:
        if self.phase in WAIT_PHASES:
            return self.phase_steps >= WAIT_PHASES[self.phase]
        reached = (
            np.linalg.norm(wp.pos - tcp.pos) < POS_TOL
            and abs(wrap_angle(wp.yaw - self._tool_yaw(tcp))) < YAW_TOL
        )
        return reached or self.phase_steps >= PHASE_TIMEOUT

    def _advance(self) -> bool:
        """Next phase (or stage); False when the whole task is done."""
        self.phase_index += 1
        self.phase_steps = 0
        if self.phase_index >= len(PHASES[self.stage.primitive]):
            self.stage_index += 1
            if self.done:
                return False
            self._start_stage()
        return True

    def _check_slip(self, tcp: Pose) -> None:
        if self.phase not in HELD_PHASES or self.regrasps >= MAX_REGRASPS:
            return
        obj = self.cell.scene.pose(self.stage.obj).pos
        offset = GRASP_OFFSET[self.cell.scene.objects[self.stage.obj].kind]
        if np.linalg.norm(obj + [0, 0, offset] - tcp.pos) > SLIP_DISTANCE:
            self.regrasps += 1
            self._start_stage()

    # --- geometry -----------------------------------------------------------------------
    def _tool_yaw(self, tcp: Pose) -> float:
        rel = tcp.rot @ self.r0.T
        return float(np.arctan2(rel[1, 0], rel[0, 0]))

    def _object_grasp_yaw(self, name: str, tcp: Pose) -> float:
        """Jaws across two faces (block: 4-fold symmetric, octagonal cup: 8-fold), the
        alignment nearest the tool's yaw now."""
        folds = 4 if self.cell.scene.objects[name].kind == "block" else 8
        here = self._tool_yaw(tcp)
        rot = self.cell.scene.pose(name).rot
        yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
        return here + wrap_angle(folds * (yaw - here)) / folds  # nearest of yaw + k * 2pi / folds

    def grasp_pos(self, name: str) -> np.ndarray:
        kind = self.cell.scene.objects[name].kind
        return self.cell.scene.pose(name).pos + [0.0, 0.0, GRASP_OFFSET[kind]]

    def _waypoint(self, phase: str, tcp: Pose) -> _Waypoint:
        stage, scene = self.stage, self.cell.scene
        obj = scene.objects[stage.obj]
        if phase in ("approach", "descend") and stage.primitive != "push":
            self._grasp_yaw = self._object_grasp_yaw(stage.obj, tcp)
            grasp = self.grasp_pos(stage.obj)
            lift = APPROACH_HEIGHT if phase == "approach" else 0.0
            # Stay high until above the object so the open jaws never sweep a neighbour.
            if phase == "approach" and np.linalg.norm(tcp.pos[:2] - grasp[:2]) > 0.02:
                lift = max(lift, CARRY_Z - grasp[2])
            return _Waypoint(grasp + [0, 0, lift], self._grasp_yaw, GRIPPER_OPEN)
        yaw = self._grasp_yaw if self._grasp_yaw is not None else self._tool_yaw(tcp)
        if phase == "close":
            return _Waypoint(self.grasp_pos(stage.obj), yaw, GRIPPER_CLOSE)
        if phase == "lift":
            z = CARRY_Z if stage.primitive != "lift" else self.grasp_pos(stage.obj)[2] + LIFT_UP
            return _Waypoint(np.array([*tcp.pos[:2], max(z, tcp.pos[2])]), yaw, GRIPPER_CLOSE)
        if phase == "hold":
            return _Waypoint(tcp.pos.copy(), yaw, GRIPPER_CLOSE)
        if phase == "settle":
            grip = GRIPPER_CLOSE if stage.primitive == "push" else GRIPPER_OPEN
            yaw = self._turn_yaw() if stage.primitive == "rotate" else yaw
            return _Waypoint(tcp.pos.copy(), yaw, grip)
        if phase == "carry":
            dest = self._destination(tcp) + self._held_offset(tcp)
            return _Waypoint(np.array([*dest[:2], CARRY_Z]), yaw, GRIPPER_CLOSE)
        if phase == "lower":
            yaw = self._turn_yaw() if stage.primitive == "rotate" else yaw
            return _Waypoint(self.release_pos(tcp), yaw, GRIPPER_CLOSE)
        if phase == "open":
            yaw = self._turn_yaw() if stage.primitive == "rotate" else yaw
            self._release_z = self._release_z or float(tcp.pos[2])
            return _Waypoint(tcp.pos.copy(), yaw, GRIPPER_OPEN)
        if phase == "retreat":
            base = self._release_z or float(tcp.pos[2])
            grip = GRIPPER_CLOSE if stage.primitive == "push" else GRIPPER_OPEN
            yaw = self._turn_yaw() if stage.primitive == "rotate" else yaw
            return _Waypoint(np.array([*tcp.pos[:2], base + RETREAT_UP]), yaw, grip)
        if phase == "raise":
            return _Waypoint(self._rotate_pos(tcp, 0.015), yaw, GRIPPER_CLOSE)
        if phase == "turn":
            return _Waypoint(self._rotate_pos(tcp, 0.015), self._turn_yaw(), GRIPPER_CLOSE)
        if phase in ("pre_push", "descend", "push"):
            return self._push_waypoint(phase, tcp, obj.half_height)
        raise ValueError(f"unknown phase {phase!r}")

    def release_pos(self, tcp: Pose) -> np.ndarray | None:
        """Where the TCP (now at `tcp`) will let the held object go (base_link, m): over its
        drop point for a carry, back down at the grasp for a rotation; None for a lift (it
        keeps the object) and a push (it never holds it)."""
        if "carry" in PHASES[self.stage.primitive]:
            return self._destination(tcp) + self._held_offset(tcp)
        if self.stage.primitive == "rotate":
            return self._rotate_pos(tcp, 0.003)
        return None

    def _over_destination(self, tcp: Pose) -> bool:
        """The held object is over its drop point (xy) and below the carry height."""
        low = tcp.pos[2] < CARRY_Z - POS_TOL
        return bool(low and np.linalg.norm(tcp.pos[:2] - self.release_pos(tcp)[:2]) < OVER_DEST_XY)

    def _held_offset(self, tcp: Pose) -> np.ndarray:
        """Where the TCP is relative to the held object in xy (it can slide in the jaws)."""
        obj = self.cell.scene.pose(self.stage.obj).pos
        return np.array([*(tcp.pos[:2] - obj[:2]), 0.0])

    def _rotate_pos(self, tcp: Pose, up: float) -> np.ndarray:
        if self._dest is None:
            self._dest = self.grasp_pos(self.stage.obj)
        return self._dest + [0, 0, up]

    def _turn_yaw(self) -> float:
        sign = 1.0 if self.stage.target == "left" else -1.0
        return (self._grasp_yaw or 0.0) + sign * ROTATE_BY

    def _destination(self, tcp: Pose) -> np.ndarray:
        """TCP position that releases the held object just above its support (fixed once)."""
        stage, scene = self.stage, self.cell.scene
        obj = scene.objects[stage.obj]
        offset = GRASP_OFFSET[obj.kind] + obj.half_height + RELEASE_GAP
        if stage.primitive == "stack":  # follows the block below, in case it was nudged
            below = scene.pose(stage.target).pos
            half_below = scene.objects[stage.target].half_height
            return below + [0, 0, half_below + offset]
        if self._dest is None:
            if stage.primitive == "place_tray":
                xy = scene.tray_xy.copy()
                top = TRAY_TOP
            else:
                xy = drop_spot(scene, stage.obj, REGIONS[stage.target])
                if xy is None:  # crowded now: the middle of the region
                    x0, y0, x1, y1 = REGIONS[stage.target]
                    xy = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
                top = 0.0
            self._dest = np.array([*xy, top + offset])
        return self._dest

    def _push_waypoint(self, phase: str, tcp: Pose, half: float) -> _Waypoint:
        sign = 1.0 if self.stage.target == "left" else -1.0
        if self._push_start is None:
            self._grasp_yaw = self._object_grasp_yaw(self.stage.obj, tcp)
            self._push_start = self.cell.scene.pose(self.stage.obj).pos.copy()
        x, y, _ = self._push_start
        y_side = y - sign * (half + 0.035)
        if phase == "pre_push":
            pos = np.array([x, y_side, CARRY_Z if abs(tcp.pos[1] - y_side) > 0.02 else 0.08])
            if tcp.pos[2] < PUSH_CLEAR_Z:  # taken over low, maybe around the block: let go
                return _Waypoint(pos, self._grasp_yaw, GRIPPER_OPEN)
        elif phase == "descend":
            pos = np.array([x, y_side, PUSH_Z])
        else:
            pos = np.array([x, y + sign * PUSH_TRAVEL, PUSH_Z])
        return _Waypoint(pos, self._grasp_yaw, GRIPPER_CLOSE)


@dataclass(frozen=True)
class EpisodeResult:
    success: bool
    steps: int
    regrasps: int
    sim_time: float


def run_expert_episode(
    cell: SimCell,
    max_steps: int = 400,
    images: bool = False,
    on_step: Callable[[Observation, np.ndarray], None] | None = None,
    expert: ScriptedExpert | None = None,
) -> EpisodeResult:
    """Run the expert on the cell's current task until it is done or `max_steps`.

    `on_step(obs, action)` sees the observation before each action (images if `images`):
    what a data generator records. `expert`: one already under way (after `take_over`, say)
    instead of a new one from home.
    """
    expert = expert or ScriptedExpert(cell)
    steps = 0
    while not expert.done and steps < max_steps:
        obs = cell.observe(images=images) if on_step is not None else None
        action = expert.act()
        if expert.done:
            break
        if on_step is not None:
            on_step(obs, action)
        cell.step_action(action)
        steps += 1
    return EpisodeResult(cell.success(), steps, expert.regrasps, cell.world.time)
