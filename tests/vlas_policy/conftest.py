"""The limit check every /joint_cmd test applies (finite differences at the cycle period), and
a tiny checkpoint with every head the default has, for the stages that train one part of it."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

DEMOS_FIXTURE = Path(__file__).parent / "fixtures" / "data_demos"

# Relative tolerance on each limit. ruckig's trajectories are exactly jerk-limited and C2 at
# the cycle boundaries, so finite differences only see float rounding (about 1e-9 here).
LIMIT_RTOL = 1e-6


def limit_ratios(positions, dt, limits, start=None) -> dict:
    """Largest |value| / limit for position (as overshoot), velocity, acceleration and jerk.

    `start` (a state at rest before the first sample) is prepended three times, so the first
    samples are checked against standing still.
    """
    p = np.asarray(positions, dtype=float)
    if start is not None:
        p = np.vstack([np.tile(np.asarray(start, dtype=float), (3, 1)), p])
    span = limits.upper - limits.lower
    over = np.maximum(limits.lower - p, p - limits.upper) / span
    return {
        "position": float(np.max(over, initial=-1.0)) + 1.0,  # <= 1: inside
        "velocity": float(np.max(np.abs(np.diff(p, 1, axis=0)) / dt / limits.velocity)),
        "acceleration": float(np.max(np.abs(np.diff(p, 2, axis=0)) / dt**2 / limits.acceleration)),
        "jerk": float(np.max(np.abs(np.diff(p, 3, axis=0)) / dt**3 / limits.jerk)),
    }


def assert_within_limits(positions, dt, limits, start=None, scale=1.0):
    ratios = limit_ratios(positions, dt, limits, start)
    for key, r in ratios.items():
        bound = 1.0 if key == "position" else scale
        assert r <= bound * (1.0 + LIMIT_RTOL), f"{key} limit exceeded: {r:.9f} x limit"
    return ratios


@pytest.fixture
def within_limits():
    return assert_within_limits


def _tokenizer(metas):
    from vlas_policy.model.processor import MARKERS
    from vlas_policy.model.tokenizer import TextTokenizer

    return TextTokenizer.train([*MARKERS, *(m["instruction"] for m in metas),
                                *(m["knowledge"] for m in metas)], vocab_size=300)  # fmt: skip


@pytest.fixture
def tiny_full_checkpoint(tmp_path):
    """A tiny model with the default's heads (pointer, place, fine place, held pointer,
    destination), saved to `<tmp>/src`, and `<tmp>/data/demos` linked to the demo fixture."""
    from vlas_description.robots import load_robot
    from vlas_policy.data.loader import DemoDataset
    from vlas_policy.model.checkpoint import build, save_checkpoint
    from vlas_policy.model.config import VisionConfig, VLASConfig
    from vlas_policy.model.processor import NormStats
    from vlas_policy.train.destination import classes_of
    from vlas_policy.train.fine_place import jaws_reading

    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "demos").symlink_to(DEMOS_FIXTURE.resolve())
    ds = DemoDataset(DEMOS_FIXTURE, successful_only=True)
    tok = _tokenizer(ds.metas)
    cfg = VLASConfig(proprio_joints=list(load_robot("ur5").joint_names),
                     vision=VisionConfig(token_pool=2), pointer_weight=1, place_weight=1,
                     place_servo=True)  # fmt: skip
    model, proc = build(cfg, tok, NormStats.identity(cfg.proprio_dim), seed=3)
    model.enable_fine_place(*jaws_reading(cfg, proc.stats)[:2])
    model.enable_held_pointer()
    model.enable_destination(classes_of(ds.metas))  # ["right", "tray"]
    save_checkpoint(tmp_path / "src", model.eval(), proc)
    return SimpleNamespace(model=model, proc=proc, tok=tok, cfg=cfg, ds=ds, src=tmp_path / "src",
                           data=tmp_path / "data")  # fmt: skip


@pytest.fixture(scope="session")
def fine_frames(tmp_path_factory):
    """Labeled frames of 24 sampled training scenes, as `fine_place build` makes them, saved:
    (path, the arrays)."""
    from vlas_policy.train.fine_place import build_frames
    from vlas_policy.train.relabel import save

    path = tmp_path_factory.mktemp("fine") / "frames.npz"
    data = build_frames(scenes=24, robot="ur5", previews=2, max_steps=20, size=64, seed=3,
                        progress=False)  # fmt: skip
    save(data, path)
    return path, data
