"""Every inference check on the raw proprio (model/config.PROPRIO_CHECKS) needs the FK TCP in
the proprio and refuses a negative value; given one it accepts, the config keeps it."""

from __future__ import annotations

import pytest
from vlas_description.robots import load_robot
from vlas_policy.model.config import PROPRIO_CHECKS, VLASConfig

JOINTS = list(load_robot("ur5").joint_names)
VALUES = {"grasp_retry": True, "turn_release": 0.9, "stall_temperature": 1.0,
          "release_below": 0.1}  # fmt: skip


def test_every_check_is_tried_here():
    assert set(VALUES) == set(PROPRIO_CHECKS)


@pytest.mark.parametrize("name", PROPRIO_CHECKS)
def test_a_check_on_the_proprio_needs_the_tcp_and_refuses_a_negative_value(name):
    value = VALUES[name]
    with pytest.raises(ValueError, match=name):
        VLASConfig(proprio_joints=JOINTS, proprio_tcp=False, **{name: value})
    if not isinstance(value, bool):
        with pytest.raises(ValueError, match=name):
            VLASConfig(proprio_joints=JOINTS, **{name: -value})
    assert getattr(VLASConfig(proprio_joints=JOINTS, **{name: value}), name) == value
