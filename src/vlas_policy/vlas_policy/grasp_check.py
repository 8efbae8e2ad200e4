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


class JawsClosing:
    """Per chunk, from the raw proprio (the gripper opening, m, at `grip_at`; the TCP height,
    m, at `z_at`): are the jaws shut (opening below `open_above`, m), did they shut in
    this chunk, and did they come shut from below LOW_Z? What the grasp and turn checks
    (turn_check.py) both read."""

    def __init__(self, open_above: float, grip_at: int, z_at: int):
        self.open_above, self.grip_at, self.z_at = open_above, grip_at, z_at
        self.was_open, self.was_z = True, float("inf")
        self.opening, self.tcp_z = 0.0, float("inf")  # this chunk's
        self.just_shut = False
        self.closed_low = False  # the jaws came shut from below LOW_Z

    def __call__(self, proprio) -> bool:
        """Read this chunk's proprio; returns whether the jaws are shut."""
        self.opening, self.tcp_z = float(proprio[self.grip_at]), float(proprio[self.z_at])
        shut = self.opening < self.open_above
        self.just_shut = shut and self.was_open
        if not shut:
            self.closed_low = False
        elif self.just_shut:
            self.closed_low = self.was_z < LOW_Z
        self.was_open, self.was_z = not shut, self.tcp_z
        return shut


class GraspCheck:
    """Per chunk, from the raw proprio (JawsClosing's `grip_at`, `z_at`): open the jaws now?
    The jaws count as open above `open_above` (m) and as empty at or below `empty_below`."""

    def __init__(self, open_above: float, empty_below: float, grip_at: int, z_at: int):
        self.jaws = JawsClosing(open_above, grip_at, z_at)
        self.empty_below = empty_below

    def __call__(self, proprio) -> bool:
        self.jaws(proprio)
        jaws = self.jaws
        return jaws.closed_low and jaws.opening <= self.empty_below and jaws.tcp_z >= RISEN_Z
