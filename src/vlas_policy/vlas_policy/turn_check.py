"""A turn told from the wrist: jaws shut on an object near the table, turned as far as the
demonstrations turn, are opened.

Traced on the benchmark's rotate episodes, the arm that grasped its block and turned it far
enough went on turning it, to 2.8 rad, and never let go: the block stays in the jaws, so the
stage never ends (src/vlas_policy/EXPERIMENTS.md, *Turn release*). The policy reads one
observation per chunk and has no memory, and a block turned by a quarter turn looks as it
did, so how far it has turned since the grasp cannot be seen; the wrist's yaw at the grasp
can be kept, as a cell keeps its own joint positions. Once the tool has turned the limit
(VLASConfig.turn_release: the turn the demonstrations end with a release, the scripted
expert's sim_bridge.expert.ROTATE_BY) from its yaw when the jaws came shut below
grasp_check.LOW_Z, and is still below it, the chunk opens them. A carry keeps the tool's yaw
and moves at the carry height. Plain Python on the proprio (/joint_states and the FK TCP),
one instruction's state.
"""

from __future__ import annotations

from vlas_description.pose import wrap_angle

from vlas_policy.grasp_check import LOW_Z, JawsClosing


class TurnCheck:
    """Per chunk, from the raw proprio (JawsClosing's `grip_at`, `z_at`; the TCP's yaw, rad,
    at `yaw_at`): open the jaws now, turned `limit` (rad) since they closed? The jaws count as
    open above `open_above` (m)."""

    def __init__(self, open_above: float, limit: float, grip_at: int, z_at: int, yaw_at: int):
        self.jaws = JawsClosing(open_above, grip_at, z_at)
        self.limit, self.yaw_at = limit, yaw_at
        self.yaw0: float | None = None  # the tool's yaw when the jaws came shut low

    def __call__(self, proprio) -> bool:
        shut, yaw = self.jaws(proprio), float(proprio[self.yaw_at])
        if not shut:
            self.yaw0 = None
        elif self.jaws.just_shut:
            self.yaw0 = yaw if self.jaws.closed_low else None
        if self.yaw0 is None or self.jaws.tcp_z >= LOW_Z:
            return False
        return abs(wrap_angle(yaw - self.yaw0)) >= self.limit
