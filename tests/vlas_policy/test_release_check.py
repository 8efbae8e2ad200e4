"""The release check: jaws that hold something with the TCP at or above the limit stay shut;
open jaws, empty ones and a held object lowered below the limit are left to the policy. A
policy with the check on decodes shut gripper tokens there, where without it they open."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from vlas_description.robots import load_robot
from vlas_policy.model.checkpoint import tiny_checkpoint
from vlas_policy.policy import Observation, VLASPolicy
from vlas_policy.release_check import ReleaseCheck

ROBOT = load_robot("ur5")
LIMIT = 0.1  # m
HOLDING = (ROBOT.jaws_empty_below + ROBOT.jaws_open_above) / 2  # jaws on a block
CHECKPOINTS = Path(__file__).resolve().parents[2] / "src" / "vlas_policy" / "checkpoints"


def keep_shut(opening: float, z: float) -> bool:
    check = ReleaseCheck(ROBOT.jaws_open_above, ROBOT.jaws_empty_below, LIMIT, grip_at=0, z_at=1)
    return check(np.array([opening, z]))


def test_jaws_holding_something_high_stay_shut():
    assert keep_shut(HOLDING, LIMIT)
    assert keep_shut(HOLDING, 0.3)


def test_a_held_object_lowered_below_the_limit_may_be_let_go():
    assert not keep_shut(HOLDING, LIMIT - 0.01)
    assert not keep_shut(HOLDING, 0.03)  # a block just above the table


def test_open_or_empty_jaws_are_left_alone():
    assert not keep_shut(ROBOT.gripper_open, 0.3)  # open: nothing held
    assert not keep_shut(ROBOT.jaws_empty_below, 0.3)  # shut on nothing: the grasp retry's


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    ck = tiny_checkpoint(tmp_path_factory.mktemp("tiny") / "tiny", robot="ur5", seed=0)
    return VLASPolicy.from_checkpoint(ck)


def gripper_tokens(policy, opening: float, z: float, bias_open: bool) -> np.ndarray:
    """The gripper column of one chunk, the jaws at `opening` and the TCP at `z`; with
    `bias_open`, the LM head favours the open gripper tokens, so only a mask shuts them."""
    cfg = policy.model.cfg
    joints = cfg.proprio_joints
    img = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    q = np.zeros(len(joints) + 6, dtype=np.float32)
    q[joints.index(ROBOT.gripper_joint)] = opening
    q[len(joints) : len(joints) + 3] = (0.4, 0.1, z)
    policy.set_instruction(text="put the red block on the tray")
    add = None
    if bias_open:  # every action position's open gripper values win by far
        import torch

        add = torch.zeros(cfg.vocab_size)
        lo = policy.model.action_lo
        add[lo + torch.nonzero(policy.model.action_values > 0).flatten()] = 100.0
    hook = policy.model.llm.lm_head.register_forward_hook(
        lambda _module, _inputs, out: out if add is None else out + add
    )
    try:
        return policy.predict_chunk(Observation(img, img, q)).tokens[:, -1]
    finally:
        hook.remove()


def test_a_policy_with_the_check_keeps_the_jaws_shut_high_and_not_low(policy):
    values = policy.model.action_values.numpy()
    lo = policy.model.action_lo

    def opens(tokens):
        return values[tokens - lo] > 0

    free = gripper_tokens(policy, HOLDING, 0.2, bias_open=True)
    before = policy.model.set_release_below(LIMIT)
    try:
        assert before == 0.0
        high = gripper_tokens(policy, HOLDING, 0.2, bias_open=True)
        low = gripper_tokens(policy, HOLDING, 0.05, bias_open=True)
    finally:
        policy.model.set_release_below(before)
    assert opens(free).any()  # the test's bias opens them without the check
    assert not opens(high).any()
    assert opens(low).any()


@pytest.mark.parametrize("name", ["default", "vla"])
def test_the_shipped_checkpoints_let_go_only_low_and_carry_on_the_servo(name):
    config = json.loads((CHECKPOINTS / name / "config.json").read_text())
    assert 0.07 < config["release_below"] <= 0.15  # over the demonstrations' highest release
    assert config["held_gate"] > 0
