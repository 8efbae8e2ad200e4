"""The task library: what the policy learns, as data, with success detectors from ground truth.

A `Task` is a family, one or more grounded `Stage`s (primitive, object, target, the canonical
instruction a person would say for it) and the personal knowledge the instruction relies on.

    rng = np.random.default_rng(0)
    task = sample_task(rng, scene, "compound")
    task.instruction       # "put my cup where I like"
    task.knowledge         # {"owns": {"cup": "pink cup", "block": "red block"}, "prefers_region": "left"}
    task.stages[0]         # Stage(primitive="place_region", obj="pink cup", target="left", ...)
    monitor = TaskMonitor(task, scene); ...; monitor.update() -> True once every stage held
    monitor.failure()      # why the stage has not passed yet: "wrong_object" (FAILURES)
    monitor.taken()        # the object acted on instead: "blue block"

CALVIN-like families carry no knowledge. Personal families draw the owner's objects and the
preferred region at random for every task, so only the knowledge names the answer: without
it a policy is at chance (1 of 3 cups, 1 of 4 blocks, 1 of 5 regions).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from vlas_description.pose import Pose
from voice_rag.knowledge import Knowledge, Ownership, Preference, render_knowledge

from sim_bridge.scene import BLOCK_SIZE, REGIONS, TRAY_TOP, Scene, region_contains

CALVIN_FAMILIES = ("lift", "place_tray", "place_region", "push", "stack", "rotate")
PERSONAL_FAMILIES = ("ownership", "preference", "compound", "two_stage")
FAMILIES = CALVIN_FAMILIES + PERSONAL_FAMILIES
PRIMITIVES = ("lift", "place_tray", "place_region", "push", "stack", "rotate")
DIRECTIONS = ("left", "right")  # +y and -y in the base frame; rotation +z and -z

REGION_PHRASES = {
    "left": "on the left",
    "right": "on the right",
    "center": "in the center",
    "front": "at the front",
    "back": "at the back",
}

# Success thresholds.
LIFT_HEIGHT = 0.05  # object bottom above the table, m
PUSH_DISTANCE = 0.05  # m along y
ROTATE_ANGLE = 0.5  # rad about z
REST_TOL = 0.012  # |z - resting height|, m
STACK_XY_TOL = 0.022
REST_SPEED = 0.05  # m/s: slower than this counts as resting
# Geometry the expert needs and the sampler checks.
PUSH_TRAVEL = 0.10  # how far the jaws travel past the object's start, m
PLACE_CLEARANCE = 0.075  # free radius around a drop spot, m
DROP_MARGIN = 0.025  # drop spots are preferred this far inside the region's edges, m
# What an object did since its stage began, which tells why a stage failed (TaskMonitor.failure).
PICKED_M = 0.02  # risen this far above where it was: picked up, m
SHIFTED_M = 0.01  # moved this far across the table, m
TURNED_RAD = 0.1  # turned this far about z, rad
# carry stages (lift, place_*, stack): not_grasped (nothing was picked up), wrong_object
# (another was, not this one), held (in the jaws at the end), dropped (picked up, let go off
# the goal); push and rotate: untouched (nothing moved), wrong_object, short (moved, not
# far enough or the wrong way).
FAILURES = ("not_grasped", "wrong_object", "held", "dropped", "untouched", "short")


@dataclass(frozen=True)
class Stage:
    primitive: str  # one of PRIMITIVES
    obj: str  # the object acted on ("red block")
    target: str | None  # region, direction, block to stack on, or None
    instruction: str  # what the person says for this stage

    def __post_init__(self):
        if self.primitive not in PRIMITIVES:
            raise ValueError(f"Stage.primitive must be one of {PRIMITIVES}, got {self.primitive!r}")


@dataclass(frozen=True)
class Task:
    family: str
    stages: tuple[Stage, ...]
    knowledge: dict = field(default_factory=dict)  # plain data, see module docstring
    needs: tuple[str, ...] = ()  # knowledge keys the instructions rely on

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"Task.family must be one of {FAMILIES}, got {self.family!r}")
        if not self.stages:
            raise ValueError("Task.stages must not be empty")

    @property
    def instruction(self) -> str:
        """The first stage's instruction (a two-stage task gives the next one after success)."""
        return self.stages[0].instruction

    @property
    def instructions(self) -> tuple[str, ...]:
        return tuple(s.instruction for s in self.stages)

    def to_dict(self) -> dict:
        return {
            "family": self.family,
            "stages": [asdict(s) for s in self.stages],
            "knowledge": self.knowledge,
            "needs": list(self.needs),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Task:
        return cls(
            family=d["family"],
            stages=tuple(Stage(**s) for s in d["stages"]),
            knowledge=dict(d.get("knowledge", {})),
            needs=tuple(d.get("needs", ())),
        )


def canonical_knowledge(knowledge: dict) -> Knowledge:
    """A task's knowledge as a speaker's profile holds it: each owned object called by its
    kind ("my cup is the pink cup."), the preferred region as the place preference."""
    owns = knowledge.get("owns", {})
    prefs = (
        [Preference("place", knowledge["prefers_region"])] if "prefers_region" in knowledge else []
    )
    return Knowledge([Ownership(obj, kind) for kind, obj in sorted(owns.items())], prefs)


def knowledge_text(knowledge: dict) -> str:
    """The task's knowledge as the policy sees it: voice_rag.knowledge renders it (the one
    renderer)."""
    return render_knowledge(canonical_knowledge(knowledge))


# --- sampling ---------------------------------------------------------------------------
class TaskSamplingError(RuntimeError):
    """No valid task of the family exists for this scene."""


def sample_task(rng: np.random.Generator, scene: Scene, family: str, tries: int = 100) -> Task:
    """A random valid task of `family` for the current scene."""
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    for _ in range(tries):
        task = _SAMPLERS[family](rng, scene)
        if task is not None and all(_feasible(scene, s) for s in task.stages):
            return task
    raise TaskSamplingError(f"no feasible {family!r} task for scene seed {scene.seed}")


def _pick(rng, items):
    return items[int(rng.integers(len(items)))]


def _random_knowledge(rng, scene: Scene) -> dict:
    return {
        "owns": {
            "cup": _pick(rng, scene.object_names("cup")),
            "block": _pick(rng, scene.object_names("block")),
        },
        "prefers_region": _pick(rng, list(REGIONS)),
    }


def _lift(rng, scene):
    obj = _pick(rng, scene.object_names())
    return Task("lift", (Stage("lift", obj, None, f"lift the {obj}"),))


def _place_tray(rng, scene):
    obj = _pick(rng, scene.object_names())
    return Task("place_tray", (Stage("place_tray", obj, None, f"place the {obj} on the tray"),))


def _place_region(rng, scene):
    obj, region = _pick(rng, scene.object_names()), _pick(rng, list(REGIONS))
    text = f"place the {obj} {REGION_PHRASES[region]}"
    return Task("place_region", (Stage("place_region", obj, region, text),))


def _push(rng, scene):
    obj, d = _pick(rng, scene.object_names("block")), _pick(rng, DIRECTIONS)
    return Task("push", (Stage("push", obj, d, f"push the {obj} to the {d}"),))


def _stack(rng, scene):
    blocks = scene.object_names("block")
    i, j = rng.choice(len(blocks), 2, replace=False)
    top, bottom = blocks[int(i)], blocks[int(j)]
    return Task("stack", (Stage("stack", top, bottom, f"stack the {top} on the {bottom}"),))


def _rotate(rng, scene):
    obj, d = _pick(rng, scene.object_names("block")), _pick(rng, DIRECTIONS)
    return Task("rotate", (Stage("rotate", obj, d, f"rotate the {obj} to the {d}"),))


def _ownership(rng, scene):
    k = _random_knowledge(rng, scene)
    kind = _pick(rng, ["cup", "block"])
    obj = k["owns"][kind]
    return Task("ownership", (Stage("lift", obj, None, f"pick up my {kind}"),), k, ("owns",))


def _preference(rng, scene):
    k = _random_knowledge(rng, scene)
    obj = _pick(rng, scene.object_names())
    stage = Stage("place_region", obj, k["prefers_region"], f"put the {obj} where I like")
    return Task("preference", (stage,), k, ("prefers_region",))


def _compound(rng, scene):
    k = _random_knowledge(rng, scene)
    kind = _pick(rng, ["cup", "block"])
    stage = Stage(
        "place_region", k["owns"][kind], k["prefers_region"], f"put my {kind} where I like"
    )
    return Task("compound", (stage,), k, ("owns", "prefers_region"))


def _two_stage(rng, scene):
    """My <kind> on the tray, then another object where I like."""
    k = _random_knowledge(rng, scene)
    kind = _pick(rng, ["cup", "block"])
    first = k["owns"][kind]
    others = [n for n in scene.object_names() if n != first]
    second = _pick(rng, others)
    stages = (
        Stage("place_tray", first, None, f"put my {kind} on the tray"),
        Stage("place_region", second, k["prefers_region"], f"then put the {second} where I like"),
    )
    return Task("two_stage", stages, k, ("owns", "prefers_region"))


_SAMPLERS = {
    "lift": _lift,
    "place_tray": _place_tray,
    "place_region": _place_region,
    "push": _push,
    "stack": _stack,
    "rotate": _rotate,
    "ownership": _ownership,
    "preference": _preference,
    "compound": _compound,
    "two_stage": _two_stage,
}


# --- feasibility: the expert can do it and it is not already done -----------------------
def _feasible(scene: Scene, stage: Stage) -> bool:
    xy = scene.pose(stage.obj).pos[:2]
    if stage.primitive == "place_region":
        return not region_contains(stage.target, xy) and (
            drop_spot(scene, stage.obj, REGIONS[stage.target]) is not None
        )
    if stage.primitive == "push":
        return push_path_clear(scene, stage.obj, stage.target)
    return True


def drop_spot(scene: Scene, obj: str, box, clearance: float = PLACE_CLEARANCE) -> np.ndarray | None:
    """The point of `box` (x0, y0, x1, y1) farthest from everything else, if clear enough;
    among clear points the middle of the box, and points DROP_MARGIN inside its edges."""
    x0, y0, x1, y1 = box
    xs = np.linspace(x0 + 0.01, x1 - 0.01, 7)
    ys = np.linspace(y0 + 0.01, y1 - 0.01, 7)
    grid = np.array([(x, y) for x in xs for y in ys])
    score = drop_scores(grid, scene.obstacles_xy(exclude=(obj,)), box, clearance)
    if not np.isfinite(score).any():
        return None
    return grid[int(np.argmax(score))]


def drop_scores(points: np.ndarray, obstacles, box, clearance: float = PLACE_CLEARANCE):
    """(N,) how good a drop spot each of the (N, 2) `points` of `box` is among `obstacles`
    ((center xy, radius) pairs, Scene.obstacles_xy), as drop_spot ranks them: -inf where
    not clear enough, or outside the box by 1 cm or less of its edges."""
    x0, y0, x1, y1 = box
    gaps = np.full(len(points), np.inf)
    for center, radius in obstacles:
        gaps = np.minimum(gaps, np.linalg.norm(points - center, axis=1) - radius)
    middle = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    edge = np.minimum(points - [x0, y0], [x1, y1] - points).min(axis=1)
    # Thin regions (6 cm) cannot keep the margin: their midline is as far in as it gets.
    margin = min(DROP_MARGIN, (x1 - x0) / 2 - 0.01, (y1 - y0) / 2 - 0.01)
    score = (
        np.minimum(gaps, clearance)
        - 0.3 * np.linalg.norm(points - middle, axis=1)
        - np.maximum(0.0, margin - edge)
    )
    ok = (gaps >= clearance - 0.03) & (edge >= 0.01 - 1e-9)
    return np.where(ok, score, -np.inf)


def push_path_clear(scene: Scene, obj: str, direction: str) -> bool:
    """Nothing in the corridor the jaws and the block sweep; the end stays on the table."""
    sign = 1.0 if direction == "left" else -1.0
    xy = scene.pose(obj).pos[:2]
    y_end = xy[1] + sign * PUSH_TRAVEL
    if not -0.36 < y_end < 0.36:
        return False
    lo, hi = sorted((xy[1] - sign * 0.09, y_end + sign * 0.03))
    for center, radius in scene.obstacles_xy(exclude=(obj,)):
        if abs(center[0] - xy[0]) < 0.045 + radius and lo - radius < center[1] < hi + radius:
            return False
    return True


# --- success detection ------------------------------------------------------------------
class TaskMonitor:
    """Follows a task stage by stage from ground truth; `update()` after every step."""

    def __init__(self, task: Task, scene: Scene):
        self.task = task
        self.scene = scene
        self.stage_index = 0
        self._start = self._snapshot()
        self._reach = {n: (0.0, 0.0, 0.0) for n in self._start}

    def _snapshot(self) -> dict:
        return {n: self.scene.pose(n) for n in self.scene.object_names()}

    @property
    def done(self) -> bool:
        return self.stage_index >= len(self.task.stages)

    @property
    def stage(self) -> Stage | None:
        return None if self.done else self.task.stages[self.stage_index]

    @property
    def instruction(self) -> str | None:
        """What the person says now: the current stage's instruction."""
        return None if self.done else self.stage.instruction

    def start_pose(self, name: str) -> Pose:
        """Where object `name` was when the stage began (what its success is measured from)."""
        return self._start[name]

    def update(self) -> bool:
        """Advance past every stage that now succeeds; True once all have."""
        now = self._snapshot()
        # A new dict each time: a shallow copy (SimCell.lookahead) keeps its own.
        self._reach = {n: _reached(self._start[n], now[n], self._reach[n]) for n in now}
        while not self.done and stage_success(self.scene, self.stage, self._start):
            self.stage_index += 1
            self._start = self._snapshot()
            self._reach = {n: (0.0, 0.0, 0.0) for n in self._start}
        return self.done

    def failure(self) -> str | None:
        """Why the current stage has not passed, one of FAILURES, from the most each object
        rose, moved and turned since the stage began; None once every stage has."""
        if self.done:
            return None
        stage = self.stage
        rise, shift, turn = self._reach[stage.obj]
        if stage.primitive in ("push", "rotate"):
            if shift >= SHIFTED_M or turn >= TURNED_RAD:
                return "short"
            return "wrong_object" if self.taken() else "untouched"
        if rise >= PICKED_M:
            obj = self.scene.objects[stage.obj]
            up = self.scene.pose(stage.obj).pos[2] - self._start[stage.obj].pos[2] >= PICKED_M
            return "held" if up and self.scene.world.fingers_touching(obj.body_id) else "dropped"
        return "wrong_object" if self.taken() else "not_grasped"

    def taken(self) -> str | None:
        """The object other than the current stage's that was acted on since the stage
        began, as `failure` counts it (picked up; for a push or a turn, moved or turned),
        the one that rose (moved) most; None if none was, or once every stage has passed."""
        if self.done:
            return None
        turns = self.stage.primitive in ("push", "rotate")
        acted = {
            n: (max(s / SHIFTED_M, t / TURNED_RAD) if turns else r / PICKED_M)
            for n, (r, s, t) in self._reach.items()
            if n != self.stage.obj
        }
        best = max(acted, key=acted.get, default=None)
        return best if best is not None and acted[best] >= 1.0 else None


def _reached(start: Pose, now: Pose, most: tuple) -> tuple[float, float, float]:
    """The most an object has risen, moved across the table and turned since `start`
    (`most` so far, updated with its pose `now`)."""
    rise = float(now.pos[2] - start.pos[2])
    shift = float(np.linalg.norm(now.pos[:2] - start.pos[:2]))
    turn = abs(yaw_change(start, now))
    return max(most[0], rise), max(most[1], shift), max(most[2], turn)


def _resting(scene: Scene, name: str) -> bool:
    import pybullet as p

    body = scene.objects[name].body_id
    vel, _ = p.getBaseVelocity(body, physicsClientId=scene.world.client)
    return not scene.world.touching(body) and float(np.linalg.norm(vel)) < REST_SPEED


def yaw_change(before: Pose, after: Pose) -> float:
    """The yaw (rad about z) from pose `before` to pose `after`."""
    rel = after.rot @ before.rot.T
    return float(np.arctan2(rel[1, 0], rel[0, 0]))


def stage_success(scene: Scene, stage: Stage, start: dict) -> bool:
    """Ground-truth success of one stage; `start` holds the object poses at stage start."""
    obj = scene.objects[stage.obj]
    pose = scene.pose(stage.obj)
    xy, z = pose.pos[:2], pose.pos[2]
    on_table = abs(z - obj.half_height) < REST_TOL
    kind = stage.primitive
    if kind == "lift":
        return bool(z - obj.half_height > LIFT_HEIGHT and scene.world.fingers_touching(obj.body_id))
    if kind == "place_tray":
        x0, y0, x1, y1 = scene.tray_box()
        on_tray = abs(z - (TRAY_TOP + obj.half_height)) < REST_TOL
        return bool(x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1 and on_tray) and _resting(
            scene, stage.obj
        )
    if kind == "place_region":
        return region_contains(stage.target, xy) and on_table and _resting(scene, stage.obj)
    if kind == "push":
        sign = 1.0 if stage.target == "left" else -1.0
        moved = sign * (xy[1] - start[stage.obj].pos[1])
        return bool(moved >= PUSH_DISTANCE and on_table) and _resting(scene, stage.obj)
    if kind == "stack":
        below = scene.pose(stage.target).pos
        aligned = np.linalg.norm(xy - below[:2]) < STACK_XY_TOL
        on_top = abs(z - below[2] - BLOCK_SIZE) < REST_TOL
        return bool(aligned and on_top) and _resting(scene, stage.obj)
    if kind == "rotate":
        sign = 1.0 if stage.target == "left" else -1.0
        turned = sign * yaw_change(start[stage.obj], pose)
        return bool(turned >= ROTATE_ANGLE and on_table) and _resting(scene, stage.obj)
    raise ValueError(f"unknown primitive {kind!r}")
