"""Training stages on the synthetic corpus: every stage runs, writes what it must, and resumes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file
from vlas_policy.model.checkpoint import FILES, load_checkpoint
from vlas_policy.train.loop import TrainConfig
from vlas_policy.train.run import Corpus, run

N_JOINTS = 7  # ur5: six arm joints and the gripper


@pytest.fixture(scope="module")
def corpus():
    return Corpus.synthetic(6, seed=0, n_joints=N_JOINTS)


def cfg(out, stage="robot", steps=4, **kw):
    kw = {"batch_size": 4, **kw}
    return TrainConfig(stage=stage, out_dir=str(out), steps=steps, threads=1, ckpt_every=2,
                       eval_every=2, **kw)  # fmt: skip


def test_every_stage_chains_and_writes_its_files(corpus, tmp_path):
    store = tmp_path / "states.h5"
    prev = None
    for stage in ("text", "asr", "sqa", "robot"):
        log = run(cfg(tmp_path / stage, stage, steps=2, init_from=prev), corpus,
                  speech_store=store, progress=False)  # fmt: skip
        assert len(log) == 2 and np.isfinite(log[-1]["loss"]) and "val_loss" in log[-1]
        for name in (*FILES, "train_config.json", "loss.csv", "loss.png"):
            assert (tmp_path / stage / name).is_file(), (stage, name)
        prev = str(tmp_path / stage)
    saved = json.loads((tmp_path / "robot" / "train_config.json").read_text())
    assert saved["stage"] == "robot" and saved["init_from"] == str(tmp_path / "sqa")
    model, proc = load_checkpoint(tmp_path / "robot")
    assert proc.stats.n_steps > 0  # normalization from the demos, saved with the checkpoint


def test_a_robot_stage_from_a_robot_checkpoint_keeps_its_normalization(corpus, tmp_path):
    """Other demos (here: fewer) must not move the statistics the weights were fitted to."""
    run(cfg(tmp_path / "a", steps=1), corpus, speech_store=tmp_path / "s.h5", progress=False)
    fewer = type(corpus)(corpus.episodes[: len(corpus.episodes) // 2], corpus.asr, corpus.sqa)
    run(cfg(tmp_path / "b", steps=1, init_from=str(tmp_path / "a")), fewer,
        speech_store=tmp_path / "s.h5", progress=False)  # fmt: skip
    first = load_checkpoint(tmp_path / "a")[1].stats
    assert load_checkpoint(tmp_path / "b")[1].stats == first
    run(cfg(tmp_path / "c", steps=1), fewer, speech_store=tmp_path / "s.h5", progress=False)
    assert load_checkpoint(tmp_path / "c")[1].stats.n_steps < first.n_steps


def test_a_stage_from_a_checkpoint_carries_its_fine_place_documents(corpus, tmp_path):
    """The fine place is not trained by later stages; its config and loss curve stay beside it."""
    from vlas_policy.model.fine_place import FINE_PLACE_CONFIG

    run(cfg(tmp_path / "a", steps=1), corpus, speech_store=tmp_path / "s.h5", progress=False)
    (tmp_path / "a" / FINE_PLACE_CONFIG).write_text('{"steps": 3}\n')
    run(cfg(tmp_path / "b", steps=1, init_from=str(tmp_path / "a")), corpus,
        speech_store=tmp_path / "s.h5", progress=False)  # fmt: skip
    assert (tmp_path / "b" / FINE_PLACE_CONFIG).read_text() == '{"steps": 3}\n'


def test_asr_stage_trains_only_the_speech_projector(corpus, tmp_path):
    run(cfg(tmp_path / "text", "text", steps=1), corpus, progress=False)
    run(cfg(tmp_path / "asr", "asr", steps=2, init_from=str(tmp_path / "text")), corpus,
        speech_store=tmp_path / "s.h5", progress=False)  # fmt: skip
    before = load_file(str(tmp_path / "text" / "model.safetensors"))
    after = load_file(str(tmp_path / "asr" / "model.safetensors"))
    changed = {k for k in before if not np.array_equal(before[k], after[k])}
    assert changed and all(k.startswith("speech_projector.") for k in changed)


def test_resumed_run_equals_an_uninterrupted_one(corpus, tmp_path):
    store = tmp_path / "states.h5"
    run(cfg(tmp_path / "straight", bf16=True), corpus, speech_store=store, progress=False)
    run(cfg(tmp_path / "cut", steps=4, bf16=True), corpus, speech_store=store, progress=False,
        stop_after=2)  # fmt: skip
    progress = json.loads((tmp_path / "cut" / "resume" / "progress.json").read_text())
    assert progress["step"] == 2
    run(cfg(tmp_path / "cut", bf16=True), corpus, speech_store=store, progress=False)
    a = load_file(str(tmp_path / "straight" / "model.safetensors"))
    b = load_file(str(tmp_path / "cut" / "model.safetensors"))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_goal_weight_adds_a_trained_goal_head(corpus, tmp_path):
    log = run(cfg(tmp_path / "g", goal_weight=0.5), corpus, speech_store=tmp_path / "s.h5",
              progress=False)  # fmt: skip
    assert all(np.isfinite(r["goal_loss"]) for r in log)
    model, _ = load_checkpoint(tmp_path / "g")
    assert model.cfg.goal_weight == 0.5 and model.goal_head is not None


def test_relabeled_rows_join_the_robot_stage_without_goals(corpus, tmp_path):
    from vlas_policy.train.relabel import save

    rng = np.random.default_rng(0)
    n_scenes, n = 2, 6
    save({
        "static": rng.integers(0, 255, (n_scenes, 64, 64, 3), dtype=np.uint8),
        "gripper": rng.integers(0, 255, (n_scenes, 64, 64, 3), dtype=np.uint8),
        "proprio": rng.standard_normal((n_scenes, N_JOINTS + 6)).astype(np.float32),
        "episode": np.array([100, 101]), "scene": np.arange(n) % n_scenes,
        "chunk": rng.uniform(-1, 1, (n, 5, 7)).astype(np.float32),
        "instruction": np.array(["lift the red block"] * n), "knowledge": np.array([""] * n),
    }, tmp_path / "r.npz")  # fmt: skip
    log = run(cfg(tmp_path / "rl", goal_weight=1.0, relabel=str(tmp_path / "r.npz"), batch_size=8),
              corpus, speech_store=tmp_path / "s.h5", progress=False)  # fmt: skip
    assert len(log) == 4 and all(np.isfinite(r["loss"]) for r in log)


def test_dagger_rows_join_the_robot_stage_at_their_share(corpus, tmp_path):
    from vlas_policy.train.dagger import FIELDS, to_arrays
    from vlas_policy.train.relabel import save

    rng = np.random.default_rng(0)
    rows = [{
        "static": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
        "gripper": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
        "proprio": rng.standard_normal(N_JOINTS + 6).astype(np.float32),
        "chunk": rng.uniform(-1, 1, (5, 7)).astype(np.float32), "done": i == 2,
        "place": np.full(3, np.nan, np.float32), "static_labels": np.zeros((64, 64), np.uint8),
        "instruction": "lift the red block", "knowledge": "", "target": "red block",
        "family": "lift", "phase": "lift", "seed": 5, "episode": i,
    } for i in range(3)]  # fmt: skip
    assert set(rows[0]) == set(FIELDS)
    save(to_arrays(rows), tmp_path / "d.npz")
    log = run(cfg(tmp_path / "dg", dagger=[str(tmp_path / "d.npz")], dagger_share=0.5,
                  batch_size=8), corpus, speech_store=tmp_path / "s.h5", progress=False)  # fmt: skip
    assert len(log) == 4 and all(np.isfinite(r["loss"]) for r in log)
    saved = json.loads((tmp_path / "dg" / "train_config.json").read_text())
    assert saved["dagger"] == [str(tmp_path / "d.npz")] and saved["dagger_share"] == 0.5


def test_freeze_vision_keeps_the_tower_and_trains_the_rest(corpus, tmp_path):
    run(cfg(tmp_path / "a", steps=1), corpus, speech_store=tmp_path / "s.h5", progress=False)
    run(cfg(tmp_path / "b", steps=2, init_from=str(tmp_path / "a"), freeze_vision=True), corpus,
        speech_store=tmp_path / "s.h5", progress=False)  # fmt: skip
    before = load_file(str(tmp_path / "a" / "model.safetensors"))
    after = load_file(str(tmp_path / "b" / "model.safetensors"))
    changed = {k for k in before if not np.array_equal(before[k], after[k])}
    assert changed and not any(k.startswith("vision.encoder.") for k in changed)
    assert any(k.startswith("vision.projector.") for k in changed)


def test_recipe_grounds_the_tower_then_trains_the_goal_stage_with_it_frozen(tmp_path):
    from vlas_policy.train.recipe import RecipeConfig, plan

    stages = plan(RecipeConfig(goal_steps=10, ground_steps=5), tmp_path / "data", tmp_path)
    for kind, branch in (("robot", stages["vlas"]), ("vla", stages["vla"])):
        names = [s.name for s in branch]
        assert names[-3:] == [kind, f"{kind}_grounded", f"{kind}_goal"]
        ground, goal = branch[-2].cmd, branch[-1].cmd
        assert ground[ground.index("--from") + 1] == str(tmp_path / kind)
        assert goal[goal.index("--init-from") + 1] == str(tmp_path / f"{kind}_grounded")
        assert "--freeze-vision" in goal and "--relabel" in goal
    pointed = plan(RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7), tmp_path / "data",
                   tmp_path)["vlas"]  # fmt: skip
    cmd = pointed[-1].cmd
    assert pointed[-1].name == "robot_pointer" and pointed[-1].steps == 7
    assert cmd[cmd.index("--init-from") + 1] == str(tmp_path / "robot_goal")
    assert cmd[cmd.index("--pointer-labels") + 1] == str(tmp_path / "grounding.npz")
    assert cmd[cmd.index("--proprio-keep") + 1 : cmd.index("--relabel")] == [
        "tcp", "gripper_finger_joint"]  # fmt: skip
    with pytest.raises(ValueError, match="pointer_steps"):
        RecipeConfig(goal_steps=10, pointer_steps=7)
    assert "--place-weight" not in cmd and "--place-servo" not in cmd
    placed = plan(RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                               place_servo=True), tmp_path / "data", tmp_path)["vlas"][-1].cmd  # fmt: skip
    assert placed[placed.index("--place-weight") + 1] == "1.0" and "--place-servo" in placed
    with pytest.raises(ValueError, match="place_weight"):
        RecipeConfig(goal_steps=10, ground_steps=5, place_weight=1.0)
    plain = plan(RecipeConfig(goal_steps=10), tmp_path / "data", tmp_path)["vlas"]
    assert [s.name for s in plain][-2:] == ["robot", "robot_goal"]
    assert "--freeze-vision" not in plain[-1].cmd
    assert [s.name for s in plan(RecipeConfig(), tmp_path / "data", tmp_path)["vlas"]][
        -1
    ] == "robot"


def test_recipe_rolls_the_pointer_stage_out_then_trains_on_its_dagger_rows(tmp_path):
    from vlas_policy.train.recipe import RecipeConfig, plan

    rc = RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                      dagger_episodes=4, dagger_steps=3, threads=2)  # fmt: skip
    assert plan(rc, tmp_path / "data", tmp_path)["vlas"][-1].name == "robot_dagger"
    for kind, branch in (("robot", plan(rc, tmp_path / "data", tmp_path)["vlas"]),
                         ("vla", plan(rc, tmp_path / "data", tmp_path)["vla"])):  # fmt: skip
        rows, train = branch[-2], branch[-1]
        assert [rows.name, train.name] == [f"{kind}_dagger_rows", f"{kind}_dagger"]
        assert rows.cmd[rows.cmd.index("--policy") + 1] == str(tmp_path / f"{kind}_pointer")
        assert rows.cmd[rows.cmd.index("--episodes") + 1] == "4"
        assert rows.cmd[rows.cmd.index("--workers") + 1] == str(rc.dagger_workers) == "2"
        assert rows.cmd[rows.cmd.index("--threads") + 1] == "1"  # 2 threads for 2 workers
        out = rows.cmd[rows.cmd.index("--out") + 1]
        assert train.cmd[train.cmd.index("--dagger") + 1] == out and train.steps == 3
        assert train.cmd[train.cmd.index("--init-from") + 1] == str(tmp_path / f"{kind}_pointer")
        assert "--place-weight" in train.cmd and "--freeze-vision" in train.cmd
    with pytest.raises(ValueError, match="dagger"):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, dagger_steps=3)


def test_recipe_trains_the_fine_place_last_on_its_own_frames(tmp_path):
    from vlas_policy.train.recipe import RecipeConfig, plan

    rc = RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                      dagger_episodes=4, dagger_steps=3, fine_place_steps=6)  # fmt: skip
    assert plan(rc, tmp_path / "data", tmp_path)["vlas"][-1].name == "robot_fine"
    for kind in ("robot", "vla"):
        fine = plan(rc, tmp_path / "data", tmp_path)["vlas" if kind == "robot" else "vla"][-1]
        assert fine.name == f"{kind}_fine" and fine.steps == 6
        assert fine.cmd[fine.cmd.index("--from") + 1] == str(tmp_path / f"{kind}_dagger")
        assert fine.cmd[fine.cmd.index("--data") + 1] == str(tmp_path / "fine_place.npz")
    no_dagger = RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                             fine_place_steps=6)  # fmt: skip
    fine = plan(no_dagger, tmp_path / "data", tmp_path)["vlas"][-1]
    assert fine.cmd[fine.cmd.index("--from") + 1] == str(tmp_path / "robot_pointer")
    with pytest.raises(ValueError, match="fine_place_steps"):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, fine_place_steps=6)


def test_recipe_rolls_the_fine_stage_out_for_a_second_dagger_round(tmp_path):
    from vlas_policy.train.recipe import RecipeConfig, plan

    rc = RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                      dagger_episodes=4, dagger_steps=3, fine_place_steps=6,
                      fine_dagger_episodes=5, fine_dagger_steps=2, seed=3)  # fmt: skip
    assert plan(rc, tmp_path / "data", tmp_path)["vlas"][-1].name == "robot_fine_dagger"
    branch = plan(rc, tmp_path / "data", tmp_path)["vlas"]
    first, rows, train = branch[-5], branch[-2], branch[-1]
    assert [rows.name, train.name] == ["robot_fine_dagger_rows", "robot_fine_dagger"]
    assert rows.cmd[rows.cmd.index("--policy") + 1] == str(tmp_path / "robot_fine")
    assert rows.cmd[rows.cmd.index("--episodes") + 1] == "5"
    # other scenes than the first round's
    assert first.name == "robot_dagger_rows" and first.cmd[first.cmd.index("--seed") + 1] == "3"
    assert rows.cmd[rows.cmd.index("--seed") + 1] == "4"
    assert train.cmd[train.cmd.index("--init-from") + 1] == str(tmp_path / "robot_fine")
    assert train.cmd[train.cmd.index("--dagger") + 1] == str(tmp_path / "robot_fine_dagger.npz")
    assert train.steps == 2 and "--place-weight" in train.cmd and "--freeze-vision" in train.cmd
    with pytest.raises(ValueError, match="fine_dagger"):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                     fine_dagger_episodes=5, fine_dagger_steps=2)  # fmt: skip


def test_recipe_trains_the_held_pointer_then_the_destination_then_the_unseen_words(tmp_path):
    from dataclasses import fields

    from vlas_policy.train.recipe import RecipeConfig, plan
    from vlas_policy.train.servo_gate import SETTINGS

    rc = RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                      fine_place_steps=6, fine_dagger_episodes=5, fine_dagger_steps=2,
                      held_episodes=4, held_steps=3, destination_steps=9, unseen_steps=8,
                      goal_query_steps=7, grasp_height=True, drop_spot_steps=4, seed=3)  # fmt: skip
    stages = plan(rc, tmp_path / "data", tmp_path)
    for kind, spoken in (("robot", "0.5"), ("vla", "0.0")):
        branch = stages["vlas" if kind == "robot" else "vla"]
        rows, held, dest, unseen, goal, height, drop = branch[-7:]
        assert [s.name for s in branch[-7:]] == [f"{kind}_held_rows", f"{kind}_held",
                                                 f"{kind}_destination", f"{kind}_unseen_words",
                                                 f"{kind}_goal_query", f"{kind}_grasp_height",
                                                 f"{kind}_drop_spot"]  # fmt: skip
        assert drop.cmd[2] == "vlas_policy.train.drop_spot" and drop.steps == 4
        assert drop.cmd[drop.cmd.index("--from") + 1] == str(tmp_path / f"{kind}_grasp_height")
        assert drop.cmd[drop.cmd.index("--data") + 1] == str(tmp_path / "fine_place.npz")
        assert height.cmd[2:4] == ["vlas_policy.train.fine_place", "height"]
        assert height.cmd[height.cmd.index("--from") + 1] == str(tmp_path / f"{kind}_goal_query")
        assert height.cmd[height.cmd.index("--data") + 1] == str(tmp_path / "fine_place.npz")
        assert not height.done()  # fitted again on every run
        assert goal.cmd[goal.cmd.index("--from") + 1] == str(tmp_path / f"{kind}_unseen_words")
        assert goal.cmd[goal.cmd.index("--spoken") + 1] == spoken and goal.steps == 7
        assert rows.cmd[rows.cmd.index("--policy") + 1] == str(tmp_path / f"{kind}_fine_dagger")
        assert rows.cmd[rows.cmd.index("--seed") + 1] == "5"  # the third round's scenes
        assert rows.cmd[rows.cmd.index("--beta-after-grasp") + 1] == "0.6"
        assert rows.cmd[rows.cmd.index("--max-steps") + 1] == "150"
        assert "--held-pointer" in held.cmd and held.steps == 3
        assert held.cmd[held.cmd.index("--dagger") + 1] == str(tmp_path / f"{kind}_held.npz")
        assert "--held-pointer" not in branch[-8].cmd  # the fine DAgger round has none
        assert dest.cmd[dest.cmd.index("--from") + 1] == str(tmp_path / f"{kind}_held")
        assert dest.cmd[dest.cmd.index("--spoken") + 1] == spoken  # the VLA reads text only
        assert dest.cmd[dest.cmd.index("--unknown") + 1] == "0.25" and dest.steps == 9
        assert unseen.cmd[unseen.cmd.index("--from") + 1] == str(tmp_path / f"{kind}_destination")
        assert unseen.cmd[2] == "vlas_policy.train.unseen_words" and unseen.steps == 8
    plain = plan(RecipeConfig(unseen_steps=8), tmp_path / "data", tmp_path)
    assert [s.name for s in plain["vla"]] == ["text", "vla", "vla_unseen_words"]
    assert plain["vlas"][-1].cmd[plain["vlas"][-1].cmd.index("--from") + 1] == str(
        tmp_path / "robot"
    )
    with pytest.raises(ValueError, match="held_episodes"):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                     held_episodes=4, held_steps=3)  # fmt: skip
    with pytest.raises(ValueError, match="destination_steps"):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                     fine_place_steps=6, destination_steps=9)  # fmt: skip
    with pytest.raises(ValueError, match="goal_query_steps"):
        RecipeConfig(unseen_steps=8, goal_query_steps=7)  # no destination reading to join
    with pytest.raises(ValueError, match="grasp_height"):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, grasp_height=True)
    with pytest.raises(ValueError, match="drop_spot_steps"):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, drop_spot_steps=4)
    with pytest.raises(ValueError, match="carry_height"):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                     place_servo=True, fine_place_steps=6, held_episodes=4, held_steps=3,
                     carry_height=0.16)  # fmt: skip
    for setting in ("held_peak", "held_not_grasped", "held_fine"):
        with pytest.raises(ValueError, match=setting):
            RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                         place_servo=True, fine_place_steps=6, held_episodes=4, held_steps=3,
                         **{setting: True})  # fmt: skip
    for setting, value in (("grasp_retry", True), ("turn_release", 0.9)):
        with pytest.raises(ValueError, match=setting):
            RecipeConfig(**{setting: value})  # set with the gate bias
    with pytest.raises(ValueError, match="approach_lock"):  # with the gate bias and fine place
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                     place_servo=True, servo_gate_bias="1", approach_lock=0.5)  # fmt: skip
    assert set(SETTINGS) <= {f.name for f in fields(RecipeConfig)}  # each exported from it


def test_recipe_runs_the_branches_it_is_given(tmp_path, monkeypatch):
    """--branches vla trains the baseline alone; vlas alone runs the text stage it starts
    from first. Each stage's process is stood in for by one that writes a finished stage."""
    from vlas_policy.train import recipe

    ran, fail = [], None

    class Finished:
        def __init__(self, cmd, **_):
            ran.append(cmd[cmd.index("--stage") + 1] if "--stage" in cmd else cmd[2])
            if "--out" in cmd:
                out = Path(cmd[cmd.index("--out") + 1])
                (out / "resume").mkdir(parents=True)
                step = int(cmd[cmd.index("--steps") + 1])
                (out / "resume" / "progress.json").write_text(json.dumps({"step": step}))
                for f in FILES:
                    (out / f).write_text("")

        def poll(self):
            return 1 if ran[-1] == fail else 0

    monkeypatch.setattr(recipe.subprocess, "Popen", Finished)
    monkeypatch.setattr(recipe.time, "sleep", lambda s: None)
    rc = recipe.RecipeConfig(text_steps=2, asr_steps=2, robot_steps=2)
    timings = recipe.run_recipe(rc, tmp_path / "data", tmp_path / "a", ("vla",))
    assert ran == ["text", "vla"] and set(timings) == {"samples", "text", "vla", "total_wall_s"}
    assert json.loads((tmp_path / "a" / "timings.json").read_text())["runs"] == [timings]
    ran.clear()
    recipe.run_recipe(rc, tmp_path / "data", tmp_path / "b", ("vlas",))
    assert ran == ["text", "vlas_policy.train.prefill", "asr", "robot"]
    ran.clear()
    recipe.run_recipe(rc, tmp_path / "data", tmp_path / "b", recipe.BRANCHES)
    assert sorted(ran) == ["vla", "vlas_policy.train.prefill"]  # prefill is cheap when done
    assert len(json.loads((tmp_path / "b" / "timings.json").read_text())["runs"]) == 2
    fail = "vla"  # a failing stage ends the run; the times of those run so far are kept
    with pytest.raises(RuntimeError, match="vla exited 1"):
        recipe.run_recipe(rc, tmp_path / "data", tmp_path / "c", ("vla",))
    assert set(json.loads((tmp_path / "c" / "timings.json").read_text())["runs"][0]) == {
        "samples", "text", "vla", "total_wall_s"}  # fmt: skip
    with pytest.raises(SystemExit):
        recipe.main(["--data", "d", "--out", "o", "--branches", "vla", "--export", "e"])
    with pytest.raises(SystemExit):
        recipe.main(["--data", "d", "--out", "o", "--branches", "vlas", "--export-vla", "e"])


