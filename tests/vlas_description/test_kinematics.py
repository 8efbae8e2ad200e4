"""FK/IK on both robot descriptions and the relative action semantics."""

import numpy as np
import pytest
from vlas_description.ee_action import (
    POS_SCALE_M,
    ROT_SCALE_RAD,
    action_toward,
    apply_action,
    check_action,
)
from vlas_description.kinematics import Kinematics
from vlas_description.pose import Pose, euler_to_rot, rot_to_euler, rot_to_rotvec, rotvec_to_rot
from vlas_description.robots import ROBOTS, load_robot


@pytest.mark.parametrize("name", ROBOTS)
def test_description_is_consistent(name):
    robot = load_robot(name)
    assert robot.urdf_path.exists()
    assert len(robot.joint_names) == robot.n_arm + 1
    lim = robot.limits
    assert np.all(lim.lower < lim.upper) and np.all(lim.velocity > 0) and np.all(lim.jerk > 0)
    assert np.all(robot.workspace.lower < robot.workspace.upper)


def test_ur5_uses_the_driver_joint_names():
    assert load_robot("ur5").arm_joints == (
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    )


def test_ur5_fk_matches_the_published_dh_reach():
    # Arm stretched out horizontally: the flange is a2 + a3 + d6-ish away from the axis.
    kin = Kinematics(load_robot("ur5"))
    pose = kin.fk(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    reach = np.hypot(pose.pos[0], pose.pos[1])
    assert 0.85 < reach < 1.1
    assert pose.pos[2] == pytest.approx(0.089159 - 0.09465, abs=0.12)


@pytest.mark.parametrize("name", ROBOTS)
def test_ik_recovers_reachable_poses_within_limits(name):
    robot = load_robot(name)
    kin = Kinematics(robot)
    rng = np.random.default_rng(3)
    for _ in range(40):
        q_goal = robot.home + rng.uniform(-0.3, 0.3, robot.n_arm)
        q_goal = np.clip(q_goal, kin.lower, kin.upper)
        goal = kin.fk(q_goal)
        res = kin.ik(goal, robot.home)
        assert res.success, (res.pos_err, res.rot_err)
        assert np.all(res.q >= kin.lower) and np.all(res.q <= kin.upper)
        reached = kin.fk(res.q)
        assert np.linalg.norm(reached.pos - goal.pos) < 1e-3


def test_ik_reports_failure_for_an_unreachable_pose():
    robot = load_robot("ur5")
    kin = Kinematics(robot)
    far = Pose(np.array([3.0, 0.0, 0.3]), kin.fk(robot.home).rot)
    res = kin.ik(far, robot.home)
    assert not res.success and res.pos_err > 1.0
    assert np.all(res.q >= kin.lower) and np.all(res.q <= kin.upper)


def test_rotation_helpers_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        rpy = rng.uniform([-3, -1.4, -3], [3, 1.4, 3])
        assert np.allclose(rot_to_euler(euler_to_rot(rpy)), rpy, atol=1e-9)
        w = rng.normal(size=3)
        w *= rng.uniform(0, 3.0) / np.linalg.norm(w)
        assert np.allclose(rot_to_rotvec(rotvec_to_rot(w)), w, atol=1e-7)


def test_apply_action_scales_and_clips():
    start = Pose(np.zeros(3), np.eye(3))
    moved = apply_action(start, np.array([1, -0.5, 2.0, 0, 0, 1.0, 1]))
    assert np.allclose(moved.pos, [POS_SCALE_M, -0.5 * POS_SCALE_M, POS_SCALE_M])
    assert np.allclose(rot_to_rotvec(moved.rot), [0, 0, ROT_SCALE_RAD])
    with pytest.raises(ValueError, match="non-finite"):
        check_action(np.array([np.nan, 0, 0, 0, 0, 0, 1]))
    with pytest.raises(ValueError, match="shape"):
        check_action(np.zeros(6))


def test_action_toward_converges_on_a_goal():
    pose = Pose(np.zeros(3), np.eye(3))
    goal = Pose(np.array([0.1, -0.05, 0.03]), rotvec_to_rot([0.0, 0.0, 0.4]))
    for _ in range(20):
        a = action_toward(pose, goal, gripper=-1.0)
        assert np.all(np.abs(a) <= 1.0) and a[6] == -1.0
        pose = apply_action(pose, a)
    assert np.linalg.norm(pose.pos - goal.pos) < 1e-6
    assert np.linalg.norm(rot_to_rotvec(goal.rot @ pose.rot.T)) < 1e-6
