"""A stalled arm told from the proprio: it has stood still for chunks in a row, mid-task.

Traced on unseen tray and region episodes, 7 of 21 failures ended with the arm standing
still for 2 to 17 chunks, hovering over an object with open jaws or holding one above its
place, until the step cap or the learned stop; none of the 3 successes stood still so
(src/vlas_policy/EXPERIMENTS.md, *Stall escape*). A greedy policy that reads one observation
per chunk and sees the same one again repeats its chunk: a fixed point it cannot leave by
itself. A still arm is what the check tells (no memory of the task is needed); the policy
then samples that chunk's tokens at VLASConfig.stall_temperature instead of taking the most
likely ones, and the next observation is another one. Standing still is the TCP's place, the
tool's yaw and the jaws' opening all unchanged: a turn keeps the TCP where it is while the
wrist turns, a grasp while the jaws close. Plain Python on the proprio (the gripper opening
and the FK TCP), one instruction's state.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from vlas_description.pose import wrap_angle

STILL_M = 0.005  # m: a TCP that stayed within this of where it was stood still
STILL_RAD = 0.05  # rad: and the tool's yaw within this
STILL_JAWS_M = 0.002  # m: and the jaws' opening within this
STILL_CHUNKS = 2  # chunks in a row it must stand still before a chunk is sampled


class StallCheck:
    """Per chunk, from the raw proprio (the gripper opening, m, at `grip_at`; the FK TCP's
    x, y, z, m, from `tcp_at`; its yaw, rad, at `yaw_at`): have the TCP, its yaw and the jaws
    stayed where they were (STILL_M, STILL_RAD, STILL_JAWS_M) over the last `chunks` chunks?"""

    def __init__(self, grip_at: int, tcp_at: int, yaw_at: int, chunks: int = STILL_CHUNKS):
        self.grip_at, self.tcp_at, self.yaw_at = grip_at, tcp_at, yaw_at
        self.seen: deque[tuple[np.ndarray, float, float]] = deque(maxlen=chunks)

    def __call__(self, proprio) -> bool:
        tcp = np.asarray(proprio[self.tcp_at : self.tcp_at + 3], dtype=np.float64)
        yaw, opening = float(proprio[self.yaw_at]), float(proprio[self.grip_at])
        still = len(self.seen) == self.seen.maxlen and all(
            np.linalg.norm(tcp - at) < STILL_M and abs(wrap_angle(yaw - turned)) < STILL_RAD
            and abs(opening - jaws) < STILL_JAWS_M
            for at, turned, jaws in self.seen
        )  # fmt: skip
        self.seen.append((tcp, yaw, opening))
        return still
