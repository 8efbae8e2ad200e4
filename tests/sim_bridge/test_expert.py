"""The scripted expert solves seeded episodes of every family on both robots, closed loop,
through the same one-relative-action-per-step executor the data generator records."""

import numpy as np
import pybullet as p
import pytest
from sim_bridge.cell import SimCell
from sim_bridge.expert import CARRY_Z, POS_TOL, ScriptedExpert, run_expert_episode
from sim_bridge.tasks import FAMILIES
from vlas_description.ee_action import GRIPPER_CLOSE, GRIPPER_OPEN, POS_SCALE_M, action_toward
from vlas_description.pose import Pose
from vlas_description.robots import ROBOTS

SEEDS = (1000, 1001)


@pytest.fixture(scope="module", params=ROBOTS)
def cell(request):
    c = SimCell(request.param)
    yield c
    c.close()


@pytest.mark.parametrize("family", FAMILIES)
def test_expert_solves_seeded_episodes(cell, family):
    for seed in SEEDS:
        task = cell.reset(seed, family=family)
        result = run_expert_episode(cell)
        assert result.success, (cell.robot.name, family, seed, task.instructions, result)


def test_a_seeded_episode_runs_the_same_whatever_ran_before_it(cell):
    """The module's cell has run other episodes; a fresh cell has not. Bullet keeps state
    across removed bodies, so without a fresh physics world per scene the two drift apart."""

    def final(c):
        c.reset(1002, family="place_region")
        steps = run_expert_episode(c).steps
        return steps, [c.scene.pose(n).pos for n in sorted(c.scene.objects)]

    cell.reset(1003, family="stack")
    run_expert_episode(cell)
    fresh = SimCell(cell.robot.name)
    try:
        first = final(fresh)
    finally:
        fresh.close()
    after = final(cell)
    assert after[0] == first[0]
    np.testing.assert_array_equal(np.array(after[1]), np.array(first[1]))


