"""Home-pose relabeling on the real sim, from the committed demo fixture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sim_bridge.cell import SimCell
from sim_bridge.tasks import Task
from vlas_policy.data.loader import DemoDataset
from vlas_policy.model.checkpoint import build
from vlas_policy.model.config import VLASConfig
from vlas_policy.model.processor import MARKERS, NormStats
from vlas_policy.model.tokenizer import TextTokenizer
from vlas_policy.train.relabel import load_table, relabel_samples, save

FIXTURE = Path(__file__).parent / "fixtures" / "data_demos"


@pytest.fixture(scope="module")
def samples():
    return relabel_samples(DemoDataset(FIXTURE), r=5, robot="ur5", progress=False)


def test_every_object_of_every_first_stage_scene_gets_a_chunk_towards_it(samples):
    ds = DemoDataset(FIXTURE)
    firsts = [m for m in ds.metas if m["stage"] == 0]
    assert len(samples["static"]) == len(firsts)  # the two-stage's second record is skipped
    cell = SimCell("ur5", camera_size=(64, 64))
    try:
        for s, meta in enumerate(firsts):
            cell.reset(seed=meta["seed"], task=Task.from_dict(meta["task"]))
            names = cell.scene.object_names()
            rows = np.flatnonzero(samples["scene"] == s)
            assert len(rows) == 2 * len(names)  # a plain and an owned phrasing per object
            tcp = cell.observe(images=False).tcp.pos
            for k, obj in enumerate(names):
                first = samples["chunk"][rows[2 * k], 0]
                to_obj = cell.scene.pose(obj).pos[:2] - tcp[:2]
                if np.linalg.norm(to_obj) > 0.05:  # the first move heads for the object
                    assert np.dot(first[:2], to_obj) > 0.5 * np.linalg.norm(first[:2]) * \
                        np.linalg.norm(to_obj)  # fmt: skip
                owned = rows[2 * k + 1]
                assert list(samples["target"][rows[2 * k : 2 * k + 2]]) == [obj, obj]
                assert obj in str(samples["knowledge"][owned])
                assert obj not in str(samples["instruction"][owned])  # called by its alias
    finally:
        cell.close()


def test_saved_samples_load_as_table_rows_without_held_out_scenes(samples, tmp_path):
    save(samples, tmp_path / "relabel.npz")
    tok = TextTokenizer.train([*MARKERS, "lift the red block"], vocab_size=200)
    cfg = VLASConfig(proprio_joints=[f"j{i}" for i in range(7)])
    _, proc = build(cfg, tok, NormStats.identity(cfg.proprio_dim))
    table = load_table(tmp_path / "relabel.npz", proc)
    assert len(table) == len(samples["scene"]) and np.isnan(table.goal).all()
    assert table.image.shape[1:] == (64, 64, 3) and not table.done.any()
    first = int(samples["episode"][0])
    fewer = load_table(tmp_path / "relabel.npz", proc, exclude={first})
    assert len(fewer) == len(table) - int((samples["scene"] == 0).sum())
