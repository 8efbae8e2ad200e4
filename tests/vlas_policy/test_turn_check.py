"""The turn check: jaws shut low on an object and turned as far as the demonstrations turn
are opened; a turn that is not yet that far, a high one, or one begun at home is not."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from sim_bridge.expert import ROTATE_BY
from vlas_description.robots import load_robot
from vlas_policy.action_tokens import decode
from vlas_policy.grasp_check import LOW_Z
from vlas_policy.model.checkpoint import tiny_checkpoint
from vlas_policy.policy import Observation, VLASPolicy
from vlas_policy.turn_check import TurnCheck

ROBOT = load_robot("ur5")
OPEN, HOLDING = ROBOT.gripper_open, 0.02  # a block in the jaws
LOW = LOW_Z / 2
TURN_LIMIT = ROTATE_BY  # the demonstrations' turn
CHECKPOINTS = Path(__file__).resolve().parents[2] / "src" / "vlas_policy" / "checkpoints"


def run(states, yaw0: float = 0.0) -> list[bool]:
    check = TurnCheck(ROBOT.jaws_open_above, TURN_LIMIT, grip_at=0, z_at=1, yaw_at=2)
    return [check(np.array([opening, z, yaw0 + yaw])) for opening, z, yaw in states]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_jaws_turned_as_far_as_the_demonstrations_are_opened(sign):
    turn = [(OPEN, LOW, 0.0), (HOLDING, LOW, 0.0), (HOLDING, LOW, sign * TURN_LIMIT / 2),
            (HOLDING, LOW, sign * (TURN_LIMIT + 0.01)), (OPEN, LOW, sign * TURN_LIMIT)]  # fmt: skip
    assert run(turn) == [False, False, False, True, False]


def test_the_turn_is_counted_from_the_yaw_at_the_grasp_across_the_wrap():
    near_pi = math.pi - 0.1  # the tool's yaw at the grasp: the turn crosses +-pi
    turn = [(OPEN, LOW, 0.0), (HOLDING, LOW, 0.0), (HOLDING, LOW, TURN_LIMIT + 0.01)]
    assert run(turn, yaw0=near_pi) == [False, False, True]
    short = [(OPEN, LOW, 0.0), (HOLDING, LOW, 0.0), (HOLDING, LOW, TURN_LIMIT - 0.01)]
    assert run(short, yaw0=near_pi) == [False, False, False]


def test_a_high_turn_or_jaws_shut_at_home_are_left_alone():
    high = [(OPEN, LOW, 0.0), (HOLDING, LOW, 0.0), (HOLDING, LOW_Z + 0.05, TURN_LIMIT + 0.1)]
    assert run(high) == [False, False, False]  # carried, not turned on the table
    home = [(OPEN, 0.25, 0.0), (HOLDING, 0.25, 0.0), (HOLDING, LOW, TURN_LIMIT + 0.1)]
    assert run(home) == [False, False, False]  # shut high, as a push shuts them


def test_a_turn_made_far_enough_makes_the_policys_chunk_open_the_jaws(tmp_path):
    ck = tiny_checkpoint(tmp_path / "tiny", robot="ur5", seed=0)
    policy = VLASPolicy.from_checkpoint(ck)
    assert policy.model.set_turn_release(TURN_LIMIT) == 0.0
    joints = policy.model.cfg.proprio_joints
    img = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)

    def seen(opening: float, yaw: float) -> Observation:
        q = np.zeros(len(joints) + 6, dtype=np.float32)
        q[joints.index(ROBOT.gripper_joint)] = opening
        q[len(joints) + 2], q[len(joints) + 5] = LOW, yaw
        return Observation(img, img, q)

    policy.set_instruction(text="turn the red block to the left")
    for state in [(OPEN, 0.0), (HOLDING, 0.0)]:
        policy.predict_chunk(seen(*state))
    chunk = policy.predict_chunk(seen(HOLDING, TURN_LIMIT + 0.05))
    assert (decode(chunk.tokens, policy.vocab_size)[:, 6] > 0).all()
    policy.set_instruction(text="turn the red block to the left")  # checked anew
    assert policy._jaw_checks[0].yaw0 is None


@pytest.mark.parametrize("name", ["default", "vla"])
def test_the_shipped_checkpoints_release_at_the_demonstrations_turn(name):
    config = CHECKPOINTS / name / "config.json"
    assert json.loads(config.read_text())["turn_release"] == ROTATE_BY
