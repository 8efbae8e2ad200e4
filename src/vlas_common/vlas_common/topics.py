"""The topic contract of the VLAS cell: one place for every topic name and message type.

Other stacks rely on these names (README, "Topics"); nodes import them instead of
spelling strings, and remap with `--ros-args -r old:=new` when a deployment needs to.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass


@dataclass(frozen=True)
class Topic:
    name: str
    type_name: str  # "pkg/msg/Type"
    meaning: str

    def msg_class(self):
        """Import the message class lazily, so plain modules can read names without rclpy."""
        pkg, _, cls = self.type_name.split("/")
        return getattr(importlib.import_module(f"{pkg}.msg"), cls)


SPEECH_CMD = Topic(
    "/speech_cmd",
    "std_msgs/msg/UInt8MultiArray",
    "one utterance as a whole encoded audio file (WAV PCM, FLAC or OGG)",
)
TEXT_CMD = Topic("/text_cmd", "std_msgs/msg/String", "a text instruction")
CONTEXT = Topic(
    "/vlas/context",
    "std_msgs/msg/String",
    "JSON {clip_id, speaker, score, knowledge, latency_s}: Voice RAG result for one clip",
)
ACTION_TOKENS = Topic(
    "/vlas/action_tokens",
    "std_msgs/msg/Int32MultiArray",
    "one chunk of r steps x 7 action token ids, layout [r, 7]",
)
JOINT_CMD = Topic(
    "/joint_cmd", "sensor_msgs/msg/JointState", "jerk-limited joint targets, arm plus gripper"
)
JOINT_STATES = Topic("/joint_states", "sensor_msgs/msg/JointState", "measured joints")
CAMERA_STATIC = Topic("/camera/static/image_raw", "sensor_msgs/msg/Image", "static view, rgb8")
CAMERA_STATIC_INFO = Topic(
    "/camera/static/camera_info", "sensor_msgs/msg/CameraInfo", "static view intrinsics"
)
CAMERA_GRIPPER = Topic("/camera/gripper/image_raw", "sensor_msgs/msg/Image", "wrist view, rgb8")
CAMERA_GRIPPER_INFO = Topic(
    "/camera/gripper/camera_info", "sensor_msgs/msg/CameraInfo", "wrist view intrinsics"
)
CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock", "simulation time")
FORWARD_POSITION_COMMANDS = Topic(
    "/forward_position_controller/commands",
    "std_msgs/msg/Float64MultiArray",
    "UR joint positions in driver order, as the UR driver's forward position controller takes",
)
STATUS = Topic("/vlas/status", "std_msgs/msg/String", "JSON events and errors of every node")
SCENE_STATE = Topic(
    "/vlas/scene_state", "std_msgs/msg/String", "JSON ground-truth object poses and task state"
)
SIM_RESET_REQUEST = Topic(
    "/vlas/sim/reset_request",
    "std_msgs/msg/String",
    'JSON {"seed": int, "task": family name or task dict}: new scene and task in sim_node',
)
VOICE_ENROLL = Topic(
    "/voice_rag/enroll",
    "std_msgs/msg/UInt8MultiArray",
    "one enrollment clip (encoded audio file); speaker name in layout.dim[0].label",
)
VOICE_KNOWLEDGE = Topic(
    "/voice_rag/knowledge",
    "std_msgs/msg/String",
    'JSON {"speaker", "knowledge": {ownership, preferences, notes}, "replace"}',
)

ALL_TOPICS = (
    SPEECH_CMD,
    TEXT_CMD,
    CONTEXT,
    ACTION_TOKENS,
    JOINT_CMD,
    JOINT_STATES,
    CAMERA_STATIC,
    CAMERA_STATIC_INFO,
    CAMERA_GRIPPER,
    CAMERA_GRIPPER_INFO,
    CLOCK,
    FORWARD_POSITION_COMMANDS,
    STATUS,
    SCENE_STATE,
    SIM_RESET_REQUEST,
    VOICE_ENROLL,
    VOICE_KNOWLEDGE,
)
