"""DAgger rows on the real sim: the expert's labels from a policy's states, resumable, and
readable as training rows."""

from __future__ import annotations

import numpy as np
import pytest
from sim_bridge.cell import SimCell
from sim_bridge.expert import ScriptedExpert
from vlas_policy.model.checkpoint import load_checkpoint, tiny_checkpoint
from vlas_policy.train import dagger
from vlas_policy.train.relabel import load_table


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("tiny") / "ckpt", robot="ur5", seed=0)


COLLECT = {"seed": 3, "beta": 0.5, "max_steps": 25, "families": ["lift", "place_tray"],
           "save_every": 1, "progress": False}  # fmt: skip


@pytest.fixture(scope="module")
def collected(policy_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("dagger") / "rows.npz"
    dagger.collect(policy_dir, out, episodes=2, **COLLECT)
    with np.load(out) as f:
        return out, {k: f[k] for k in f.files}


def test_the_first_label_is_the_experts_own_first_chunk(collected):
    _, d = collected
    first = np.flatnonzero(d["episode"] == 0)[0]
    cell = SimCell("ur5", camera_size=(64, 64))
    try:
        cell.reset(seed=int(d["seed"][first]), family=str(d["family"][first]))
        np.testing.assert_array_equal(cell.observe().static_rgb, d["static"][first])
        expert = ScriptedExpert(cell)
        own = []
        for _ in range(5):
            own.append(expert.act())
            cell.step_action(own[-1])
    finally:
        cell.close()
    np.testing.assert_allclose(d["chunk"][first], np.stack(own), atol=1e-5)
    assert d["phase"][first] == "approach" and np.isfinite(d["place"][first]).all()


def test_rows_are_labeled_states_of_both_episodes(collected):
    _, d = collected
    assert set(d["episode"]) == {0, 1} and set(d["family"]) == {"lift", "place_tray"}
    n = len(d["scene"])
    assert d["static"].shape == (n, 64, 64, 3) and d["chunk"].shape == (n, 5, 7)
    assert np.abs(d["chunk"]).max() <= 1.0
    pre = np.isin(d["phase"], dagger.PRE_GRASP)
    # The named object's pixels are labeled while it is still to be reached, and only then.
    assert all((d["static_labels"][i] > 0).any() for i in np.flatnonzero(pre))
    assert not d["static_labels"][~pre].any()
    # Successive states of an episode differ: the rollout moved the arm.
    assert len({d["proprio"][i].tobytes() for i in range(n)}) > 2


def assert_same_rows(path, d):
    with np.load(path) as f:
        for k in ("chunk", "proprio", "instruction", "episode", "static"):
            np.testing.assert_array_equal(f[k], d[k])


def test_a_resumed_collection_equals_an_uninterrupted_one(policy_dir, collected, tmp_path):
    _, d = collected
    out = tmp_path / "cut.npz"
    dagger.collect(policy_dir, out, episodes=1, **COLLECT)
    dagger.collect(policy_dir, out, episodes=2, **COLLECT)
    assert_same_rows(out, d)


def test_two_worker_processes_give_the_same_file(policy_dir, collected, tmp_path):
    _, d = collected
    out = tmp_path / "two.npz"
    dagger.collect(policy_dir, out, episodes=2, workers=2, **COLLECT)
    assert_same_rows(out, d)


def test_rows_load_as_training_rows_with_pointer_labels(policy_dir, collected):
    path, d = collected
    _, proc = load_checkpoint(policy_dir)
    table = load_table(path, proc, labels={})
    assert len(table) == len(d["scene"]) and table.place is not None
    pre = np.isin(d["phase"], dagger.PRE_GRASP[:3])
    assert (table.pointer[pre].sum(1) > 0.99).all() and not table.pointer[~pre].any()
    carried = np.isin(d["phase"], dagger.CARRIED) & (d["family"] == "place_tray")
    assert np.isfinite(table.place[pre | carried]).all()
    assert np.isnan(table.place[~(pre | carried)]).all()


EXPERT_ROLLOUT = {**COLLECT, "beta": 1.0, "max_steps": 120, "families": ["place_tray"]}


def _rollout(policy_dir, out, share: float) -> dict:
    dagger.collect(policy_dir, out, episodes=1, beta_after_grasp=share, **EXPERT_ROLLOUT)
    with np.load(out) as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="module")
def expert_rows(policy_dir, tmp_path_factory):
    """The expert's own place_tray episode (it executes every chunk), as DAgger rows."""
    out = tmp_path_factory.mktemp("expert") / "rows.npz"
    return out, _rollout(policy_dir, out, 1.0)


def test_held_rows_point_at_the_experts_release_over_the_tray(policy_dir, expert_rows):
    from dataclasses import replace

    from sim_bridge.scene import TRAY_HALF
    from vlas_policy.model.processor import VLASProcessor
    from vlas_policy.train.pointer_labels import holding

    path, d = expert_rows
    _, proc = load_checkpoint(policy_dir)
    cfg = replace(proc.cfg, pointer_weight=1.0, place_weight=1.0, fine_place=True,
                  held_pointer=True)  # fmt: skip
    plain = load_table(path, proc, labels={})
    table = load_table(path, VLASProcessor(cfg, proc.tok, proc.stats), labels={})
    held = np.isin(d["phase"], dagger.CARRIED) & holding(d["proprio"], cfg)
    assert held.sum() >= 5 and not plain.pointer[held].any()  # the held pointer's own labels
    np.testing.assert_allclose(table.pointer[held].sum(1), 1.0, rtol=1e-5)
    np.testing.assert_array_equal(table.pointer[~held], plain.pointer[~held])
    cell = SimCell("ur5", camera_size=(64, 64))
    try:
        cell.reset(seed=int(d["seed"][0]), family="place_tray")
        tray = cell.scene.tray_xy
    finally:
        cell.close()
    # where the expert lets the block go: over the tray, whatever the arm does meanwhile
    assert (np.abs(table.place[held][:, :2] - tray) < TRAY_HALF[:2]).all()


def test_past_the_grasp_the_expert_executes_its_own_share(policy_dir, expert_rows, tmp_path):
    """The expert executes every chunk up to the grasp (beta 1); past it, beta_after_grasp 1
    goes on with the expert's own episode and 0 hands the arm to the policy."""
    expert, handed = expert_rows[1], _rollout(policy_dir, tmp_path / "handed.npz", 0.0)
    k = int(np.flatnonzero(~np.isin(expert["phase"], dagger.PRE_GRASP))[0])
    # The expert's own episode carries the block to the tray and lowers it there.
    assert k > 0 and "lower" in expert["phase"][k:] and len(expert["phase"]) > k + 1
    np.testing.assert_array_equal(handed["proprio"][: k + 1], expert["proprio"][: k + 1])
    moved_otherwise = len(handed["phase"]) == k + 1 or not np.array_equal(
        handed["proprio"][k + 1], expert["proprio"][k + 1]
    )
    assert moved_otherwise