def test_recipe_export_sets_the_servo_gate_it_was_given(tmp_path):
    from vlas_description.robots import load_robot
    from vlas_policy.model.checkpoint import build, load_checkpoint, save_checkpoint
    from vlas_policy.model.config import VLASConfig
    from vlas_policy.model.processor import NormStats
    from vlas_policy.model.tokenizer import TextTokenizer
    from vlas_policy.train.recipe import RecipeConfig, export
    from vlas_policy.train.servo_gate import RECORD

    with pytest.raises(ValueError, match="place_servo"):
        RecipeConfig(servo_gate_bias="1")
    with pytest.raises(ValueError):
        RecipeConfig(goal_steps=10, ground_steps=5, pointer_steps=7, place_weight=1.0,
                     place_servo=True, servo_gate_bias="open")  # fmt: skip
    tok = TextTokenizer.train(["pick up the red block"], vocab_size=300)
    joints = list(load_robot("ur5").joint_names)
    cfg = VLASConfig(proprio_joints=joints, pointer_weight=1.0, place_weight=1.0, place_servo=True)
    model, proc = build(cfg, tok, NormStats.identity(cfg.proprio_dim))
    src = save_checkpoint(tmp_path / "run", model, proc)
    (src / "unseen_words.json").write_text("{}")  # a stage's record goes with the weights
    (tmp_path / "shipped").mkdir()
    (tmp_path / "shipped" / "destination.json").write_text("{}")  # an earlier export's
    (tmp_path / "recipe.json").write_text('{"seed": 0}')
    export(src, tmp_path / "shipped", "1.5", recipe=tmp_path / "recipe.json")
    assert (tmp_path / "shipped" / "unseen_words.json").exists()
    assert not (tmp_path / "shipped" / "destination.json").exists()
    assert (tmp_path / "shipped" / "recipe.json").read_text() == '{"seed": 0}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recipe.json", "run", "shipped"]
    assert float(load_checkpoint(tmp_path / "shipped")[0].pointer.place.gate.bias) == 1.5
    export(src, tmp_path / "shipped")  # as trained: the earlier setting does not linger
    assert not (tmp_path / "shipped" / RECORD).exists()
    assert float(load_checkpoint(tmp_path / "shipped")[0].pointer.place.gate.bias) == float(
        model.pointer.place.gate.bias
    )
