"""A release told from the height: jaws shut on an object high over the table stay shut.

Traced on validation carries (place_tray, place_region, preference; 33 episodes), 12 of the
25 failures opened the jaws on a held object, 9 of them 0.10 to 0.34 m up, one mid-carry
23 cm short of the region it read. The object falls, a cup tips over, and the stage fails
"dropped" (src/vlas_policy/EXPERIMENTS.md, *Release height and the carry's gate*). The
demonstrations let go just above the support, at most 0.07 m TCP height (a cup onto the
tray: sim_bridge.expert's release point). While the jaws hold something (their opening
between the robot's empty opening and its open one) and the TCP is at or above the limit
(VLASConfig.release_below), the chunk's gripper tokens are the best shut one. Alone, the
arm then holds the object where it stopped; with the carry's servo opened
(VLASConfig.held_gate) it goes on to the release point and lowers it there.
Plain Python on the proprio (/joint_states and the FK TCP).
"""

from __future__ import annotations


class ReleaseCheck:
    """Per chunk, from the raw proprio (the gripper opening, m, at `grip_at`; the TCP height,
    m, at `z_at`): keep the jaws shut now? The jaws hold something between `empty_below` and
    `open_above` (m); `limit` is the TCP height (m) at and above which they may not open."""

    def __init__(self, open_above: float, empty_below: float, limit: float, grip_at: int,
                 z_at: int):  # fmt: skip
        self.open_above, self.empty_below, self.limit = open_above, empty_below, limit
        self.grip_at, self.z_at = grip_at, z_at

    def __call__(self, proprio) -> bool:
        opening, z = float(proprio[self.grip_at]), float(proprio[self.z_at])
        return self.empty_below < opening < self.open_above and z >= self.limit
