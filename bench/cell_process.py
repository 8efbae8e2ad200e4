"""scripts/cell.py as a user starts it, for the benchmarks that measure the whole graph."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from vlas_common.supervisor import signal_group

ROOT = Path(__file__).resolve().parents[1]


class CellProcess:
    """Start the orchestrator in its own session; `wait_ready()`; `stop()` (SIGINT, then kill)."""

    def __init__(self, *args: str, echo: bool = True):
        self.t_start = time.monotonic()
        self.echo = echo
        self.proc = subprocess.Popen(
            [sys.executable, str(ROOT / "scripts/cell.py"), *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self) -> float | None:
        """Seconds from start to the "graph ready" line; None if the orchestrator gave up.
        Its output is drained from then on (a full pipe would stall every node's logging)."""
        for line in self.proc.stdout:
            if self.echo:
                print(line, end="", flush=True)
            if "graph ready" in line:
                threading.Thread(target=self._drain, daemon=True).start()
                return time.monotonic() - self.t_start
        return None

    def _drain(self) -> None:
        for _ in self.proc.stdout:
            pass

    def stop(self, timeout_s: float = 30.0) -> int:
        signal_group(self.proc, signal.SIGINT)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            signal_group(self.proc, signal.SIGKILL)
            self.proc.wait()
        return self.proc.returncode
