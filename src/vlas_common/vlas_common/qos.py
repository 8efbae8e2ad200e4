"""Named QoS profiles: sensor streams best effort, commands and events reliable."""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

# Camera images, joint states: newest wins, a dropped frame is fine.
SENSOR_QOS = qos_profile_sensor_data
# Commands (/joint_cmd, /vlas/action_tokens, /text_cmd): every message matters.
COMMAND_QOS = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
# Whole utterances are large and rare: keep a few, reliable.
SPEECH_QOS = QoSProfile(
    depth=4, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
# /vlas/status: a late subscriber still sees the recent events.
STATUS_QOS = QoSProfile(
    depth=50,
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    durability=DurabilityPolicy.VOLATILE,
)
# Slow-changing state a late joiner needs (scene state, context).
LATCHED_QOS = QoSProfile(
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
