"""The default's one command, every stage of both branches at a step or two, on the fixture:
each stage's own CLI takes what the recipe passes it, both exports come out whole, and the
same command again finds everything finished."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from vlas_common.supervisor import signal_group
from vlas_policy.model.checkpoint import FILES

FIXTURE = Path(__file__).parent / "fixtures" / "data_demos"

STAGES = ("grounded", "goal", "pointer", "dagger_rows", "dagger", "fine", "fine_dagger_rows",
          "fine_dagger", "held_rows", "held", "destination", "unseen_words", "goal_query",
          "grasp_height", "drop_spot")  # fmt: skip
TINY = ["--text-steps", "2", "--asr-steps", "2", "--robot-steps", "2", "--goal-steps", "2",
        "--ground-steps", "2", "--pointer-steps", "2", "--place-weight", "1", "--place-servo",
        "--dagger-episodes", "1", "--dagger-steps", "2", "--dagger-max-steps", "10",
        "--dagger-workers", "1", "--fine-place-steps", "2", "--fine-place-scenes", "2",
        "--fine-dagger-episodes", "1", "--fine-dagger-steps", "2", "--held-episodes", "1",
        "--held-steps", "2", "--held-max-steps", "10", "--destination-steps", "2",
        "--destination-variants", "3", "--destination-voices", "4",
        "--unseen-steps", "2", "--goal-query-steps", "2", "--goal-query-scenes", "6",
        "--goal-query-val-scenes", "4", "--grasp-height", "--drop-spot-steps", "2", "--servo-gate-bias", "1", "--carry-height", "0.16", "--held-peak",
        "--grasp-retry", "--turn-release", "0.9", "--stall-temperature", "3",
        "--release-below", "0.1", "--held-gate", "8", "--touchdown-release", "0.015",
        "--ckpt-every", "1"]  # fmt: skip


def recipe(cmd: list[str], timeout: float) -> subprocess.CompletedProcess:
    """Run the recipe in its own process group; whatever happens, none of its stages is left."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        signal_group(proc, signal.SIGKILL)
        proc.wait()
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_the_recipe_trains_and_exports_both_branches_then_resumes_to_nothing(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "demos").symlink_to(FIXTURE.resolve())
    out, vlas, vla = tmp_path / "run", tmp_path / "default", tmp_path / "vla"
    cmd = [sys.executable, "-m", "vlas_policy.train.recipe", "--data", str(tmp_path / "data"),
           "--out", str(out), *TINY, "--export", str(vlas), "--export-vla", str(vla)]  # fmt: skip
    first = recipe(cmd, timeout=1200)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    names = {"text", "vla", "prefill", "asr", "robot"}
    names |= {f"{kind}_{s}" for kind in ("vla", "robot") for s in STAGES}
    assert set(json.loads((out / "timings.json").read_text())["runs"][0]) == {
        *names, "samples", "total_wall_s"}  # fmt: skip
    for ckpt in (vlas, vla):
        assert all((ckpt / f).exists() for f in FILES)
        gate = json.loads((ckpt / "servo_gate.json").read_text())
        assert gate["bias"] == 1.0 and gate["carry_height"] == 0.16 and gate["held_peak"]
        assert gate["grasp_retry"] and gate["turn_release"] == 0.9
        assert gate["stall_temperature"] == 3.0
        assert gate["release_below"] == 0.1 and gate["held_gate"] == 8.0
        assert gate["touchdown_release"] == 0.015
        config = json.loads((ckpt / "config.json").read_text())
        assert config["held_peak"] and config["grasp_retry"] and config["turn_release"] == 0.9
        assert config["stall_temperature"] == 3.0
        assert config["release_below"] == 0.1 and config["held_gate"] == 8.0
        assert config["touchdown_release"] == 0.015 and config["grasp_height"]
        assert config["drop_spot"]
        for doc in (
            "destination.json",
            "unseen_words.json",
            "fine_place_config.json",
            "goal_query.json",
            "grasp_height.json",
            "drop_spot.json",
        ):
            assert (ckpt / doc).exists(), (ckpt, doc)
        assert (ckpt / "recipe.json").read_text() == (out / "recipe.json").read_text()
    for kind in ("robot", "vla"):
        dest = json.loads((out / f"{kind}_destination" / "destination_config.json").read_text())
        assert dest["variants"] == 3 and dest["train_voices"] == 4
    assert (out / "robot_destination_speech.h5").exists()  # VLAS spoke half its prompts
    assert not (out / "vla_destination_speech.h5").exists()  # the VLA none
    assert config["goal_query"] and not (out / "vla_goal_query_speech.h5").exists()
    again = recipe(cmd, timeout=280)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    skipped = {line.split("] ")[1].split(":")[0] for line in again.stdout.splitlines()
               if line.endswith("already finished, skipped")}  # fmt: skip
    refit = {n for n in names if n.endswith(("_rows", "_grasp_height"))}  # no resume state
    assert skipped == names - {"prefill", *refit}
