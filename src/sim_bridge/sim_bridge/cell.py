"""The in-process cell the scripted expert, the data generator and policy evaluation run on:
world + scene + task, stepped one 7-D relative action at a time, the way the detokenizer
drives the robot (accumulate on a target pose, IK seeded from the measured joints, position
control for 1 / action_rate s of physics).

    cell = SimCell("ur5", camera_size=(64, 64))
    task = cell.reset(seed=3, family="stack")
    obs = cell.observe()                  # images, joints, TCP pose, gripper opening
    cell.step_action(np.zeros(7))
    cell.success()                        # every stage of the task done (ground truth)
"""

from __future__ import annotations

import copy
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from vlas_description.ee_action import DEFAULT_ACTION_RATE_HZ, check_action, gripper_open
from vlas_description.kinematics import IkResult
from vlas_description.pose import Pose

from sim_bridge.scene import Scene
from sim_bridge.tasks import Task, TaskMonitor, TaskSamplingError, sample_task
from sim_bridge.world import World

TASK_SEED_OFFSET = 1_000_003  # the task rng of a seed differs from its scene rng
SCENE_REDRAWS = 5
SCENE_REDRAW_STRIDE = 10_000_019


@dataclass(frozen=True)
class Observation:
    static_rgb: np.ndarray | None  # (H, W, 3) uint8, None when images=False
    gripper_rgb: np.ndarray | None
    joints: np.ndarray  # arm joints then gripper opening (rad, m)
    tcp: Pose  # TCP in the base frame
    gripper_opening: float  # per finger, m
    time: float  # sim seconds

    def proprio(self) -> np.ndarray:
        """[x, y, z, roll, pitch, yaw, gripper opening] (15-token prompts take this)."""
        return np.concatenate([self.tcp.as_vector(), [self.gripper_opening]])


class SimCell:
    def __init__(
        self,
        robot: str = "ur5",
        camera_size: tuple[int, int] = (64, 64),
        gui: bool = False,
        physics_hz: float = 240.0,
        action_rate_hz: float = DEFAULT_ACTION_RATE_HZ,
    ):
        if action_rate_hz <= 0 or physics_hz < action_rate_hz:
            raise ValueError(
                f"action_rate_hz must be in (0, physics_hz={physics_hz}], got {action_rate_hz}"
            )
        self.world = World(robot, gui=gui, physics_hz=physics_hz, camera_size=camera_size)
        self.scene = Scene(self.world)
        self.robot = self.world.robot
        self.action_rate_hz = float(action_rate_hz)
        self.substeps = max(1, round(physics_hz / action_rate_hz))
        self.task: Task | None = None
        self.monitor: TaskMonitor | None = None
        self.target = self.world.tcp_pose()
        self.steps = 0

    def reset(self, seed: int, family: str | None = None, task: Task | None = None) -> Task | None:
        """Robot home, a new scene from `seed`, and a task: given, sampled from `family`
        (deterministic per seed), or none. The scene's fresh world puts the robot home."""
        self.scene.reset(seed)
        if task is None and family is not None:
            task = self._sample(seed, family)
        self.set_task(task)
        self.target = self.world.tcp_pose()
        self.steps = 0
        return task

    def reset_recorded(self, seed: int, task: Task) -> Task:
        """The scene of a task recorded as drawn by `reset(seed, family=task.family)`, with that
        task: the same redraws are followed (a record keeps the seed asked for, not the seed of
        a redrawn scene), then the recorded task is set in place of the one drawn again."""
        self.reset(seed, family=task.family)
        self.set_task(task)
        return task

    def rehome(self, task: Task | None) -> None:
        """Robot home and a new task on the scene as it stands (the objects are not moved)."""
        self.world.reset_robot()
        self.set_task(task)
        self.target = self.world.tcp_pose()
        self.steps = 0

    def _sample(self, seed: int, family: str) -> Task:
        """A task of `family` for the scene of `seed`; a scene where the family has no
        feasible task (a push with every path blocked: ~3% of seeds) is redrawn from a
        derived seed, so every seed still gives one task, deterministically."""
        for attempt in range(SCENE_REDRAWS + 1):
            if attempt:
                self.scene.reset(seed + attempt * SCENE_REDRAW_STRIDE)
            try:
                return sample_task(
                    np.random.default_rng(seed + TASK_SEED_OFFSET), self.scene, family
                )
            except TaskSamplingError:
                if attempt == SCENE_REDRAWS:
                    raise
        raise AssertionError("unreachable")

    def set_task(self, task: Task | None) -> None:
        self.task = task
        self.monitor = None if task is None else TaskMonitor(task, self.scene)

    def step_action(self, action: np.ndarray, physics: bool = True) -> IkResult:
        """Apply one relative action for 1 / action_rate_hz s; returns the IK result used.

        physics=False teleports the arm to the IK solution instead (no time passes, nothing
        is touched): a cheap kinematic preview of moves in free space."""
        from vlas_description.ee_action import apply_action

        a = check_action(action)
        self.target = apply_action(self.target, a, self.robot.workspace)
        q = self.world.joint_positions()[: self.robot.n_arm]
        res = self.world.kin.ik(self.target, q)
        grip = self.robot.gripper_open if gripper_open(a) else self.robot.gripper_closed
        # Best effort: DLS returns the closest reachable joints even when it does not converge.
        if not physics:
            self.world.reset_robot(res.q, grip)
            return res
        self.world.set_joint_targets(res.q, grip)
        self.world.step(self.substeps)
        self.steps += 1
        if self.monitor is not None:
            self.monitor.update()
        return res

    @contextmanager
    def lookahead(self):
        """Steps taken inside are undone on exit (the world, the commanded target, the step
        count, the task's progress): what an expert would do from here, without doing it."""
        target, steps, monitor = self.target, self.steps, copy.copy(self.monitor)
        with self.world.lookahead():
            try:
                yield
            finally:
                self.target, self.steps, self.monitor = target, steps, monitor

    def observe(self, images: bool = True) -> Observation:
        joints = self.world.joint_positions()
        return Observation(
            static_rgb=self.world.render("static") if images else None,
            gripper_rgb=self.world.render("gripper") if images else None,
            joints=joints,
            tcp=self.world.kin.fk(joints[: self.robot.n_arm]),
            gripper_opening=float(joints[-1]),
            time=self.world.time,
        )

    def success(self) -> bool:
        return bool(self.monitor is not None and self.monitor.update())

    def state(self) -> dict:
        """Scene ground truth plus the task and its progress, JSON-able."""
        out = self.scene.state()
        out["robot"] = self.robot.name
        out["time"] = round(self.world.time, 4)
        out["task"] = None if self.task is None else self.task.to_dict()
        out["stage"] = None if self.monitor is None else self.monitor.stage_index
        out["success"] = self.success()
        return out

    def close(self) -> None:
        self.world.close()
