"""The process-level helpers: a private domain, an rclpy client, nothing left running."""

import pytest
from std_msgs.msg import String
from vlas_common.testing import RosClient, next_domain_id

from vlas_common import topics

pytestmark = pytest.mark.ros


def test_domain_ids_differ_between_tests():
    a, b = next_domain_id(), next_domain_id()
    assert a != b and 1 <= a <= 100 and 1 <= b <= 100


def test_two_clients_on_one_domain_talk_over_dds():
    domain = next_domain_id()
    sender, receiver = RosClient(domain, "sender"), RosClient(domain, "receiver")
    try:
        got = receiver.collect(topics.STATUS)
        pub = sender.node.create_publisher(String, topics.STATUS.name, 10)

        def sent_and_received():
            pub.publish(String(data='{"event": "ping"}'))
            sender.spin_once(0.01)
            return bool(got)

        receiver.wait_for(sent_and_received, 10.0, "a message across two rclpy contexts")
        assert got[0].data == '{"event": "ping"}'
    finally:
        sender.close()
        receiver.close()