def test_one_action_moves_the_tcp_by_the_ee_action_scale(cell):
    cell.reset(3)
    before = cell.world.tcp_pose().pos
    for _ in range(3):
        cell.step_action(np.array([1.0, 0, 0, 0, 0, 0, 1.0]))
    cell.step_action(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    moved = cell.world.tcp_pose().pos - before
    assert moved[0] == pytest.approx(3 * POS_SCALE_M, abs=0.004)
    assert np.max(np.abs(moved[1:])) < 0.004


def test_expert_recovers_when_the_object_is_moved_mid_episode(cell):
    task = cell.reset(21, family="place_tray")
    expert = ScriptedExpert(cell)
    for _ in range(6):
        cell.step_action(expert.act())
    obj = cell.scene.objects[task.stages[0].obj]
    pos = cell.scene.pose(task.stages[0].obj).pos
    # Shifted 3 cm and turned: the expert must re-aim from the ground truth it reads now.
    away = (pos[0] - 0.03, pos[1], pos[2])
    quat = p.getQuaternionFromEuler((0, 0, 0.5))
    p.resetBasePositionAndOrientation(obj.body_id, away, quat, physicsClientId=cell.world.client)
    steps = 0
    while not expert.done and steps < 300:
        cell.step_action(expert.act())
        steps += 1
    assert cell.success()


def test_the_expert_takes_over_a_held_object_and_a_missed_grasp(cell):
    cell.reset(1000, family="lift")
    first = ScriptedExpert(cell)
    while first.phase != "lift":  # the object is in the closed jaws
        cell.step_action(first.act())
    expert = ScriptedExpert(cell)
    expert.take_over()
    assert expert.phase == "lift" and run_expert_episode(cell, 300, expert=expert).success
    # Jaws closed, down beside the object 5 cm off: from the approach, jaws opened first.
    task = cell.reset(1000, family="lift")
    first = ScriptedExpert(cell)
    while first.phase != "descend":
        cell.step_action(first.act())
    for move, n in (([0.5, 0, 0], 5), ([0, 0, -1.0], 4)):
        for _ in range(n):
            cell.step_action(np.array([*move, 0, 0, 0, -1.0]))
    assert not cell.success()
    expert = ScriptedExpert(cell)
    expert.take_over()
    assert expert.phase == "approach" and expert.act()[-1] > 0
    assert run_expert_episode(cell, 300, expert=expert).success, task.instructions


def test_the_expert_takes_over_on_the_way_down_and_at_the_grasp(cell):
    """Over the object with the jaws open it goes on down (not back up to the approach);
    at the grasp with the jaws half shut it goes on closing."""
    cell.reset(1000, family="lift")
    first = ScriptedExpert(cell)
    while first.phase != "descend":
        cell.step_action(first.act())
    cell.step_action(first.act())
    expert = ScriptedExpert(cell)
    expert.take_over()
    assert expert.phase == "descend" and expert.act()[2] < 0
    while first.phase != "close":
        cell.step_action(first.act())
    cell.step_action(first.act())
    cell.step_action(first.act())
    expert = ScriptedExpert(cell)
    expert.take_over()
    assert expert.phase in ("close", "lift") and expert.act()[-1] < 0
    assert run_expert_episode(cell, 300, expert=expert).success


def test_the_expert_takes_over_a_held_object_over_its_destination(cell):
    """Lowering over the tray with the object in the jaws it goes on down and lets go, not
    back up to the carry height; held low away from it, it lifts."""
    cell.reset(1000, family="place_tray")
    first = ScriptedExpert(cell)
    while first.phase != "lift":
        cell.step_action(first.act())
    expert = ScriptedExpert(cell)
    expert.take_over()
    assert expert.phase == "lift"
    while first.phase != "lower":
        cell.step_action(first.act())
    for _ in range(2):
        cell.step_action(first.act())
    assert cell.world.tcp_pose().pos[2] < CARRY_Z - POS_TOL
    expert = ScriptedExpert(cell)
    expert.take_over()
    assert expert.phase == "lower" and expert.act()[2] < 0
    assert run_expert_episode(cell, 300, expert=expert).success


@pytest.mark.parametrize("seed", SEEDS)
def test_the_expert_takes_over_a_rotation_half_turned(cell, seed):
    """Past the grasp, half-way through the turn, it aims at the same yaw the expert that
    grasped did (the grasp's yaw plus the turn), not the turn from the tool's home yaw."""
    cell.reset(seed, family="rotate")
    first = ScriptedExpert(cell)
    while first.phase != "turn":
        cell.step_action(first.act())
    for _ in range(3):
        cell.step_action(first.act())
    expert = ScriptedExpert(cell)
    expert.take_over()
    assert expert.phase == "raise"
    assert abs(expert._turn_yaw() - first._turn_yaw()) < 0.05
    assert run_expert_episode(cell, 300, expert=expert).success


def test_the_expert_takes_over_a_push_with_the_block_in_the_jaws(cell):
    """Someone else closed the jaws on the block: the pre-push lets go before it rises, so
    the block is pushed, not carried off."""
    task = cell.reset(1000, family="push")
    body = cell.scene.objects[task.stages[0].obj].body_id
    r0 = ScriptedExpert(cell).r0
    block = cell.scene.pose(task.stages[0].obj).pos
    for dz, grip, n in ((0.09, GRIPPER_OPEN, 25), (0.0, GRIPPER_OPEN, 15), (0.0, GRIPPER_CLOSE, 6)):
        for _ in range(n):
            goal = Pose(np.array([block[0], block[1], block[2] + dz]), r0)
            cell.step_action(action_toward(cell.target, goal, grip))
    assert cell.world.fingers_touching(body) == 2
    expert = ScriptedExpert(cell)
    expert.take_over()
    assert run_expert_episode(cell, 300, expert=expert).success, task.instructions


def test_lookahead_undoes_what_is_stepped_inside(cell):
    task = cell.reset(1000, family="place_tray")
    expert = ScriptedExpert(cell)
    for _ in range(12):
        cell.step_action(expert.act())
    obj = task.stages[0].obj

    def state():
        return (cell.world.joint_positions(), cell.scene.pose(obj).pos, cell.world.time,
                cell.target.pos, cell.steps, cell.monitor.stage_index)  # fmt: skip

    before = state()
    with cell.lookahead():
        ahead = ScriptedExpert(cell)
        ahead.take_over()
        for _ in range(40):  # grasps, lifts and carries the object
            cell.step_action(ahead.act())
        assert np.linalg.norm(cell.scene.pose(obj).pos - before[1]) > 0.05
    after = state()
    for a, b in zip(before, after, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)
    assert run_expert_episode(cell, 300, expert=expert).success


def test_recorded_episode_has_images_and_proprio(cell):
    cell.reset(5, family="lift")
    frames = []
    run_expert_episode(cell, images=True, on_step=lambda obs, a: frames.append((obs, a)))
    assert len(frames) > 10
    obs, action = frames[0]
    w, h = cell.world.camera_size
    assert obs.static_rgb.shape == (h, w, 3) and obs.gripper_rgb.shape == (h, w, 3)
    assert obs.proprio().shape == (7,) and action.shape == (7,)
    assert np.all(np.abs(np.stack([a for _, a in frames])) <= 1.0)
