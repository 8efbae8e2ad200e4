"""The orchestrator's supervisor on real child processes: logs, crash restart, no orphans."""

import os
import sys
import time

from vlas_common.supervisor import NodeSpec, Supervisor
from vlas_common.testing import wait_for


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is not alive for our purposes.
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] != "Z"


def test_crashed_node_is_restarted_with_backoff_and_logs_are_kept(tmp_path):
    events = []
    crasher = NodeSpec(
        "crasher",
        (sys.executable, "-c", "print('up', flush=True); raise SystemExit(3)"),
        max_restarts=2,
        backoff_s=0.1,
    )
    sup = Supervisor([crasher], dict(os.environ), tmp_path, lambda *e: events.append(e), echo=False)
    sup.start_all()
    dead = []
    deadline = time.monotonic() + 10
    while not dead and time.monotonic() < deadline:
        dead = sup.poll()
        time.sleep(0.02)
    assert dead == ["crasher"]
    kinds = [e[1] for e in events]
    assert kinds.count("started") == 3 and kinds.count("crashed") == 2 and kinds[-1] == "down"
    delays = [e[2]["restart_in_s"] for e in events if e[1] == "crashed"]
    assert delays == [0.1, 0.2]
    wait_for(lambda: (tmp_path / "crasher.log").read_text().count("up") == 3, 5, "three logs")


def test_stop_all_leaves_no_process_even_for_children_that_ignore_sigint(tmp_path):
    stubborn = (
        "import signal, subprocess, sys, time\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    spec = NodeSpec("stubborn", (sys.executable, "-c", stubborn))
    sup = Supervisor([spec], dict(os.environ), tmp_path, echo=False)
    sup.start_all()
    wait_for(lambda: "ready" in (tmp_path / "stubborn.log").read_text(), 10, "the child to start")
    pid = sup.pids()[0]
    children = [int(p) for p in os.listdir("/proc") if p.isdigit() and _ppid(int(p)) == pid]
    assert children
    sup.stop_all(timeout_s=0.5)
    for p in [pid, *children]:
        wait_for(lambda p=p: not _alive(p), 5, f"process {p} to be gone")


def _ppid(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return -1
