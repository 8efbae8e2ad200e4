"""The whole cell end to end, every node a real process, driven by an independent client.

A person's WAV on /speech_cmd starts their personal task with their knowledge and drives
the arm (the client echoes /joint_cmd) until the task ends, and the sim answers whether it
was done; a stranger saying the same words gets no personal knowledge. Then the
orchestrator: it brings the graph up, restarts a killed node and leaves no process behind.

voice_rag_node runs at threshold -0.3 here, as in its own process test: these tests check
the plumbing; the shipped threshold's accept and reject rates are bench/bench_voice_id.py's.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sim_bridge.tasks import canonical_knowledge
from vlas_common.qos import COMMAND_QOS, SPEECH_QOS
from vlas_common.supervisor import signal_group
from vlas_speech.voices import Voice, synthesize

from vlas_common import topics

ROOT = Path(__file__).resolve().parents[1]
SEED = 11
TASK_TIMEOUT_S = 30.0  # policy_node task_timeout_s here
ALICE = Voice.from_key("en-us+f2:p65:s160")
STRANGER = Voice.from_key("en-gb-scotland+m4:p45:s180")
pytestmark = pytest.mark.slow


def _enroll(db: Path, name: str, voice_key: str) -> None:
    subprocess.run(
        [sys.executable, "-m", "voice_rag.cli", "--db", str(db), "enroll", name,
         "--voice", voice_key, "--n", "10"],
        check=True, capture_output=True,
    )  # fmt: skip


@pytest.fixture
def cell(ros_graph, ros_client, tmp_path):
    """sim_node, detokenizer_node, voice_rag_node and policy_node with their params files,
    a profile store holding alice; yields (client helpers, alice's voice, stranger's voice)."""
    db = tmp_path / "profiles.db"
    _enroll(db, "alice", ALICE.key)
    share = Path(os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)[0]).parent
    cfg = lambda pkg, f: ["--params-file", str(share / pkg / "share" / pkg / "config" / f)]  # noqa: E731
    ros_graph.start("sim_bridge", "sim_node", "--ros-args", *cfg("sim_bridge", "sim.yaml"))
    ros_graph.start(
        "vlas_policy", "detokenizer_node", "--ros-args",
        *cfg("vlas_policy", "detokenizer_ur5.yaml"),
    )  # fmt: skip
    ros_graph.start(
        "voice_rag", "voice_rag_node", "--ros-args", "-p", f"db_path:={db}", "-p", "threshold:=-0.3"
    )
    ros_graph.start(
        "vlas_policy", "policy_node", "--ros-args", *cfg("vlas_policy", "policy.yaml"),
        "-p", "task_timeout_s:=30.0",
    )  # fmt: skip
    c = ros_client
    from std_msgs.msg import String, UInt8MultiArray

    pubs = {
        "speech": c.node.create_publisher(UInt8MultiArray, topics.SPEECH_CMD.name, SPEECH_QOS),
        "reset": c.node.create_publisher(String, topics.SIM_RESET_REQUEST.name, COMMAND_QOS),
        "knowledge": c.node.create_publisher(String, topics.VOICE_KNOWLEDGE.name, COMMAND_QOS),
    }
    status = c.collect(topics.STATUS, 200)
    contexts = c.collect(topics.CONTEXT, COMMAND_QOS)
    scene = c.collect(topics.SCENE_STATE, COMMAND_QOS)
    joint_cmd = c.collect(topics.JOINT_CMD, COMMAND_QOS)
    c.wait_for(
        lambda: all(
            c.node.count_publishers(t.name) > 0
            for t in (topics.JOINT_STATES, topics.JOINT_CMD, topics.CONTEXT, topics.ACTION_TOKENS)
        ),
        120.0,
        "every node of the cell to come up",
    )
    events = lambda: [json.loads(m.data) for m in status]  # noqa: E731
    yield {
        "client": c, "pubs": pubs, "events": events, "contexts": contexts, "scene": scene,
        "joint_cmd": joint_cmd, "String": String,
        "UInt8MultiArray": UInt8MultiArray, "graph": ros_graph,
    }  # fmt: skip


def _reset(cell, seed: int) -> dict:
    """A new ownership scene; alice's profile gets its ground truth; returns the task."""
    c, n = cell["client"], len(cell["events"]())
    cell["pubs"]["reset"].publish(
        cell["String"](data=json.dumps({"seed": seed, "task": "ownership"}))
    )
    c.wait_for(
        lambda: any(e["event"] == "sim_reset" for e in cell["events"]()[n:]), 20.0, "sim_reset"
    )
    task = next(e for e in cell["events"]()[n:] if e["event"] == "sim_reset")["task"]
    profile = canonical_knowledge(task["knowledge"]).to_dict()
    req = {"speaker": "alice", "knowledge": profile, "replace": True}
    cell["pubs"]["knowledge"].publish(cell["String"](data=json.dumps(req)))
    c.wait_for(
        lambda: any(e["event"] == "knowledge_updated" for e in cell["events"]()[n:]),
        20.0,
        "knowledge_updated",
    )
    c.spin_for(2.0)  # the arm settles at home and the detokenizer resyncs
    return task


