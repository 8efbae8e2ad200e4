"""The grasp check: jaws shut low on nothing and lifted are opened; a push's are not."""

from __future__ import annotations

import numpy as np
from vlas_description.robots import load_robot
from vlas_policy.action_tokens import decode
from vlas_policy.grasp_check import LOW_Z, RISEN_Z, GraspCheck
from vlas_policy.model.checkpoint import tiny_checkpoint
from vlas_policy.policy import Observation, VLASPolicy

ROBOT = load_robot("ur5")
OPEN, EMPTY, HOLDING = ROBOT.gripper_open, ROBOT.gripper_closed, 0.02  # a block in the jaws


def check() -> GraspCheck:
    return GraspCheck(ROBOT.jaws_open_above, ROBOT.jaws_empty_below, grip_at=0, z_at=1)


def run(check: GraspCheck, states) -> list[bool]:
    return [check(np.array([opening, z])) for opening, z in states]


def test_jaws_shut_low_on_nothing_are_opened_once_lifted():
    low, up = LOW_Z / 2, RISEN_Z + 0.05
    missed = [(OPEN, 0.2), (OPEN, low), (EMPTY, low), (EMPTY, up), (OPEN, up), (OPEN, low)]
    assert run(check(), missed) == [False, False, False, True, False, False]
    held = [(OPEN, low), (HOLDING, low), (HOLDING, up)]  # an object in the jaws
    assert run(check(), held) == [False, False, False]
    slipped = [(OPEN, low), (HOLDING, low), (EMPTY, up)]  # it slipped out on the way up
    assert run(check(), slipped) == [False, False, True]
    push = [(OPEN, 0.25), (EMPTY, 0.25), (EMPTY, LOW_Z / 2), (EMPTY, up)]  # shut at home
    assert run(check(), push) == [False, False, False, False]


def test_a_missed_grasp_makes_the_policys_chunk_open_the_jaws(tmp_path):
    ck = tiny_checkpoint(tmp_path / "tiny", robot="ur5", seed=0)
    policy = VLASPolicy.from_checkpoint(ck)
    assert policy.model.set_grasp_retry(True) is False
    joints = policy.model.cfg.proprio_joints
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)

    def seen(opening: float, z: float) -> Observation:
        q = np.zeros(len(joints) + 6, dtype=np.float32)
        q[joints.index(ROBOT.gripper_joint)], q[len(joints) + 2] = opening, z
        return Observation(img, img, q)

    policy.set_instruction(text="lift the red block")
    for state in [(OPEN, LOW_Z / 2), (EMPTY, LOW_Z / 2)]:
        policy.predict_chunk(seen(*state))
    chunk = policy.predict_chunk(seen(EMPTY, RISEN_Z + 0.05))
    assert (decode(chunk.tokens, policy.vocab_size)[:, 6] > 0).all()
    policy.set_instruction(text="lift the red block")  # a new instruction: checked anew
    assert policy._jaw_checks[0].jaws.closed_low is False
