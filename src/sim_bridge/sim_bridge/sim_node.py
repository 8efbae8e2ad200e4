"""sim_node: the pybullet cell on ROS 2 topics (see README.md for the full interface).

Physics runs in real time on a steady wall-clock timer (the node is the /clock source, so its
own loop must not wait on sim time); every stamp it publishes is sim time. A machine too slow
for real time makes it run slower (each tick steps at most `max_catch_up_s`); the nodes that
drive it then follow /clock (use_sim_time), as scripts/cell.py starts them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from vlas_common.params import declare_params, param
from vlas_common.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS
from vlas_common.ros import StatusPublisher, run_node

from sim_bridge.cell import SimCell
from sim_bridge.commands import CommandRejected, merge_joint_command
from sim_bridge.pacing import steps_due
from sim_bridge.tasks import FAMILIES, Task, TaskSamplingError
from vlas_common import topics

RESET_SERVICE = "/vlas/sim/reset"
SUCCESS_SERVICE = "/vlas/sim/task_success"


@dataclass(frozen=True)
class SimParams:
    robot: str = param("ur5", "robot model: ur5 or panda")
    gui: bool = param(False, "open the pybullet GUI instead of DIRECT mode")
    seed: int = param(0, "scene seed used by /vlas/sim/reset")
    task: str = param("", f"task family sampled on reset, one of {FAMILIES}, or '' for none")
    physics_rate_hz: float = param(240.0, "physics steps per simulated second")
    control_rate_hz: float = param(120.0, "wall-clock ticks per second that advance physics")
    camera_rate_hz: float = param(10.0, "images per second on each camera topic")
    camera_width: int = param(128, "image width, px")
    camera_height: int = param(128, "image height, px")
    joint_state_rate_hz: float = param(50.0, "/joint_states messages per second")
    scene_state_rate_hz: float = param(2.0, "/vlas/scene_state messages per second")
    max_catch_up_s: float = param(
        0.025,
        "most sim time one tick steps (a few ticks' worth): a machine too slow for real time "
        "runs the sim slower, on an even /clock, rather than in bursts the commands cannot steer",
    )

    def __post_init__(self):
        if self.task and self.task not in FAMILIES:
            raise ValueError(f"task must be one of {FAMILIES} or '', got {self.task!r}")
        for name in ("physics_rate_hz", "control_rate_hz", "camera_rate_hz", "joint_state_rate_hz",
                     "max_catch_up_s"):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.camera_width < 16 or self.camera_height < 16:
            raise ValueError(
                f"camera size must be >= 16 px, got {self.camera_width}x{self.camera_height}"
            )


class _Every:
    """True once per `period` of sim time."""

    def __init__(self, rate_hz: float):
        self.period = 1.0 / rate_hz
        self.next = 0.0

    def due(self, now: float) -> bool:
        if now + 1e-9 < self.next:
            return False
        self.next = max(self.next + self.period, now)
        return True


class SimNode(Node):
    def __init__(self):
        super().__init__("sim_node")
        self.params = declare_params(self, SimParams)
        p = self.params
        self.status = StatusPublisher(self)
        self.cell = SimCell(
            p.robot,
            camera_size=(p.camera_width, p.camera_height),
            gui=p.gui,
            physics_hz=p.physics_rate_hz,
        )
        self.world = self.cell.world
        self.robot = self.cell.robot
        self.pub_joints = self.create_publisher(JointState, topics.JOINT_STATES.name, SENSOR_QOS)
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK.name, 10)
        self.pub_images = {
            "static": self.create_publisher(Image, topics.CAMERA_STATIC.name, SENSOR_QOS),
            "gripper": self.create_publisher(Image, topics.CAMERA_GRIPPER.name, SENSOR_QOS),
        }
        self.pub_infos = {
            "static": self.create_publisher(CameraInfo, topics.CAMERA_STATIC_INFO.name, SENSOR_QOS),
            "gripper": self.create_publisher(
                CameraInfo, topics.CAMERA_GRIPPER_INFO.name, SENSOR_QOS
            ),
        }
        self.pub_scene = self.create_publisher(String, topics.SCENE_STATE.name, LATCHED_QOS)
        self.create_subscription(JointState, topics.JOINT_CMD.name, self.on_joint_cmd, COMMAND_QOS)
        self.create_subscription(
            String, topics.SIM_RESET_REQUEST.name, self.on_reset_request, COMMAND_QOS
        )
        self.create_service(Trigger, RESET_SERVICE, self.on_reset_service)
        self.create_service(Trigger, SUCCESS_SERVICE, self.on_success_service)
        self.targets = self.world.joint_positions()
        self.resets = 0  # on /vlas/scene_state: a client tells a new scene from a moved one
        self.reset(p.seed, p.task)
        self._cam_timer = _Every(p.camera_rate_hz)
        self._joint_timer = _Every(p.joint_state_rate_hz)
        self._scene_timer = _Every(p.scene_state_rate_hz)
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._wall_start = self._wall.now().nanoseconds * 1e-9
        self._sim_start = self.world.time
        self.create_timer(1.0 / p.control_rate_hz, self.tick, clock=self._wall)
        self.status("sim_ready", robot=p.robot, seed=p.seed, task=p.task)

    # --- reset and tasks ----------------------------------------------------------------
    def reset(self, seed: int, task: str | dict | None) -> Task | None:
        """New scene and task; the robot goes home and holds there."""
        if isinstance(task, dict):
            result = self.cell.reset(seed, task=Task.from_dict(task))
        else:
            result = self.cell.reset(seed, family=task or None)
        self.targets = self.world.joint_positions()
        self.targets[-1] = self.robot.gripper_open
        self.world.set_joint_targets(self.targets[:-1], self.targets[-1])
        self.resets += 1
        self.publish_scene()
        return result

    def _reset_and_report(self, seed, task) -> tuple[bool, str]:
        try:
            result = self.reset(int(seed), task)
        except (ValueError, TypeError, KeyError, TaskSamplingError) as exc:
            self.status("reset_rejected", "warn", reason=str(exc), seed=seed, task=task)
            return False, str(exc)
        info = {"seed": int(seed), "task": None if result is None else result.to_dict()}
        self.status("sim_reset", **info)
        return True, json.dumps(info)

    def on_reset_service(self, request, response):
        seed = self.get_parameter("seed").value
        task = self.get_parameter("task").value
        response.success, response.message = self._reset_and_report(seed, task)
        return response

    def on_reset_request(self, msg: String) -> None:
        try:
            req = json.loads(msg.data)
            if not isinstance(req, dict):
                raise ValueError("reset request must be a JSON object")
        except ValueError as exc:
            self.status("reset_rejected", "warn", reason=f"bad JSON: {exc}")
            return
        self._reset_and_report(req.get("seed", self.params.seed), req.get("task", ""))

    def on_success_service(self, request, response):
        state = self.cell.state()
        response.success = bool(state["success"])
        response.message = json.dumps(
            {"success": state["success"], "stage": state["stage"], "task": state["task"]}
        )
        return response

    # --- commands -----------------------------------------------------------------------
    def on_joint_cmd(self, msg: JointState) -> None:
        try:
            target = merge_joint_command(
                self.robot, list(msg.name), list(msg.position), list(msg.velocity), self.targets
            )
        except CommandRejected as exc:
            self.status("joint_cmd_rejected", "warn", reason=exc.reason, detail=exc.detail)
            return
        self.targets = target
        self.world.set_joint_targets(target[:-1], target[-1])

    # --- the loop -----------------------------------------------------------------------
    def tick(self) -> None:
        wall = self._wall.now().nanoseconds * 1e-9 - self._wall_start
        behind = wall - (self.world.time - self._sim_start)
        dt = 1.0 / self.params.physics_rate_hz
        n, dropped = steps_due(behind, dt, self.params.max_catch_up_s)
        if n > 0:
            self.world.step(n)
        self._sim_start -= dropped  # forgotten: the sim runs on from here, slower than the wall
        now = self.world.time
        stamp = _stamp(now)
        self.pub_clock.publish(ClockMsg(clock=stamp))
        if self._joint_timer.due(now):
            self.publish_joints(stamp)
        if self._cam_timer.due(now):
            self.publish_cameras(stamp)
        if self._scene_timer.due(now):
            self.publish_scene()

    def publish_joints(self, stamp) -> None:
        msg = JointState()
        msg.header.stamp = stamp
        msg.header.frame_id = self.robot.base_link
        msg.name = list(self.robot.joint_names)
        msg.position = self.world.joint_positions().tolist()
        msg.velocity = self.world.joint_velocities().tolist()
        self.pub_joints.publish(msg)

    def publish_cameras(self, stamp) -> None:
        w, h = self.world.camera_size
        for cam in ("static", "gripper"):
            frame = "static_camera" if cam == "static" else self.robot.camera_link
            rgb = self.world.render(cam)
            img = Image()
            img.header.stamp = stamp
            img.header.frame_id = frame
            img.height, img.width = h, w
            img.encoding = "rgb8"
            img.step = 3 * w
            img.data = rgb.tobytes()
            self.pub_images[cam].publish(img)
            self.pub_infos[cam].publish(
                _camera_info(self.world.camera_intrinsics(cam), w, h, stamp, frame)
            )

    def publish_scene(self) -> None:
        self.pub_scene.publish(
            String(data=json.dumps({**self.cell.state(), "resets": self.resets}))
        )

    def close(self) -> None:
        self.cell.close()


def _stamp(t: float):
    from builtin_interfaces.msg import Time

    sec = int(t)
    return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


def _camera_info(intrinsics, width: int, height: int, stamp, frame: str) -> CameraInfo:
    fx, fy, cx, cy = intrinsics
    info = CameraInfo()
    info.header.stamp = stamp
    info.header.frame_id = frame
    info.width, info.height = width, height
    info.distortion_model = "plumb_bob"
    info.d = [0.0] * 5
    info.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def main(args=None) -> None:
    run_node(SimNode, args)


if __name__ == "__main__":
    main()