def _say(cell, text: str, voice) -> None:
    cell["pubs"]["speech"].publish(cell["UInt8MultiArray"](data=synthesize(text, voice)))


def test_a_spoken_personal_instruction_drives_the_arm_with_the_speakers_knowledge(cell):
    c = cell["client"]
    task = _reset(cell, SEED)
    owned = canonical_knowledge(task["knowledge"]).ownership[0].object
    n_ctx, n_cmd, n_ev = len(cell["contexts"]), len(cell["joint_cmd"]), len(cell["events"]())
    _say(cell, task["stages"][0]["instruction"], ALICE)
    c.wait_for(lambda: len(cell["contexts"]) > n_ctx, 30.0, "/vlas/context")
    ctx = json.loads(cell["contexts"][n_ctx].data)
    assert ctx["speaker"] == "alice" and owned in ctx["knowledge"]
    c.wait_for(
        lambda: any(e["event"] == "task_ended" for e in cell["events"]()[n_ev:]),
        TASK_TIMEOUT_S + 30.0,
        "the policy to end the task (success, its own stop or the task timeout)",
    )
    events = cell["events"]()[n_ev:]
    started = next(e for e in events if e["event"] == "task_started")
    assert started["modality"] == "speech" and owned in started["knowledge"]
    assert any(e["event"] == "speech_encoded" for e in events)
    cmds = cell["joint_cmd"][n_cmd:]
    assert len(cmds) > 100, "the echo of /joint_cmd saw the arm commanded"
    assert np.ptp([m.position for m in cmds], axis=0).max() > 0.02, "the arm moved"
    from std_srvs.srv import Trigger

    srv = c.node.create_client(Trigger, "/vlas/sim/task_success")
    assert srv.wait_for_service(timeout_sec=10.0)
    future = srv.call_async(Trigger.Request())
    c.wait_for(future.done, 10.0, "the sim's task_success answer")
    answer = json.loads(future.result().message)
    assert answer["task"]["family"] == "ownership" and answer["success"] == future.result().success
    ended = next(e for e in events if e["event"] == "task_ended")
    assert (ended["reason"] == "success") == answer["success"]


def test_a_stranger_gets_no_personal_knowledge(cell):
    c = cell["client"]
    _reset(cell, SEED)
    n_ctx, n_ev = len(cell["contexts"]), len(cell["events"]())
    _say(cell, "please pick up my cup", STRANGER)
    c.wait_for(lambda: len(cell["contexts"]) > n_ctx, 30.0, "/vlas/context")
    ctx = json.loads(cell["contexts"][n_ctx].data)
    assert ctx["speaker"] == "unknown" and ctx["knowledge"] == ""
    c.wait_for(
        lambda: any(e["event"] == "task_started" for e in cell["events"]()[n_ev:]),
        30.0,
        "the policy to start the task",
    )
    started = next(e for e in cell["events"]()[n_ev:] if e["event"] == "task_started")
    assert started["modality"] == "speech" and started["knowledge"] == ""


def _descendants(pid: int) -> set[int]:
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for child in Path(f"/proc/{p}/task").glob("*/children"):
            for c in child.read_text().split():
                out.add(int(c))
                todo.append(int(c))
    return out


def test_orchestrator_restarts_a_crashed_node_and_leaves_nothing_behind(tmp_path):
    from vlas_common.testing import next_domain_id

    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "scripts/cell.py"), "--no-sim", "--log-dir", str(tmp_path),
         "--profiles", str(tmp_path / "profiles.db")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )  # fmt: skip
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if "graph ready" in line:
                break
        assert any("graph ready" in ln for ln in lines), "".join(lines[-30:])
        pids = _descendants(proc.pid)
        detok = next(
            p for p in pids if "detokenizer_node" in Path(f"/proc/{p}/cmdline").read_text()
        )
        os.kill(detok, signal.SIGKILL)
        for line in proc.stdout:
            lines.append(line)
            if "detokenizer_node started" in line:  # the restart, after its backoff
                break
        assert (tmp_path / "detokenizer_node.log").exists()
        pids = _descendants(proc.pid)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            signal_group(proc, signal.SIGKILL)
    assert proc.returncode == 0, "".join(lines[-30:])
    time.sleep(0.5)
    assert not [p for p in pids if Path(f"/proc/{p}").exists()], "processes left behind"
    assert any("detokenizer_node crashed" in ln for ln in lines), "".join(lines[-30:])
