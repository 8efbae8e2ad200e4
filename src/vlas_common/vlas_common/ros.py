"""rclpy helpers every node uses: the shutdown idiom and the /vlas/status publisher."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import String

from vlas_common import topics
from vlas_common.qos import STATUS_QOS
from vlas_common.status import EventCounter, encode_event, make_event


class StatusPublisher:
    """Publishes events on /vlas/status and logs them on the node logger at the same level."""

    def __init__(self, node: Node):
        self._node = node
        self._pub = node.create_publisher(String, topics.STATUS.name, STATUS_QOS)
        self.counts = EventCounter()

    def __call__(self, event: str, level: str = "info", **details) -> dict:
        n = self.counts.bump(event)
        evt = make_event(self._node.get_name(), event, level, count=n, **details)
        text = encode_event(evt)
        log, line = self._node.get_logger(), f"{event}: {text}"
        # rclpy fixes a call site's severity on first use: one call site per level.
        if level == "error":
            log.error(line)
        elif level == "warn":
            log.warning(line)
        else:
            log.info(line)
        self._pub.publish(String(data=text))
        return evt


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> None:
    """Init, spin, and always clean up; Ctrl-C and external shutdown are a normal stop."""
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()
