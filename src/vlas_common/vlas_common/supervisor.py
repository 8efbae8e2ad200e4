"""Process supervision for the cell orchestrator (scripts/cell.py), with no rclpy.

Each node runs as its own process group; its output is prefixed with its name, echoed and
kept in a log file; a crashed node is restarted with exponential backoff up to a limit;
`stop_all()` ends every group (SIGINT, then SIGKILL), so no process outlives the cell.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class NodeSpec:
    name: str  # label in logs
    command: tuple[str, ...]  # executable and arguments
    ready_topics: tuple[str, ...] = ()  # the node is ready once it publishes all of these
    restart: bool = True
    max_restarts: int = 5
    backoff_s: float = 1.0  # first restart delay; doubles each time, at most 30 s

    def __post_init__(self):
        if not self.command:
            raise ValueError(f"NodeSpec {self.name!r}: command is empty")
        if self.backoff_s <= 0:
            raise ValueError(f"NodeSpec {self.name!r}: backoff_s must be > 0, got {self.backoff_s}")


@dataclass
class _Running:
    spec: NodeSpec
    proc: subprocess.Popen
    started: float
    restarts: int = 0
    next_start: float | None = None  # set while waiting to restart
    pump: threading.Thread | None = None
    exits: list[int] = field(default_factory=list)


class Supervisor:
    def __init__(
        self,
        specs: list[NodeSpec],
        env: dict[str, str],
        log_dir: Path,
        on_event: Callable[[str, str, dict], None] | None = None,
        echo: bool = True,
    ):
        self.specs = specs
        self.env = env
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.on_event = on_event or (lambda name, event, info: None)
        self.echo = echo
        self.running: dict[str, _Running] = {}
        self._lock = threading.Lock()

    def _spawn(self, spec: NodeSpec) -> subprocess.Popen:
        return subprocess.Popen(
            list(spec.command),
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )

    def _pump(self, name: str, proc: subprocess.Popen) -> None:
        with open(self.log_dir / f"{name}.log", "ab") as log:
            for line in iter(proc.stdout.readline, b""):
                log.write(line)
                log.flush()
                if self.echo:
                    with self._lock:
                        sys.stdout.write(f"[{name}] {line.decode(errors='replace')}")
                        sys.stdout.flush()

    def _start(self, spec: NodeSpec, restarts: int = 0) -> None:
        (self.log_dir / f"{spec.name}.log").touch()
        proc = self._spawn(spec)
        run = _Running(spec, proc, time.monotonic(), restarts)
        run.pump = threading.Thread(target=self._pump, args=(spec.name, proc), daemon=True)
        run.pump.start()
        self.running[spec.name] = run
        self.on_event(spec.name, "started", {"pid": proc.pid, "restarts": restarts})

    def start_all(self) -> None:
        for spec in self.specs:
            self._start(spec)

    def poll(self) -> list[str]:
        """Check every node once: report crashes, restart when their backoff has passed.

        Returns the names of nodes that are down for good (restart disabled or exhausted).
        """
        now = time.monotonic()
        dead = []
        for name, run in list(self.running.items()):
            if run.next_start is not None:
                if now >= run.next_start:
                    self._start(run.spec, run.restarts)
                continue
            code = run.proc.poll()
            if code is None:
                continue
            run.exits.append(code)
            if not run.spec.restart or run.restarts >= run.spec.max_restarts:
                self.on_event(name, "down", {"exit_code": code, "restarts": run.restarts})
                dead.append(name)
                continue
            delay = min(30.0, run.spec.backoff_s * (2**run.restarts))
            run.restarts += 1
            run.next_start = now + delay
            self.on_event(
                name,
                "crashed",
                {"exit_code": code, "restart_in_s": delay, "restarts": run.restarts},
            )
        for name in dead:
            del self.running[name]
        return dead

    def pids(self) -> list[int]:
        return [r.proc.pid for r in self.running.values() if r.proc.poll() is None]

    def stop_all(self, timeout_s: float = 8.0) -> None:
        """SIGINT every process group, wait up to `timeout_s`, then SIGKILL what is left."""
        runs = list(self.running.values())
        for run in runs:
            signal_group(run.proc, signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        for run in runs:
            try:
                run.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for run in runs:
            signal_group(run.proc, signal.SIGKILL)
            run.proc.wait()
            if run.pump is not None:
                run.pump.join(timeout=2.0)
            self.on_event(run.spec.name, "stopped", {"exit_code": run.proc.returncode})
        self.running.clear()


def signal_group(proc: subprocess.Popen, sig: int) -> None:
    """Send `sig` to the process group `proc` leads (started with start_new_session); a group
    already gone is no error."""
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
