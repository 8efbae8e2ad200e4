"""detokenizer_node: /vlas/action_tokens chunks -> jerk-limited /joint_cmd at the control rate.

    ros2 run vlas_policy detokenizer_node --ros-args \
        --params-file share/vlas_policy/config/detokenizer_ur5.yaml

A thin wrapper around `vlas_policy.detokenizer.Detokenizer` (no torch). A new instruction on
/speech_cmd or /text_cmd flushes the queue and stops the arm; the next chunk starts from the
measured pose.
"""

from __future__ import annotations

import os

import numpy as np
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import JointState
from vlas_common.params import declare_params
from vlas_common.qos import COMMAND_QOS, SENSOR_QOS, SPEECH_QOS
from vlas_common.ros import StatusPublisher, run_node

from vlas_common import topics
from vlas_policy.detokenizer import Detokenizer, DetokenizerParams


class DetokenizerNode(Node):
    def __init__(self):
        super().__init__("detokenizer_node")
        self.params = declare_params(self, DetokenizerParams)
        self.core = Detokenizer(self.params)
        self.status = StatusPublisher(self)
        self.cmd_pub = self.create_publisher(JointState, topics.JOINT_CMD.name, COMMAND_QOS)
        self.create_subscription(
            topics.ACTION_TOKENS.msg_class(), topics.ACTION_TOKENS.name, self.on_tokens, COMMAND_QOS
        )
        self.create_subscription(
            JointState, topics.JOINT_STATES.name, self.on_joint_state, SENSOR_QOS
        )
        self.create_subscription(
            topics.TEXT_CMD.msg_class(), topics.TEXT_CMD.name, self.on_instruction, COMMAND_QOS
        )
        self.create_subscription(
            topics.SPEECH_CMD.msg_class(), topics.SPEECH_CMD.name, self.on_instruction, SPEECH_QOS
        )
        self.timer = self.create_timer(1.0 / self.params.control_rate_hz, self.on_control_cycle)
        if self.params.realtime_priority:
            self._set_realtime(self.params.realtime_priority)
        self.status(
            "ready",
            robot=self.params.robot,
            control_rate_hz=self.params.control_rate_hz,
            action_rate_hz=self.params.action_rate_hz,
            vocab_size=self.params.vocab_size,
        )

    def _set_realtime(self, priority: int) -> None:
        """Run this (the executor's) thread under SCHED_FIFO, as robot drivers run their loop."""
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (PermissionError, OSError) as err:
            self.status("realtime_priority_denied", "warn", priority=priority, reason=str(err))

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_tokens(self, msg) -> None:
        dims = [d.size for d in msg.layout.dim]
        if msg.layout.data_offset:
            self.status("chunk_rejected", "warn", reason="layout.data_offset must be 0")
            return
        if self.core.submit_chunk(np.asarray(msg.data, dtype=np.int64), dims, self.now_s()):
            self.status("chunk_accepted", steps=len(self.core.queue))
        self._publish_events()

    def on_joint_state(self, msg: JointState) -> None:
        stamp = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        self.core.set_joint_state(list(msg.name), list(msg.position), stamp or None)

    def on_instruction(self, _msg) -> None:
        self.core.reset("new instruction")
        self._publish_events()

    def on_control_cycle(self) -> None:
        cmd = self.core.tick(self.now_s())
        if cmd is not None:
            msg = JointState()
            # The time this sample of the trajectory is for (within half a cycle of now).
            msg.header.stamp = Time(nanoseconds=round(self.core.command_time * 1e9)).to_msg()
            msg.name = list(self.core.joint_names)
            msg.position = cmd.position.tolist()
            msg.velocity = cmd.velocity.tolist()
            self.cmd_pub.publish(msg)
        self._publish_events()

    def _publish_events(self) -> None:
        for event in self.core.drain_events():
            self.status(event.name, event.level, **event.details, counts=dict(self.core.counts))


def main(args=None):
    run_node(DetokenizerNode, args)


if __name__ == "__main__":
    main()
