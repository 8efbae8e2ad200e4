#!/usr/bin/env python3
"""A part of the evaluation through the full ROS graph, beside the same episodes in-process.

    python bench/eval_graph.py --episodes 2 --out out/ros_eval [--families ownership compound]

The episodes are vlas_policy.evaluation's (unseen scene seeds, held-out voices and
phrasings, the speaker's knowledge), VLAS with speech. Each runs three ways:
- in-process, knowledge given: `run_episode` as bench/eval_policy.py runs it (its vlas_rag
  and speech rows), the speaker's knowledge handed to the policy;
- in-process, knowledge retrieved: the same, but the knowledge is what Voice RAG
  (voice_rag.service, the node's core) retrieves for the first instruction's clip, with every
  person enrolled from the same clips as in the graph: "unknown" gives no knowledge;
- through the graph that scripts/cell.py starts, as an outside client drives it: the voice
  enrolled over /voice_rag/enroll, the knowledge over /voice_rag/knowledge, the scene and
  task over /vlas/sim/reset_request, the spoken instruction on /speech_cmd, success from the
  sim's scene state (vlas_policy.cell_trials).
The graph should match the second, episode by episode (same_outcome); the first is what a
perfect voice identification would give. Writes ros_eval.json and one video per graph episode.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import yaml
from cell_process import CellProcess

DEFAULT_VLAS = "src/vlas_policy/checkpoints/default"
SIM_CONFIG = Path(__file__).resolve().parents[1] / "src/sim_bridge/config/sim.yaml"  # cell.py's
COUNTS = ("n", "graph", "inprocess_retrieved", "inprocess_given", "graph_identified",
          "inprocess_identified", "same_outcome")  # fmt: skip


def summarize(episodes: list[dict], people: dict[str, str]) -> dict:
    """family -> the COUNTS over its episodes and their rates (`people`: voice -> enrolled name)."""
    families = {}
    for e in episodes:
        person = people[e["voice"]]
        row = families.setdefault(e["family"], dict.fromkeys(COUNTS, 0))
        hits = (True, e["graph"], e["inprocess_retrieved"], e["inprocess_given"],
                e["graph_heard"] == person, e["inprocess_heard"] == person,
                e["graph"] == e["inprocess_retrieved"])  # fmt: skip
        for key, hit in zip(COUNTS, hits, strict=True):
            row[key] += int(hit)
    for row in families.values():
        for key in COUNTS[1:]:
            row[f"{key}_rate"] = row[key] / row["n"]
    return families


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", default=DEFAULT_VLAS, help="checkpoint (the graph's policy too)")
    ap.add_argument("--episodes", type=int, default=2, help="per family")
    ap.add_argument("--families", nargs="*", default=["lift", "ownership", "compound"])
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per graph episode")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "92")))
    ap.add_argument("--out", type=Path, default=Path("out/ros_eval"))
    a = ap.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(a.domain)

    import rclpy
    from sim_bridge.cell import SimCell
    from vlas_policy.cell_trials import DemoClient, enroll_missing, enrollment_clips, run_trial
    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import VLASPolicy
    from vlas_speech.voices import synthesize
    from voice_rag.knowledge import Knowledge
    from voice_rag.service import VoiceRag
    from voice_rag.store import ProfileStore

    from vlas_policy import evaluation as ev

    policy = VLASPolicy.from_checkpoint(a.vlas)
    sim = yaml.safe_load(SIM_CONFIG.read_text())["sim_node"]["ros__parameters"]
    with quiet_native_output():  # the graph's camera size: both see the same pixels
        cell = SimCell(
            policy.model.cfg.robot, camera_size=(sim["camera_width"], sim["camera_height"])
        )
    specs = [ev.make_spec(cell, family, i, "held_out", policy.speech_encoder)
             for family in a.families for i in range(a.episodes)]  # fmt: skip
    specs = [spec for spec in specs if spec is not None]  # the expert failed on the others
    # One profile per person: the basic and the personal families share speakers, and one
    # voice enrolled under two names could be told apart by neither.
    people: dict[str, str] = {}
    for spec in specs:
        people.setdefault(spec.voice.key, f"speaker{len(people)}")
    voices = {people[s.voice.key]: s.voice for s in specs}
    tmp = Path(tempfile.mkdtemp(prefix="ros_eval_"))
    rag = VoiceRag(ProfileStore(tmp / "inprocess.db"))
    for name, voice in voices.items():
        rag.enroll(name, enrollment_clips(voice))
    cond = next(c for c in ev.PERSONAL_CONDITIONS if c.name == "vlas_rag")
    given, retrieved, heard_in, ended_in = [], [], [], []
    for spec in specs:
        given.append(ev.run_episode(cell, policy, spec, cond).success)
        rag.tell(people[spec.voice.key], Knowledge.from_dict(spec.profile), replace=True)
        ctx = rag.context(synthesize(spec.instructions[0], spec.voice))
        heard_in.append(ctx["speaker"])
        spec_rag = dataclasses.replace(spec, knowledge=ctx["knowledge"])
        result = ev.run_episode(cell, policy, spec_rag, cond)
        retrieved.append(result.success)
        ended_in.append(result.ended_by)
    cell.close()
    rag.store.close()
    del policy, rag
    a.out.mkdir(parents=True, exist_ok=True)
    db = tmp / "profiles.db"
    proc = CellProcess("--checkpoint", a.vlas, "--profiles", str(db),
                       "--log-dir", str(a.out / "logs"))  # fmt: skip
    graph, heard, ended, t0 = [], [], [], time.monotonic()
    try:
        if proc.wait_ready() is None:
            print("the graph did not come up", file=sys.stderr)
            return 1
        rclpy.init()
        node = rclpy.create_node("eval_graph")

        def spin(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.01)

        client = DemoClient(node, spin)
        client.wait_subscribers()
        enroll_missing(client, str(db), voices)
        for k, spec in enumerate(specs):
            person = people[spec.voice.key]
            r = run_trial(client, person, spec.voice, spec.task.to_dict(), spec.seed, a.out,
                          a.timeout, spec.instructions, spec.profile)  # fmt: skip
            graph.append(r.success)
            heard.append(r.speaker_heard)
            ended.append(r.ended_by)
            print(f"{spec.family} #{spec.index} ({person}): graph {r.success} ({r.ended_by}, "
                  f"heard {r.speaker_heard}); in-process retrieved {retrieved[k]} "
                  f"({ended_in[k]}, heard {heard_in[k]}), given {given[k]}", flush=True)  # fmt: skip
        node.destroy_node()
        rclpy.try_shutdown()
    finally:
        proc.stop()
    episodes = [{"family": spec.family, "index": spec.index, "seed": spec.seed,
                 "voice": spec.voice.key, "graph": g, "graph_heard": h, "graph_ended_by": e,
                 "inprocess_retrieved": r, "inprocess_heard": hi, "inprocess_ended_by": ei,
                 "inprocess_given": gv}
                for spec, g, h, e, r, hi, ei, gv
                in zip(specs, graph, heard, ended, retrieved, heard_in, ended_in, given,
                       strict=True)]  # fmt: skip
    families = summarize(episodes, people)
    report = {"vlas": a.vlas, "wall_s": round(time.monotonic() - t0, 1), "families": families,
              "episodes": episodes}  # fmt: skip
    (a.out / "ros_eval.json").write_text(json.dumps(report, indent=1) + "\n")
    for fam, row in families.items():
        print(f"{fam:<12} n={row['n']}  graph {row['graph_rate']:.0%}  in-process retrieved "
              f"{row['inprocess_retrieved_rate']:.0%}  given {row['inprocess_given_rate']:.0%}  "
              f"identified graph {row['graph_identified_rate']:.0%} in-process "
              f"{row['inprocess_identified_rate']:.0%}  same outcome "
              f"{row['same_outcome_rate']:.0%}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
