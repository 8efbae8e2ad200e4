"""The whole cell end to end, every node a real process, driven by an independent client.

A person's WAV on /speech_cmd makes the arm do their personal task (the sim reports it
done) while the client echoes /joint_cmd; a stranger saying the same words gets no personal
knowledge. Then the orchestrator: it brings the graph up, restarts a killed node and leaves
no process behind on SIGTERM.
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
from vlas_speech.voices import held_out_voices, synthesize

from vlas_common import topics

ROOT = Path(__file__).resolve().parents[1]
SEEDS = (11, 12, 13)  # a closed loop in real time: the task is given up to three scenes
TASK_TIMEOUT_S = 45.0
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
    voices = held_out_voices()
    alice, stranger = voices[5], voices[len(voices) // 2 + 7]
    db = tmp_path / "profiles.db"
    _enroll(db, "alice", alice.key)
    share = Path(os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)[0]).parent
    cfg = lambda pkg, f: ["--params-file", str(share / pkg / "share" / pkg / "config" / f)]  # noqa: E731
    ros_graph.start("sim_bridge", "sim_node", "--ros-args", *cfg("sim_bridge", "sim.yaml"))
    ros_graph.start(
        "vlas_policy", "detokenizer_node", "--ros-args",
        *cfg("vlas_policy", "detokenizer_ur5.yaml"),
    )  # fmt: skip
    ros_graph.start("voice_rag", "voice_rag_node", "--ros-args", "-p", f"db_path:={db}")
    ros_graph.start("vlas_policy", "policy_node", "--ros-args", *cfg("vlas_policy", "policy.yaml"))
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
        "joint_cmd": joint_cmd, "alice": alice, "stranger": stranger, "String": String,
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


def test_a_spoken_personal_instruction_gets_the_task_done(cell):
    c = cell["client"]
    outcomes = []
    for seed in SEEDS:
        task = _reset(cell, seed)
        n_ctx, n_cmd = len(cell["contexts"]), len(cell["joint_cmd"])
        cell["scene"].clear()
        _say(cell, task["stages"][0]["instruction"], cell["alice"])
        c.wait_for(lambda n=n_ctx: len(cell["contexts"]) > n, 30.0, "/vlas/context")
        ctx = json.loads(cell["contexts"][n_ctx].data)
        assert ctx["speaker"] == "alice"
        assert canonical_knowledge(task["knowledge"]).ownership[0].object in ctx["knowledge"]
        end = time.monotonic() + TASK_TIMEOUT_S
        done = False
        while time.monotonic() < end and not done:
            c.spin_once(0.05)
            done = any(json.loads(m.data).get("success") for m in cell["scene"])
        cmds = cell["joint_cmd"][n_cmd:]
        assert len(cmds) > 100, "the echo of /joint_cmd saw the arm commanded"
        moved = np.ptp([m.position for m in cmds], axis=0).max()
        assert moved > 0.05
        outcomes.append(done)
        if done:
            break
    assert any(outcomes), f"no success on seeds {SEEDS[: len(outcomes)]}"


def test_a_stranger_gets_no_personal_knowledge(cell):
    c = cell["client"]
    _reset(cell, SEEDS[0])
    n_ctx, n_ev = len(cell["contexts"]), len(cell["events"]())
    _say(cell, "please pick up my cup", cell["stranger"])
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
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, "".join(lines[-30:])
    time.sleep(0.5)
    assert not [p for p in pids if Path(f"/proc/{p}").exists()], "processes left behind"
    assert any("detokenizer_node crashed" in ln for ln in lines), "".join(lines[-30:])
