"""Process-level test helpers: start installed node executables as real processes on a
private ROS_DOMAIN_ID, read their topics from an in-test rclpy client, and leave nothing
running. Used by every package's ROS tests (tests/conftest.py wraps it in fixtures).
"""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from vlas_common.supervisor import signal_group

_domain_counter = itertools.count()
DEFAULT_WAIT_S = 20.0


def next_domain_id() -> int:
    """A ROS_DOMAIN_ID in 1..100 not used by an earlier test of this run."""
    return 1 + (os.getpid() * 7 + next(_domain_counter)) % 100


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str, spin=None) -> None:
    """Poll `predicate` (spinning `spin()` between polls) until true or fail naming `what`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if spin is not None:
            spin()
        if predicate():
            return
        time.sleep(0.01 if spin is not None else 0.05)
    raise TimeoutError(f"timed out after {timeout_s:.1f} s waiting for {what}")


def find_executable(package: str, executable: str) -> str:
    """install/<pkg>/lib/<pkg>/<exe>, where `ros2 run` looks; else the PATH."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if not prefix:
            continue
        candidate = Path(prefix) / "lib" / package / executable
        if candidate.exists():
            return str(candidate)
    found = shutil.which(executable)
    if found:
        return found
    raise FileNotFoundError(
        f"{package}/{executable} not found under AMENT_PREFIX_PATH; run `make build` "
        "and `source env.sh`"
    )


class NodeProcess:
    """One node executable running in its own process group, output kept in a log file."""

    def __init__(self, package: str, executable: str, args: list[str], env: dict, log_dir: Path):
        self.name = f"{package}/{executable}"
        self.log_path = log_dir / f"{package}.{executable}.{os.getpid()}.{time.time_ns()}.log"
        self._log = open(self.log_path, "wb")
        cmd = [find_executable(package, executable), *args]
        self.proc = subprocess.Popen(
            cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True
        )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGINT, then SIGKILL to the whole process group after `timeout_s`."""
        if self.proc.poll() is None:
            signal_group(self.proc, signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                pass
        signal_group(self.proc, signal.SIGKILL)
        self.proc.wait()
        self._log.close()
        return self.proc.returncode


class RosGraph:
    """Nodes started for one test on one domain id; `close()` stops them all."""

    def __init__(self, domain_id: int | None = None, log_dir: str | None = None):
        self.domain_id = next_domain_id() if domain_id is None else domain_id
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix="vlas_test_"))
        self.env = dict(os.environ)
        self.env["ROS_DOMAIN_ID"] = str(self.domain_id)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env["PYTHONUNBUFFERED"] = "1"
        self.nodes: list[NodeProcess] = []

    def start(self, package: str, executable: str, *args: str, params: dict | None = None):
        ros_args = list(args)
        if params:
            ros_args += ["--ros-args"] + [
                x for k, v in params.items() for x in ("-p", f"{k}:={_param_text(v)}")
            ]
        node = NodeProcess(package, executable, ros_args, self.env, self.log_dir)
        self.nodes.append(node)
        return node

    def logs(self) -> str:
        return "\n".join(f"===== {n.name}\n{n.log()}" for n in self.nodes)

    def close(self) -> None:
        for node in reversed(self.nodes):
            node.stop()
        self.nodes.clear()


def _param_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ",".join(_param_text(v) for v in value) + "]"
    return str(value)


class RosClient:
    """An independent in-test rclpy participant on the graph's domain (its own context)."""

    def __init__(self, domain_id: int, name: str = "test_client"):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        os.environ["ROS_DOMAIN_ID"] = str(domain_id)
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_once(self, timeout_s: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin_once(0.02)

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        wait_for(predicate, timeout_s, what, spin=lambda: self.spin_once(0.02))

    def collect(self, topic, qos=10) -> list:
        """Subscribe to a `vlas_common.topics.Topic` and return the list it fills."""
        received: list = []
        self.node.create_subscription(topic.msg_class(), topic.name, received.append, qos)
        return received

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
