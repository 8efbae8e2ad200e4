"""The tabletop scene: colored blocks and cups, a tray and named target regions, randomized by
seed on reset. Everything is in the robot base frame (REP-103: x forward, y left, table z = 0).

    scene = Scene(world)
    scene.reset(seed=7)              # new colors, positions and yaws; same seed, same scene
    scene.object_names()             # ["red block", "blue cup", ...]
    scene.pose("red block")          # Pose of the object's center
    scene.state()                    # JSON-able ground truth

Which colors appear is random too (4 of 6 block colors, 3 of 5 cup colors), so a name is
never tied to a position or a slot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
from vlas_description.pose import Pose

from sim_bridge.world import World, quat_to_rot

BLOCK_COLORS = {
    "red": (0.85, 0.12, 0.10),
    "blue": (0.12, 0.30, 0.85),
    "green": (0.12, 0.65, 0.20),
    "yellow": (0.95, 0.85, 0.10),
    "purple": (0.55, 0.20, 0.70),
    "orange": (0.98, 0.50, 0.05),
}
CUP_COLORS = {
    "white": (0.95, 0.95, 0.95),
    "pink": (0.98, 0.55, 0.70),
    "cyan": (0.10, 0.80, 0.85),
    "black": (0.08, 0.08, 0.08),
    "brown": (0.50, 0.30, 0.12),
}
# Pixel classes of `Scene.label_map`: what a camera pixel shows (index = label value).
PIXEL_CLASSES = (
    "other",  # table, robot, nothing
    "tray",
    *(f"{c} block" for c in BLOCK_COLORS),
    *(f"{c} cup" for c in CUP_COLORS),
)
N_BLOCKS = 4
N_CUPS = 3
BLOCK_SIZE = 0.04  # cube edge, m
BLOCK_MASS = 0.05
CUP_RADIUS = 0.026
CUP_HEIGHT = 0.08
CUP_MASS = 0.06
CUP_SIDES = 8
CUP_WALL = 0.005
OBJECT_FRICTION = 1.0
OBJECT_SPINNING_FRICTION = 0.03
OBJECT_ANGULAR_DAMPING = 0.3  # a released cup stops rocking on its rim within ~0.3 s
TRAY_HALF = (0.08, 0.08, 0.006)  # half extents; a static plate on the table
TRAY_TOP = 2 * TRAY_HALF[2]
# What an object and the tray keep free around their centres on the table (m; obstacles_xy).
OBJECT_RADIUS, TRAY_RADIUS = 0.03, TRAY_HALF[0] + 0.015

# Named target regions: 2-D boxes on the table [x_min, y_min, x_max, y_max] (m, base frame).
REGIONS: dict[str, tuple[float, float, float, float]] = {
    "left": (0.36, 0.18, 0.58, 0.30),
    "right": (0.36, -0.30, 0.58, -0.18),
    "center": (0.41, -0.07, 0.53, 0.07),
    "front": (0.60, -0.12, 0.66, 0.12),
    "back": (0.30, -0.12, 0.36, 0.12),
}
# Where objects and the tray are spawned.
SPAWN_BOX = (0.32, -0.28, 0.64, 0.28)
MIN_SPACING = 0.11  # center to center between objects, m (room for the open jaws)
TRAY_SPACING = 0.16  # tray center to object center


@dataclass(frozen=True)
class ObjectInfo:
    name: str  # "red block"
    kind: str  # "block" or "cup"
    color: str
    body_id: int
    half_height: float  # center height above its support when resting
    grasp_width: float  # size across the jaws, m


def tray_box(xy) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) m of a tray whose center is at `xy`."""
    x, y = xy
    return (x - TRAY_HALF[0], y - TRAY_HALF[1], x + TRAY_HALF[0], y + TRAY_HALF[1])


def region_contains(region: str, xy: np.ndarray, margin: float = 0.0) -> bool:
    x0, y0, x1, y1 = REGIONS[region]
    return bool(x0 - margin <= xy[0] <= x1 + margin and y0 - margin <= xy[1] <= y1 + margin)


