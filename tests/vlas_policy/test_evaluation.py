"""The in-process evaluation: episodes fixed before any policy runs, the shared step cap."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from sim_bridge.cell import SimCell
from sim_bridge.tasks import FAILURES
from vlas_policy.data import paraphrases
from vlas_policy.model.checkpoint import tiny_checkpoint
from vlas_policy.policy import VLASPolicy

from vlas_policy import evaluation as ev


def test_an_episode_is_fixed_by_its_index_and_capped(tmp_path):
    policy = VLASPolicy.from_checkpoint(tiny_checkpoint(tmp_path / "tiny", robot="ur5", seed=0))
    cell = SimCell("ur5", camera_size=(64, 64))
    try:
        a = ev.make_spec(cell, "ownership", 2, "held_out", None)
        b = ev.make_spec(cell, "ownership", 2, "held_out", None)
        assert a is not None and (a.seed, a.instructions, a.knowledge) == (
            b.seed, b.instructions, b.knowledge,
        )  # fmt: skip
        assert a.voice.split == "held_out" and a.profile["ownership"]
        spec = dataclasses.replace(a, max_steps=12)
        cond = next(c for c in ev.PERSONAL_CONDITIONS if c.name == "vla_rag")
        r = ev.run_episode(cell, policy, spec, cond, stop_patience=100)
    finally:
        cell.close()
    assert not r.success and r.ended_by == "step_cap" and r.steps == 12
    assert r.chunks == -(-12 // policy.r) and r.chunk_ms_mean > 0
    assert r.failure in FAILURES  # a lift: why it did not pass
    assert r.template_ids == a.template_ids == b.template_ids and len(a.template_ids) == 1
    assert paraphrases.is_held_out(a.template_ids[0])
    assert r.objects == [a.task.stages[0].obj] and r.pointed == []  # no target pointer
    assert (r.taken != "") == (r.failure == "wrong_object")


def test_the_first_frame_reading_names_the_object_the_pointer_shows(tiny_full_checkpoint):
    from vlas_policy.train.pointer_labels import pointer_target

    policy = VLASPolicy.from_checkpoint(tiny_full_checkpoint.src)
    cell = SimCell("ur5", camera_size=(64, 64))
    try:
        spec = ev.make_spec(cell, "ownership", 2, "held_out", None)
        cell.reset(seed=spec.seed, task=spec.task)
        ev.instruct(policy, spec, ev.PERSONAL_CONDITIONS[2], 0)  # the VLA's: typed
        read = ev.pointed_object(cell, policy)
        assert read == "" or read in cell.scene.object_names()
        assert policy._hold.xy is None and policy._hold.drop is None  # left as they were
        labels = cell.scene.label_map(cell.world.render_segmented("static")[1])
        vision = policy.model.cfg.vision
        names = cell.scene.object_names()
        shares = np.stack([pointer_target(labels, n, vision) for n in names])
        mine = np.flatnonzero((shares > 0).sum(0) == 1)  # tokens that show one object only
        token = int(mine[0])
        onehot = np.eye(vision.n_tokens)
        policy.pointer_readout = lambda seen, hold=True: (onehot[token], None)
        assert ev.pointed_object(cell, policy) == names[int(shares[:, token].argmax())]
        gripper_view = vision.n_tokens - 1  # the last token: the gripper camera's
        policy.pointer_readout = lambda seen, hold=True: (onehot[gripper_view], None)
        assert ev.pointed_object(cell, policy) == ""
    finally:
        cell.close()


def test_every_episode_of_a_group_has_another_held_out_person():
    from vlas_speech.voices import distinct

    for group in (ev.CALVIN_FAMILIES, ev.PERSONAL_FAMILIES):
        voices = [ev.episode_voice(f, i) for i in range(10) for f in group]
        assert len(set(voices)) == len(voices) == 10 * len(group)
        assert all(v.split == "held_out" for v in voices)
        assert all(distinct(a, b) for i, a in enumerate(voices) for b in voices[i + 1 :])
    assert ev.episode_voice("lift", 3) == ev.episode_voice("lift", 3)


def test_needed_knowledge_keeps_only_the_facts_the_task_relies_on():
    from sim_bridge.tasks import Stage, Task

    profile = {
        "ownership": [{"object": "pink cup", "alias": "mug"}, {"object": "red block", "alias": ""}],
        "preferences": [{"key": "color", "value": "green"}, {"key": "place", "value": "left"}],
        "notes": ["i am left handed"],
    }
    knowledge = {"owns": {"cup": "pink cup", "block": "red block"}, "prefers_region": "left"}

    def spec(family, stage, needs):
        task = Task(family, (stage,), knowledge, needs)
        voice = ev.episode_voice(family, 0)
        return ev.EpisodeSpec(
            family, 0, 1, task, voice, [stage.instruction], "", 10, profile=profile
        )

    put = Stage("place_region", "blue block", "left", "put the blue block where i like")
    assert ev.needed_knowledge(spec("preference", put, ("prefers_region",))) == (
        "i like things put on the left."
    )
    mine = Stage("place_region", "pink cup", "left", "put my mug where i like")
    both = ev.needed_knowledge(spec("compound", mine, ("owns", "prefers_region")))
    assert "pink cup" in both and "red block" in both and "left." in both
    assert "green" not in both and "handed" not in both


def test_an_episode_on_a_redrawn_scene_runs_on_that_scene(tmp_path):
    """Push episode 20's scene has every path blocked, so the cell redraws it (SimCell._sample):
    the episode keeps the redrawn scene's seed, and running it resets to the scene its task
    names (it raised KeyError on the task's object before)."""
    policy = VLASPolicy.from_checkpoint(tiny_checkpoint(tmp_path / "tiny", robot="ur5", seed=0))
    cell = SimCell("ur5", camera_size=(64, 64))
    try:
        spec = ev.make_spec(cell, "push", 20, "held_out", None)
        assert spec is not None
        assert spec.seed != ev.EVAL_SEED_BASE + 1000 * 20 + ev._family_id("push")  # redrawn
        cond = next(c for c in ev.BASIC_CONDITIONS if c.name == "text")
        r = ev.run_episode(cell, policy, dataclasses.replace(spec, max_steps=5), cond)
        assert {s.obj for s in spec.task.stages} <= set(cell.scene.object_names())
    finally:
        cell.close()
    assert r.seed == spec.seed and r.steps == 5


def test_text_and_speech_are_compared_scene_by_scene():
    """Pairs are the same family and seed; a scene with one condition only is left out."""
    outcomes = [(True, True)] * 2 + [(True, False)] * 6 + [(False, True)] + [(False, False)] * 11
    episodes = [{"family": "lift", "seed": i, "condition": c, "success": ok}
                for i, pair in enumerate(outcomes)
                for c, ok in zip(("text", "speech"), pair, strict=True)]  # fmt: skip
    episodes += [{"family": "lift", "seed": 99, "condition": "text", "success": True},
                 {"family": "ownership", "seed": 0, "condition": "text", "success": False}]  # fmt: skip
    c = ev.paired(episodes)
    assert (c["scenes"], c["both"], c["a_only"], c["b_only"], c["neither"]) == (20, 2, 6, 1, 11)
    assert c["diff"] == pytest.approx(-0.25)
    assert c["sign_test_p"] == pytest.approx(16 / 128)  # 2 * P(X <= 1), X ~ Bin(7, 1/2)
    lo, hi = c["ci95"]
    assert lo < -0.25 < hi
    assert hi - lo == pytest.approx(2 * 1.96 * ((7 / 20 - 0.0625) / 20) ** 0.5)
    assert "20 scenes" in ev.paired_text(c) and "-25.0 points" in ev.paired_text(c)
    same = ev.paired([dict(e, success=True) for e in episodes])
    assert same["diff"] == 0 and same["sign_test_p"] == 1.0
    assert ev.paired([e for e in episodes if e["condition"] == "text"]) is None


def test_failures_are_counted_per_family_and_condition():
    def result(family, cond, success, failure=""):
        return ev.EpisodeResult(family, cond, 0, "v", ["x"], success, int(success), 10,
                                "success" if success else "step_cap", 2, 1.0, failure)  # fmt: skip

    results = [result("lift", "text", True), result("lift", "text", False, "wrong_object"),
               result("lift", "text", False, "wrong_object"), result("lift", "speech", False, "held"),
               result("push", "text", False, "short")]  # fmt: skip
    summary = ev.summarize(results)
    assert summary["lift"]["text"]["failure"] == {"wrong_object": 2}
    assert summary["lift"]["speech"]["failure"] == {"held": 1}
    lines = ev.failure_table(summary).splitlines()
    assert lines[0].split()[2:] == list(FAILURES)
    counts = next(x for x in lines if x.startswith("lift/text")).split()[1:]
    row = dict(zip(FAILURES, map(int, counts), strict=True))
    assert row["wrong_object"] == 2 and sum(row.values()) == 2
    assert any(x.startswith("push/text") for x in lines)


def test_wrong_objects_are_told_apart_by_where_the_pointer_began():
    def result(failure, stages_done, pointed, objects=("red block", "blue cup")):
        return ev.EpisodeResult("two_stage", "vlas_rag", 0, "v", ["x", "y"], not failure,
                                stages_done, 10, "x", 2, 1.0, failure, [], 0, "",
                                list(objects), pointed)  # fmt: skip

    summary = ev.summarize([
        result("", 2, ["red block", "blue cup"]),
        result("wrong_object", 0, ["white cup"]),  # misread from the start
        result("wrong_object", 1, ["red block", "blue cup"]),  # lost on the way, stage two
        result("wrong_object", 1, ["red block", ""]),  # stage two began on nothing
        result("held", 0, ["red block"]),
    ])  # fmt: skip
    counts = summary["two_stage"]["vlas_rag"]["pointer"]
    assert counts == {"stages": 8, "on_object": 6, "wrong_object": 3, "misread": 2}
    lines = ev.pointer_table(summary).splitlines()
    assert lines[1].split() == ["two_stage/vlas_rag", "8", "6", "3", "2"] and len(lines) == 2
    old = ev.summarize([dataclasses.replace(result("wrong_object", 0, []), objects=[])])
    assert old["two_stage"]["vlas_rag"]["pointer"]["stages"] == 0  # results from before
    assert len(ev.pointer_table(old).splitlines()) == 1


def test_successes_are_counted_per_phrasing_of_the_first_instruction():
    def result(cond, success, ids):
        return ev.EpisodeResult("two_stage", cond, 0, "v", ["x", "y"], success, int(success), 10,
                                "success", 2, 1.0, "", ids)  # fmt: skip

    first, second = "two_stage/0#6", "two_stage/1#6"  # the first held-out templates
    summary = ev.summarize([result("vlas_rag", True, [first, second]),
                            result("vlas_rag", False, [first, "two_stage/1#7"]),
                            result("vlas_rag", False, ["two_stage/0#7", second]),
                            result("vla", False, [])])  # an episode from before the ids  # fmt: skip
    assert summary["two_stage"]["vlas_rag"]["phrasing"] == {
        first: {"n": 2, "success": 1},
        "two_stage/0#7": {"n": 1, "success": 0},
    }
    assert summary["two_stage"]["vla"]["phrasing"] == {}
    lines = ev.phrasing_table(summary).splitlines()
    assert lines[1].split() == ["two_stage/vlas_rag", "1", "of", "2", "bring", "my", "{alias}",
                                "to", "the", "tray"]  # fmt: skip
    assert len(lines) == 3
