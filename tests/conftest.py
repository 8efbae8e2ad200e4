"""Shared fixtures: a private ROS graph per test, an independent rclpy client on it."""

from __future__ import annotations

import pytest
from vlas_common.testing import RosClient, RosGraph


@pytest.fixture
def ros_graph(tmp_path):
    graph = RosGraph(log_dir=str(tmp_path))
    try:
        yield graph
    finally:
        graph.close()


@pytest.fixture
def ros_client(ros_graph):
    client = RosClient(ros_graph.domain_id)
    try:
        yield client
    finally:
        client.close()
