"""The benchmark report names the weights each part measured, so a part left from an earlier
checkpoint cannot pass for the shipped one."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture()
def report(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("report", ROOT / "bench" / "report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "OUT", tmp_path / "out")
    monkeypatch.setattr(mod, "IMG", tmp_path / "img")  # the plots it copies stay out of docs/
    monkeypatch.setattr(mod, "RESULTS", tmp_path / "results")
    return mod


def write_run(report, part: str, run: dict, result: dict | None = None) -> None:
    (report.OUT / part).mkdir(parents=True)
    (report.OUT / part / "run.json").write_text(json.dumps(run))
    if result is not None:
        (report.OUT / part / report.RESULT_FILES[part]).write_text(json.dumps(result))
    report.keep(part)


def test_each_part_states_its_weights_and_the_header_the_shipped_ones(report, tmp_path):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "model.safetensors").write_bytes(b"weights one")
    first = report.weights_id(ckpt)
    (ckpt / "model.safetensors").write_bytes(b"weights two")
    assert report.weights_id(ckpt) != first and len(first) == 12
    second = report.weights_id(ckpt)
    (ckpt / "config.json").write_text('{"held_peak": true}')  # an inference setting
    assert report.weights_id(ckpt) != second
    assert report.weights_id(tmp_path / "missing") == "none"

    cmd = ["python", "bench/eval_chains.py", "--out", str(report.OUT / "chains")]
    write_run(report, "chains", {"cmd": cmd, "rc": 0, "wall_s": 120.0, "weights": first})
    write_run(report, "latency", {"cmd": cmd, "rc": 0, "wall_s": 60.0})  # before digests
    write_run(report, "voice", {"cmd": cmd, "rc": 0, "wall_s": 60.0, "weights": first})
    write_run(report, "graph", {"cmd": cmd, "rc": 0, "wall_s": 60.0, "weights": first,
                                "date": "2026-12-18", "code": "d34fb92+changes"})  # fmt: skip
    assert report.ran("chains") == (
        f"`python bench/eval_chains.py --out out/report/chains` (2 min, exit 0, checkpoint {first})"
    )
    assert report.ran("graph").endswith(
        f"checkpoint {first}, date 2026-12-18, code d34fb92+changes)"
    )
    assert (
        report.code_version().split("+")[0]
        == subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
    )
    assert "checkpoint not recorded" in report.ran("latency")
    assert "checkpoint" not in report.ran("voice")  # speaker identification uses no policy
    assert f"the shipped default's is {report.weights_id(report.DEFAULT_VLAS)}" in report.render()


def test_imported_evaluations_name_a_command_that_runs_their_conditions(report, tmp_path):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "model.safetensors").write_bytes(b"weights")
    rate = {"rate": 0.5, "stage1_rate": 0.5}
    runs = {"basic": {"lift": {"text": rate, "speech": rate}},
            "personal": {"ownership": {"vlas_rag": rate, "vla_asr_rag": rate}}}  # fmt: skip
    for name, summary in runs.items():
        (tmp_path / name).mkdir()
        result = {"vlas": str(ckpt), "vla": None, "episodes_per_family": 3, "summary": summary,
                  "episodes": [], "skipped_expert_failed": {}, "wall_s": 60.0}  # fmt: skip
        (tmp_path / name / "results.json").write_text(json.dumps(result))
    (report.OUT / "eval").mkdir(parents=True)
    report.import_eval([tmp_path / "basic", tmp_path / "personal"])
    text = report.ran("eval")
    assert "--conditions text speech --families lift" in text
    assert "--conditions vlas_rag vla_asr_rag --families ownership" in text
    today = time.strftime("%Y-%m-%d", time.gmtime())  # of the newest results.json
    assert text.endswith(f"(2 min, checkpoint {report.weights_id(ckpt)}, date {today})")


def test_runs_of_other_conditions_on_the_same_families_merge_and_say_what_the_vla_was(
    report, tmp_path
):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "model.safetensors").write_bytes(b"weights")
    rate = {"rate": 0.5, "stage1_rate": 0.5}
    runs = {"vlas": ({"vlas_rag": rate}, None), "vla": ({"vla": rate, "vla_rag": rate}, ckpt)}
    for name, (conds, vla) in runs.items():
        (tmp_path / name).mkdir()
        summary = {f: conds for f in report.PERSONAL}
        result = {"vlas": str(ckpt), "vla": vla and str(vla), "episodes_per_family": 3,
                  "summary": summary, "episodes": [], "skipped_expert_failed": {},
                  "wall_s": 60.0}  # fmt: skip
        (tmp_path / name / "results.json").write_text(json.dumps(result))
    (report.OUT / "eval").mkdir(parents=True)
    report.import_eval([tmp_path / "vlas", tmp_path / "vla"])
    merged = json.loads((report.OUT / "eval" / "results.json").read_text())
    assert set(merged["summary"]["ownership"]) == {"vlas_rag", "vla", "vla_rag"}
    assert [p.name for p in (report.OUT / "eval").glob("*.png")] == ["success.png"]
    text = "\n".join(report.section_eval(merged))
    assert "| VLAS (speech + Voice RAG) | 50.0 |" in text and "| VLA + RAG (text) | 50.0 |" in text
    assert "ran the VLAS weights themselves" in text
    assert "Not run: VLAS without RAG, VLA + ASR + RAG (faster-whisper).\n" in text

    other = tmp_path / "vla_ckpt"  # a separately trained VLA: its own weights are named
    other.mkdir()
    (other / "model.safetensors").write_bytes(b"other weights")
    vla_run = json.loads((tmp_path / "vla" / "results.json").read_text())
    (tmp_path / "vla" / "results.json").write_text(json.dumps({**vla_run, "vla": str(other)}))
    report.import_eval([tmp_path / "vlas", tmp_path / "vla"])
    merged = json.loads((report.OUT / "eval" / "results.json").read_text())
    text = "\n".join(report.section_eval(merged))
    assert "ran the VLAS weights themselves" not in text
    assert f"separately trained text-only VLA (checkpoint {report.weights_id(other)})" in text


def test_speech_text_runs_of_other_episodes_add_up_scene_by_scene(report, tmp_path):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "model.safetensors").write_bytes(b"weights")

    def episode(i, cond, ok):
        return {"family": "lift", "condition": cond, "seed": i, "success": ok}

    # episodes 0-1 and 2-3 of lift: text succeeds in 0, 1, 2; speech in 1 and 3
    runs = {"a": (0, [(0, True, False), (1, True, True)]),
            "b": (2, [(2, True, False), (3, False, True)])}  # fmt: skip
    for name, (first, eps) in runs.items():
        (tmp_path / name).mkdir()
        episodes = [episode(i, c, ok) for i, t, s in eps for c, ok in (("text", t), ("speech", s))]
        summary = {"lift": {"text": {"rate": 1.0}, "speech": {"rate": 0.0}}}  # not what it counts
        result = {"vlas": str(ckpt), "vla": None, "episodes_per_family": 2, "summary": summary,
                  "first_episode": first, "episodes": episodes, "skipped_expert_failed": {},
                  "wall_s": 60.0}  # fmt: skip
        (tmp_path / name / "results.json").write_text(json.dumps(result))
    (report.OUT / "speech_text").mkdir(parents=True)
    report.import_eval([tmp_path / "a", tmp_path / "b"], "speech_text")
    assert "--first-episode 2 --episodes 2 --conditions text speech" in report.ran("speech_text")
    text = "\n".join(report.section_speech_text(report.load("speech_text", "results.json")))
    assert "on more scenes: 4 per family" in text
    assert "| text | 75.0 | - |" in text and "| speech | 50.0 | - |" in text
    assert "(4 scenes): 1 succeed both ways, 2 with text only, 1 with speech only" in text
    assert not (report.OUT / "speech_text" / "success.png").exists()


def test_a_kept_part_renders_the_same_in_a_checkout_without_its_run(report, tmp_path):
    import shutil

    chains = {"rows": {"text r=5": {"success_in_a_row": [0.5, 0.2, 0.0, 0.0, 0.0], "len": 0.7,
                                    "n": 10, "chunk_ms_mean": 110.0}}}  # fmt: skip
    run = {"cmd": ["python", "bench/eval_chains.py"], "rc": 0, "wall_s": 60.0,
           "weights": "abc", "machine": "the measuring machine"}  # fmt: skip
    write_run(report, "chains", run, chains)
    (report.OUT / "chains" / "chains.png").write_bytes(b"png")
    rates = (
        "graph_rate",
        "inprocess_retrieved_rate",
        "inprocess_given_rate",
        "graph_identified_rate",
        "inprocess_identified_rate",
        "same_outcome_rate",
    )
    write_run(
        report, "ros_eval", run, {"families": {"lift": {"n": 4, **dict.fromkeys(rates, 0.5)}}}
    )
    (report.OUT / "ros_eval" / "trial_lift.mp4").write_bytes(b"mp4")
    first = report.render()
    assert "| text r=5 | 50.0 | 20.0 | 0.0 | 0.0 | 0.0 | 0.70 | 10 | 110.0 |" in first
    assert "machine: the measuring machine." in first and "img/chains_chains.png" in first
    assert "- [trial_lift](img/trial_lift.mp4)" in first
    assert (report.RESULTS / "chains" / "chains.json").exists()
    shutil.rmtree(report.OUT)  # a checkout: docs/report and docs/img, no out/
    assert report.render() == first
    write_run(report, "chains", {**run, "wall_s": 120.0}, chains)  # the part again, no plot
    again = report.render()
    assert "(2 min, exit 0" in again and "chains_chains.png" not in again


def test_part_commands_are_recorded_relative_to_the_repository(report, monkeypatch):
    import argparse

    monkeypatch.setattr(report, "OUT", report.ROOT / "out" / "report")
    a = argparse.Namespace(vlas=report.DEFAULT_VLAS, vla=report.DEFAULT_VLA, episodes=2,
                           chains=2, chain_r=[5], ros_episodes=1,
                           speech_text_episodes=1)  # fmt: skip
    for part, cmd in report.commands(a).items():
        assert cmd[0] == "python", part
        assert not any(Path(c).is_absolute() or str(report.ROOT) in c for c in cmd), cmd
    assert report.commands(a)["chains"][-1] == "out/report/chains"


def test_failures_are_tabled_per_family_and_condition_when_the_run_kept_them(report):
    from vlas_policy.evaluation import EpisodeResult, summarize

    def result(family, cond, failure=""):
        return EpisodeResult(family, cond, 0, "v", ["x"], not failure, 0, 1, "x", 1, 1.0, failure)

    summary = summarize([result("lift", "text", "wrong_object"), result("lift", "text", "wrong_object"),
                         result("lift", "text"),  # a success
                         result("compound", "vlas_rag", "dropped"), result("stack", "speech", "held")])  # fmt: skip
    text = "\n".join(report.section_failures(summary))
    lines = [x for x in text.splitlines() if x.startswith("| ")]
    assert lines[0].startswith("| family, condition | not grasped | wrong object | held |")
    rows = [x.split("|")[1].strip() for x in lines[1:]]
    assert rows == ["lift, text", "stack, speech", "compound, vlas_rag"]  # families' order
    assert lines[1].split("|")[2:4] == [" 0 ", " 2 "]
    assert report.section_failures({"lift": {"text": {"n": 1, "rate": 0.0}}}) == []  # an old run


def test_first_frame_pointer_readings_are_tabled_when_the_run_kept_them(report):
    from vlas_policy.evaluation import EpisodeResult, summarize

    def result(family, cond, failure, pointed):
        return EpisodeResult(family, cond, 0, "v", ["x"], not failure, 0, 1, "x", 1, 1.0, failure,
                             [], 0, "", ["red block"], pointed)  # fmt: skip

    summary = summarize([result("ownership", "vlas_rag", "wrong_object", ["blue block"]),
                         result("ownership", "vlas_rag", "", ["red block"]),
                         result("lift", "text", "wrong_object", ["red block"]),
                         result("lift", "speech", "", [])])  # no pointer  # fmt: skip
    lines = [x for x in report.section_pointer(summary) if x.startswith("| ")]
    assert lines[0].startswith("| family, condition | stages | on the object |")
    rows = [[c.strip() for c in x.split("|")[1:-1]] for x in lines[1:]]
    assert rows == [["lift, text", "1", "1", "1", "0"], ["ownership, vlas_rag", "2", "1", "1", "1"]]
    assert report.section_pointer({"lift": {"text": {"n": 1, "rate": 0.0}}}) == []  # an old run


def test_successes_are_tabled_per_phrasing_when_the_run_counted_them(report):
    from vlas_policy.evaluation import EpisodeResult, summarize

    def result(family, cond, success, tid):
        return EpisodeResult(family, cond, 0, "v", ["x"], success, 0, 1, "x", 1, 1.0, "", [tid])

    summary = summarize([result("push", "text", True, "push#6"), result("push", "text", False, "push#7"),
                         result("push", "speech", False, "push#7"),
                         result("lift", "speech", True, "lift#6"),
                         result("ownership", "vlas_rag", True, "ownership#7")])  # fmt: skip
    lines = [x for x in report.section_phrasings(summary) if x.startswith("| ")]
    assert lines[0] == "| family | phrasing | text | speech |"
    rows = [[c.strip() for c in x.split("|")[1:-1]] for x in lines[1:4]]
    assert rows[0] == ["lift", "`could you lift up the {obj}`", "-", "1 of 1"]  # families' order
    assert rows[1] == ["push", "`give the {obj} a push to the {dir}`", "1 of 1", "-"]
    assert rows[2] == ["push", "`sweep the {obj} over to the {dir}`", "0 of 1", "0 of 1"]
    assert lines[4] == "| family | phrasing | vlas_rag |"
    assert lines[5].split("|")[2:4] == [" `raise my {alias} off the table` ", " 1 of 1 "]
    assert report.section_phrasings({"lift": {"text": {"n": 1, "rate": 0.0}}}) == []  # an old run


def test_a_part_that_fails_leaves_its_earlier_result_in_the_report(report, monkeypatch):
    from types import SimpleNamespace

    write_run(report, "voice", {"cmd": ["python", "bench/bench_voice_id.py"], "rc": 0},
              {"kept": True})  # fmt: skip
    monkeypatch.setattr(
        report, "commands", lambda a: {"voice": ["python", "-c", "raise SystemExit(3)"]}
    )
    monkeypatch.setattr(report, "weights_id", lambda ckpt: "w")
    report.run_parts(SimpleNamespace(only=["voice"], vlas="ckpt"))
    assert json.loads((report.OUT / "voice" / "run.json").read_text())["rc"] == 3  # logged
    kept = report.RESULTS / "voice"
    assert json.loads((kept / "run.json").read_text())["rc"] == 0
    assert json.loads((kept / report.RESULT_FILES["voice"]).read_text()) == {"kept": True}
