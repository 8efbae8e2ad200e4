"""Joint command validation: anything wrong is rejected whole, with a reason."""

import numpy as np
import pytest
from sim_bridge.commands import CommandRejected, merge_joint_command
from vlas_description.robots import load_robot

UR5 = load_robot("ur5")
CURRENT = np.append(UR5.home, 0.04)


def merge(names, positions, velocities=()):
    return merge_joint_command(UR5, names, positions, list(velocities), CURRENT)


def test_a_partial_command_keeps_the_other_targets():
    out = merge(["elbow_joint", "gripper_finger_joint"], [1.0, 0.01])
    expected = CURRENT.copy()
    expected[2], expected[6] = 1.0, 0.01
    assert np.allclose(out, expected)


@pytest.mark.parametrize(
    "names, positions, velocities, reason",
    [
        ([], [], [], "empty_command"),
        (["elbow_joint"], [0.1, 0.2], [], "length_mismatch"),
        (["elbow_joint"], [0.1], [0.0, 0.0], "length_mismatch"),
        (["shoulder_pan"], [0.1], [], "unknown_joint"),
        (["elbow_joint", "elbow_joint"], [0.1, 0.2], [], "duplicate_joint"),
        (["elbow_joint"], [float("nan")], [], "non_finite"),
        (["elbow_joint"], [0.1], [float("inf")], "non_finite"),
        (["elbow_joint"], [3.2], [], "out_of_limits"),
        (["gripper_finger_joint"], [0.05], [], "out_of_limits"),
    ],
)
def test_bad_commands_are_rejected_with_a_reason(names, positions, velocities, reason):
    with pytest.raises(CommandRejected) as err:
        merge(names, positions, velocities)
    assert err.value.reason == reason
