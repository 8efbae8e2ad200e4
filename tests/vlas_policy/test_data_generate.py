"""The demonstration generator on the real sim: round trip, resume, determinism, replay."""

import json

import numpy as np
import pytest
from vlas_policy.data import paraphrases
from vlas_policy.data.config import GenConfig
from vlas_policy.data.format import DataFormatError, checksum, open_shard, read_record
from vlas_policy.data.generate import generate
from vlas_policy.data.loader import DemoDataset
from vlas_policy.data.record import replay
from vlas_speech.frontend import decode_audio
from voice_rag.knowledge import render_knowledge

# Three tiny episodes in two shards: a one-stage pick, a two-stage personal task, a push.
CFG = GenConfig(
    kind="demos", episodes=3, seed=11, shard_size=2, families=("lift", "two_stage", "push")
)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    summary = generate(CFG, out, workers=2, progress=False)
    return out, summary


def by_episode(ds) -> dict[int, list]:
    """Episode index -> its records (stages) in order."""
    episodes: dict[int, list] = {}
    for j in range(len(ds)):
        episodes.setdefault(ds.metas[j]["episode"], []).append(ds[j])
    return episodes


def _checksums(path):
    with open_shard(path) as f:
        return [
            read_record(f, "demos", i).arrays["actions"].tobytes() for i in range(len(f["records"]))
        ]


def test_round_trip_through_the_loader(demos):
    out, summary = demos
    assert summary["episodes_made"] == 3 and summary["shards_made"] == 2
    ds = DemoDataset(out)
    assert len(ds) == 4  # the two-stage episode is two records
    assert [m["family"] for m in ds.metas] == ["lift", "two_stage", "two_stage", "push"]
    for ep in ds.episodes():
        t, size = ep.n_steps, CFG.image_size
        assert t > 5
        assert ep.static_rgb.shape == ep.gripper_rgb.shape == (t, size, size, 3)
        assert ep.static_rgb.dtype == np.uint8 and ep.static_rgb.std() > 5  # a real picture
        assert ep.joints.shape == (t, 7) and ep.joints.dtype == np.float32  # UR5: 6 + gripper
        assert ep.tcp_pose.shape == (t, 6) and ep.gripper.shape == (t,)
        assert ep.actions.shape == (t, 7) and np.abs(ep.actions).max() <= 1.0
        assert ep.proprio(0).shape == (13,) and ep.action_chunk(t - 1, 5).shape == (5, 7)
        np.testing.assert_allclose(ep.gripper, ep.joints[:, -1])
        assert ep.modality in ("speech", "text")
        samples, info = decode_audio(ep.speech_wav)
        assert info.source_rate == 16000 and 0.5 < len(samples) / 16000 < 10
        assert ep.knowledge == render_knowledge(ep.meta["knowledge_data"])
        assert not paraphrases.is_held_out(ep.meta["template"])
    two = [ep for ep in ds.episodes() if ep.family == "two_stage"]
    assert [ep.meta["stage"] for ep in two] == [0, 1]
    assert two[0].meta["voice"] == two[1].meta["voice"] and two[0].instruction != two[1].instruction
    for kind, obj in two[0].meta["task"]["knowledge"]["owns"].items():  # personal: knowledge
        assert f"is the {obj}." in two[0].knowledge, kind
    # The episode's instruction names the owned object only through the knowledge.
    assert two[0].meta["task"]["stages"][0]["obj"] not in two[0].instruction


def test_stats_are_written_beside_the_data(demos):
    out, _ = demos
    stats = json.loads((out / "stats.json").read_text())
    assert stats["episodes"] == 3 and stats["records"] == 4
    assert stats["families"] == {"lift": 1, "two_stage": 1, "push": 1}
    assert len(stats["action"]["q01"]) == len(stats["action"]["q99"]) == 7
    assert all(
        lo <= hi for lo, hi in zip(stats["action"]["q01"], stats["action"]["q99"], strict=True)
    )
    assert sum(stats["modality"].values()) == 3 and stats["n_voices"] >= 2


def test_recorded_actions_replay_to_the_recorded_success(demos):
    """The stored actions, stepped through a fresh sim from the stored seed, succeed alike."""
    out, _ = demos
    episodes = by_episode(DemoDataset(out))
    for parts in episodes.values():
        passed, success = replay(parts)
        assert passed == [ep.success for ep in parts]
        assert success == parts[0].meta["episode_success"]
    assert any(ep.success for parts in episodes.values() for ep in parts)


def test_rerun_skips_finished_shards_and_remakes_a_missing_one_identically(demos, tmp_path):
    out, _ = demos
    shard1 = out / "demos-00001.h5"
    before = _checksums(shard1)
    mtime0 = (out / "demos-00000.h5").stat().st_mtime_ns
    again = generate(CFG, out, workers=2, progress=False)
    assert again["shards_made"] == 0 and again["shards_skipped"] == 2
    shard1.unlink()
    (out / ".demos-00003.h5.tmp-999").write_bytes(b"half a shard")  # as a kill leaves it
    again = generate(CFG, out, workers=2, progress=False)
    assert again["shards_made"] == 1 and again["episodes_made"] == 1
    assert (out / "demos-00000.h5").stat().st_mtime_ns == mtime0
    assert _checksums(shard1) == before
    assert not list(out.glob(".*tmp*"))


def test_shard_content_depends_only_on_seed_and_index(demos, tmp_path):
    """Shard 1 made alone, in this process, equals shard 1 made by a pool worker."""
    out, _ = demos
    alone = tmp_path / "alone"
    alone.mkdir()
    from vlas_policy.data.generate import make_shard

    make_shard(CFG, 1, alone)
    with open_shard(out / "demos-00001.h5") as a, open_shard(alone / "demos-00001.h5") as b:
        ra, rb = read_record(a, "demos", 0), read_record(b, "demos", 0)
    assert checksum(ra.meta, ra.arrays) == checksum(rb.meta, rb.arrays)
    other = GenConfig(**{**CFG.to_dict(), "episodes": 3, "seed": 12})
    make_shard(other, 1, tmp_path)
    with open_shard(tmp_path / "demos-00001.h5") as c:
        assert read_record(c, "demos", 0).meta["seed"] != ra.meta["seed"]


def test_a_directory_of_another_config_is_refused(demos):
    out, _ = demos
    other = GenConfig(**{**CFG.to_dict(), "episodes": 3, "seed": 99})
    with pytest.raises(ValueError, match="another config"):
        generate(other, out, workers=1, progress=False)


def test_a_corrupted_shard_is_an_error_for_training_and_remade_on_resume(demos):
    out, _ = demos
    shard1 = out / "demos-00001.h5"  # the one-episode shard: cheap to remake
    data = shard1.read_bytes()
    shard1.write_bytes(data[: len(data) - 4096])
    with pytest.raises(DataFormatError, match="demos-00001.h5"):
        DemoDataset(out)
    again = generate(CFG, out, workers=1, progress=False)
    assert again["shards_made"] == 1
    assert len(DemoDataset(out)) == 4
