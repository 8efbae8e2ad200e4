"""A missed grasp told from the jaws: closed near the table on nothing, then lifted.

Traced on unseen lift episodes, the arm that closes its jaws beside the object (or on the
wrong place) lifts them empty and waits there with them shut: the policy reads closed jaws
as an object held, and holds until the step cap or its own stop (src/vlas_policy/EXPERIMENTS.md,
*Why episodes fail, the grasp jump and the grasp retry*). A real gripper's opening tells a missed grasp, as a cell's grasp check
does: the jaws came shut from low (at most LOW_Z above the table) and stopped at or below
the robot's empty opening (RobotDescription.jaws_empty_below), and the TCP has since risen
to RISEN_Z. Then the chunk opens them, and the next one approaches again. A push closes
its jaws high, at home, before it goes down, so it is never taken for a missed grasp.
Plain Python on the proprio (/joint_states and the FK TCP), one instruction's state.
"""

from __future__ import annotations

LOW_Z = 0.08  # m, TCP: jaws that came shut below this were grasping
RISEN_Z = 0.08  # m, TCP: empty jaws lifted to this are a missed grasp


class GraspCheck:
    """Per chunk, from the raw proprio (the gripper opening, m, at `grip_at`; the TCP height,
    m, at `z_at`): open the jaws now? The jaws count as open above `open_above` (m) and as
    empty at or below `empty_below`."""

    def __init__(self, open_above: float, empty_below: float, grip_at: int, z_at: int):
        self.open_above, self.empty_below = open_above, empty_below
        self.grip_at, self.z_at = grip_at, z_at
        self.was_open, self.was_z = True, float("inf")
        self.closed_low = False  # the jaws came shut from below LOW_Z

    def __call__(self, proprio) -> bool:
        opening, tcp_z = float(proprio[self.grip_at]), float(proprio[self.z_at])
        shut = opening < self.open_above
        if not shut:
            self.closed_low = False
        elif self.was_open:
            self.closed_low = self.was_z < LOW_Z
        self.was_open, self.was_z = not shut, tcp_z
        return self.closed_low and opening <= self.empty_below and tcp_z >= RISEN_Z
