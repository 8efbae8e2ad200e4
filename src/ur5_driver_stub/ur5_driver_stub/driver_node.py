"""ur5_driver_stub: stands in for the Universal Robots ROS 2 driver.

    ros2 run ur5_driver_stub ur5_driver_stub --ros-args \
        --params-file share/ur5_driver_stub/config/ur5_driver_stub.yaml

/joint_cmd (by name) -> limits and watchdog (`ur5_driver_stub.driver.DriverStub`) ->
/forward_position_controller/commands (Float64MultiArray, UR joint order). Standalone, it
emulates the arm and publishes /joint_states; otherwise it reads /joint_states from the arm.
"""

from __future__ import annotations

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from vlas_common.params import declare_params
from vlas_common.qos import COMMAND_QOS, SENSOR_QOS
from vlas_common.ros import StatusPublisher, run_node

from ur5_driver_stub.driver import DriverParams, DriverStub
from vlas_common import topics


class DriverStubNode(Node):
    def __init__(self):
        super().__init__("ur5_driver_stub")
        self.params = declare_params(self, DriverParams)
        self.core = DriverStub(self.params)
        self.status = StatusPublisher(self)
        self.forward_pub = self.create_publisher(
            Float64MultiArray, topics.FORWARD_POSITION_COMMANDS.name, COMMAND_QOS
        )
        self.create_subscription(JointState, topics.JOINT_CMD.name, self.on_command, COMMAND_QOS)
        if self.params.standalone:
            self.state_pub = self.create_publisher(JointState, topics.JOINT_STATES.name, SENSOR_QOS)
        else:
            self.create_subscription(
                JointState, topics.JOINT_STATES.name, self.on_joint_state, SENSOR_QOS
            )
        self.period = 1.0 / self.params.state_rate_hz
        self.timer = self.create_timer(self.period, self.on_cycle)
        self.status("ready", standalone=self.params.standalone, watchdog_s=self.params.watchdog_s)

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_command(self, msg: JointState) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        verdict = self.core.command(msg.name, msg.position, msg.velocity, stamp, self.now_s())
        if verdict.accepted:
            self.forward_pub.publish(Float64MultiArray(data=verdict.forward))
        else:
            self.status(
                "command_rejected", "warn", reason=verdict.reason, rejected=self.core.rejected
            )

    def on_joint_state(self, msg: JointState) -> None:
        self.core.set_measured(list(msg.name), list(msg.position))

    def on_cycle(self) -> None:
        if self.core.check_watchdog(self.now_s()):
            self.status("watchdog_hold", "warn", watchdog_s=self.params.watchdog_s)
            self.forward_pub.publish(
                Float64MultiArray(data=self.core.target[: self.core.n_arm].tolist())
            )
        if self.params.standalone:
            q = self.core.emulate(self.period)
            msg = JointState()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.name = list(self.core.names)
            msg.position = q.tolist()
            self.state_pub.publish(msg)


def main(args=None):
    run_node(DriverStubNode, args)


if __name__ == "__main__":
    main()