class Scene:
    def __init__(self, world: World):
        self.world = world
        self.objects: dict[str, ObjectInfo] = {}
        self.tray_id: int | None = None
        self.tray_xy = np.zeros(2)
        self.seed: int | None = None

    # --- reset --------------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """A new random scene in a fresh physics world (World.rebuild: the robot back home),
        so that a seed's scene behaves the same whatever ran before it."""
        self.world.rebuild()
        self.objects = {}
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        blocks = rng.choice(list(BLOCK_COLORS), N_BLOCKS, replace=False)
        cups = rng.choice(list(CUP_COLORS), N_CUPS, replace=False)
        spots = _sample_spots(rng, N_BLOCKS + N_CUPS)
        self.tray_xy = spots[0]
        self.tray_id = self._make_tray(self.tray_xy)
        for color, xy in zip(blocks, spots[1 : 1 + N_BLOCKS], strict=True):
            self._add(self._make_block(str(color), xy, rng.uniform(-np.pi / 4, np.pi / 4)))
        for color, xy in zip(cups, spots[1 + N_BLOCKS :], strict=True):
            self._add(self._make_cup(str(color), xy, rng.uniform(-np.pi, np.pi)))
        self.settle()

    def settle(self, steps: int = 24) -> None:
        self.world.step(steps)

    def _add(self, obj: ObjectInfo) -> None:
        self.objects[obj.name] = obj

    def _make_tray(self, xy: np.ndarray) -> int:
        c = self.world.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=TRAY_HALF, physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=TRAY_HALF, rgbaColor=(0.55, 0.57, 0.60, 1), physicsClientId=c
        )
        body = p.createMultiBody(0, col, vis, (*xy, TRAY_HALF[2]), physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=OBJECT_FRICTION, physicsClientId=c)
        return body

    def _make_block(self, color: str, xy: np.ndarray, yaw: float) -> ObjectInfo:
        c = self.world.client
        half = [BLOCK_SIZE / 2] * 3
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=half, rgbaColor=(*BLOCK_COLORS[color], 1), physicsClientId=c
        )
        quat = p.getQuaternionFromEuler((0, 0, yaw))
        body = p.createMultiBody(
            BLOCK_MASS, col, vis, (*xy, BLOCK_SIZE / 2), quat, physicsClientId=c
        )
        self._object_dynamics(body)
        return ObjectInfo(f"{color} block", "block", color, body, BLOCK_SIZE / 2, BLOCK_SIZE)

    def _make_cup(self, color: str, xy: np.ndarray, yaw: float) -> ObjectInfo:
        """A hollow octagonal cup: wall and bottom boxes in one compound body. Flat facets give
        the jaws box-box contacts, so a held cup does not pivot as a cylinder would."""
        c = self.world.client
        apothem = CUP_RADIUS * np.cos(np.pi / CUP_SIDES)
        side = 2 * CUP_RADIUS * np.sin(np.pi / CUP_SIDES)
        halves, positions, orientations = [], [], []
        for k in range(CUP_SIDES):
            a = 2 * np.pi * k / CUP_SIDES
            r = apothem - CUP_WALL / 2
            halves.append((CUP_WALL / 2, side / 2, CUP_HEIGHT / 2))
            positions.append((r * np.cos(a), r * np.sin(a), 0.0))
            orientations.append(p.getQuaternionFromEuler((0, 0, a)))
        halves.append((apothem * 0.8, apothem * 0.8, CUP_WALL / 2))
        positions.append((0.0, 0.0, -CUP_HEIGHT / 2 + CUP_WALL / 2))
        orientations.append((0, 0, 0, 1))
        n = len(halves)
        col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * n,
            halfExtents=halves,
            collisionFramePositions=positions,
            collisionFrameOrientations=orientations,
            physicsClientId=c,
        )
        vis = p.createVisualShapeArray(
            [p.GEOM_BOX] * n,
            halfExtents=halves,
            visualFramePositions=positions,
            visualFrameOrientations=orientations,
            rgbaColors=[(*CUP_COLORS[color], 1)] * n,
            physicsClientId=c,
        )
        quat = p.getQuaternionFromEuler((0, 0, yaw))
        body = p.createMultiBody(CUP_MASS, col, vis, (*xy, CUP_HEIGHT / 2), quat, physicsClientId=c)
        self._object_dynamics(body)
        return ObjectInfo(f"{color} cup", "cup", color, body, CUP_HEIGHT / 2, 2 * apothem)

    def _object_dynamics(self, body: int) -> None:
        p.changeDynamics(
            body,
            -1,
            lateralFriction=OBJECT_FRICTION,
            spinningFriction=OBJECT_SPINNING_FRICTION,
            rollingFriction=0.0005,
            angularDamping=OBJECT_ANGULAR_DAMPING,
            physicsClientId=self.world.client,
        )

    # --- ground truth -------------------------------------------------------------------
    def object_names(self, kind: str | None = None) -> list[str]:
        return [n for n, o in self.objects.items() if kind is None or o.kind == kind]

    def label_map(self, body_ids: np.ndarray) -> np.ndarray:
        """World.render_segmented's body ids -> uint8 PIXEL_CLASSES indices."""
        out = np.zeros(np.shape(body_ids), np.uint8)
        if self.tray_id is not None:
            out[body_ids == self.tray_id] = PIXEL_CLASSES.index("tray")
        for obj in self.objects.values():
            out[body_ids == obj.body_id] = PIXEL_CLASSES.index(obj.name)
        return out

    def pose(self, name: str) -> Pose:
        pos, quat = p.getBasePositionAndOrientation(
            self.objects[name].body_id, physicsClientId=self.world.client
        )
        return Pose(np.array(pos), quat_to_rot(quat))

    def tray_box(self) -> tuple[float, float, float, float]:
        return tray_box(self.tray_xy)

    def obstacles_xy(self, exclude: tuple[str, ...] = ()) -> list[tuple[np.ndarray, float]]:
        """(center xy, radius) of everything on the table except `exclude` (object names)."""
        out = [(self.pose(n).pos[:2], OBJECT_RADIUS) for n in self.objects if n not in exclude]
        out.append((self.tray_xy, TRAY_RADIUS))
        return out

    def state(self) -> dict:
        """JSON-able ground truth: object poses (pos m, quat xyzw, yaw rad), tray, regions."""
        objects = {}
        for name, obj in self.objects.items():
            pos, quat = p.getBasePositionAndOrientation(
                obj.body_id, physicsClientId=self.world.client
            )
            objects[name] = {
                "kind": obj.kind,
                "color": obj.color,
                "pos": [round(v, 5) for v in pos],
                "quat": [round(v, 5) for v in quat],
                "yaw": round(float(p.getEulerFromQuaternion(quat)[2]), 5),
            }
        return {
            "seed": self.seed,
            "frame": "base_link",
            "objects": objects,
            "tray": {"box": [round(v, 5) for v in self.tray_box()], "top_z": TRAY_TOP},
            "regions": {k: list(v) for k, v in REGIONS.items()},
        }


def _sample_spots(rng: np.random.Generator, n_objects: int) -> list[np.ndarray]:
    """Tray center first, then `n_objects` object centers, none overlapping (rejection)."""
    x0, y0, x1, y1 = SPAWN_BOX
    for _ in range(200):
        tray = rng.uniform((x0 + 0.02, y0 + 0.02), (x1 - 0.02, y1 - 0.02))
        spots = [tray]
        for _ in range(400):
            xy = rng.uniform((x0, y0), (x1, y1))
            if np.linalg.norm(xy - tray) < TRAY_SPACING:
                continue
            if all(np.linalg.norm(xy - s) >= MIN_SPACING for s in spots[1:]):
                spots.append(xy)
                if len(spots) == n_objects + 1:
                    return spots
    raise RuntimeError("could not place the scene objects without overlap")
