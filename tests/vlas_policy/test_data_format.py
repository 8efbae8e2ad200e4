"""The shard format: round trip, and every kind of damage caught with a clear error."""

import dataclasses
from pathlib import Path

import h5py
import numpy as np
import pytest
from vlas_policy.data import format as fmt
from vlas_policy.data.loader import DemoDataset
from vlas_policy.data.record import replay

T = 12


def _record(seed: int) -> fmt.Record:
    rng = np.random.default_rng(seed)
    arrays = {
        "static_rgb": rng.integers(0, 256, (T, 16, 16, 3), dtype=np.uint8),
        "gripper_rgb": rng.integers(0, 256, (T, 16, 16, 3), dtype=np.uint8),
        "joints": rng.normal(size=(T, 7)).astype(np.float32),
        "tcp_pose": rng.normal(size=(T, 6)).astype(np.float32),
        "gripper": rng.uniform(0, 0.04, T).astype(np.float32),
        "actions": rng.uniform(-1, 1, (T, 7)).astype(np.float32),
        "speech_wav": fmt.wav_array(b"RIFF" + rng.bytes(64)),
    }
    meta = {"family": "lift", "success": True, "seed": seed, "instruction": "lift the red block"}
    return fmt.Record(meta, arrays)


@pytest.fixture
def shard(tmp_path) -> Path:
    path = tmp_path / fmt.shard_name("demos", 0)
    fmt.write_shard(path, "demos", 0, [_record(1), _record(2)], {"seed": 0}, n_episodes=2)
    return path


def test_round_trip_keeps_every_array_and_the_meta(shard):
    ds = DemoDataset(shard.parent)
    assert len(ds) == 2
    for j, seed in enumerate((1, 2)):
        want = _record(seed)
        ep = ds[j]
        assert ep.meta == want.meta
        assert ep.speech_wav == want.speech_wav
        for name in fmt.DEMO_ARRAYS:
            np.testing.assert_array_equal(getattr(ep, name), want.arrays[name])
    assert ds[0].action_chunk(T - 2, 5).shape == (5, 7)
    assert not list(shard.parent.glob(".*tmp*")), "the temporary file must be renamed away"


def _flip_byte(path: Path, offset: int) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        b = f.read(1)
        f.seek(offset)
        f.write(bytes([b[0] ^ 0xFF]))


def test_a_flipped_byte_in_raw_data_fails_the_checksum(shard):
    with h5py.File(shard, "r") as f:
        offset = f["records/00001/actions"].id.get_offset()  # contiguous, uncompressed
    _flip_byte(shard, offset + 5)
    ds = DemoDataset(shard.parent)
    ds[0]  # the other record is intact
    with pytest.raises(fmt.DataFormatError, match="record 1: checksum mismatch"):
        ds[1]


def test_a_flipped_byte_in_compressed_images_is_an_error(shard):
    with h5py.File(shard, "r") as f:
        chunk = f["records/00000/static_rgb"].id.get_chunk_info(0)
    _flip_byte(shard, chunk.byte_offset + chunk.size // 2)
    with pytest.raises(fmt.DataFormatError, match="record 0"):
        DemoDataset(shard.parent)[0]


def test_a_truncated_shard_is_refused_on_open(shard):
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(fmt.DataFormatError, match="truncated or corrupted"):
        DemoDataset(shard.parent)


def test_another_format_version_is_refused(shard):
    with h5py.File(shard, "r+") as f:
        f.attrs["format_version"] = fmt.FORMAT_VERSION + 1
    with pytest.raises(fmt.DataFormatError, match="format_version"):
        DemoDataset(shard.parent)


def test_a_missing_record_is_detected(shard):
    with h5py.File(shard, "r+") as f:
        del f["records/00001"]
    with pytest.raises(fmt.DataFormatError, match="holds 1 records, header says 2"):
        DemoDataset(shard.parent)


def test_inconsistent_lengths_are_detected(shard):
    with h5py.File(shard, "r+") as f:
        f["records/00000"].attrs["n_steps"] = T + 1
    with pytest.raises(fmt.DataFormatError, match="n_steps"):
        DemoDataset(shard.parent)[0]


def test_resume_rule_accepts_only_a_complete_shard_of_the_same_config(shard):
    assert fmt.shard_is_complete(shard, "demos", 2, {"seed": 0})
    assert not fmt.shard_is_complete(shard, "demos", 3, {"seed": 0})
    assert not fmt.shard_is_complete(shard, "demos", 2, {"seed": 1})
    assert not fmt.shard_is_complete(shard.with_name("demos-00009.h5"), "demos", 2, {"seed": 0})


FIXTURE = Path(__file__).parent / "fixtures" / "data_demos"


def test_the_committed_fixture_reads_with_the_documented_layout():
    """Regenerate with scripts/make_data_fixture.py after a format change."""
    ds = DemoDataset(FIXTURE)
    assert len(ds) == 4 and ds.stats["episodes"] == 3 and ds.stats["records"] == 4
    assert [m["family"] for m in ds.metas] == ["lift", "ownership", "two_stage", "two_stage"]
    for ep in ds.episodes():  # every checksum verifies on read
        t = ep.n_steps
        assert ep.static_rgb.dtype == ep.gripper_rgb.dtype == np.uint8
        assert ep.static_rgb.shape == ep.gripper_rgb.shape == (t, 64, 64, 3)
        for name, width in (("joints", 7), ("tcp_pose", 6), ("actions", 7)):
            arr = getattr(ep, name)
            assert arr.dtype == np.float32 and arr.shape == (t, width), name
        assert ep.gripper.shape == (t,) and ep.speech_wav[:4] == b"RIFF"
        assert set(ep.meta) >= {
            "robot", "family", "task", "instruction", "template", "modality", "voice",
            "speaker", "knowledge", "success", "seed", "episode", "stage",
        }  # fmt: skip
    assert ds[1].knowledge  # the ownership task's speaker knowledge


def test_the_committed_fixture_replays_to_its_recorded_success():
    """Stored episodes, replayed action by action through today's sim, reach the stage and
    task success recorded with them. A failure means the sim's physics, the task library or
    the action semantics changed since the data was made: regenerate the data (and this
    fixture with scripts/make_data_fixture.py)."""
    ds = DemoDataset(FIXTURE)
    episodes: dict[int, list] = {}
    for j in range(len(ds)):
        episodes.setdefault(ds.metas[j]["episode"], []).append(ds[j])
    assert len(episodes) == 3
    for parts in episodes.values():
        passed, success = replay(parts)
        assert passed == [ep.success for ep in parts], parts[0].family
        assert success == parts[0].meta["episode_success"], parts[0].family
    assert sum(parts[0].meta["episode_success"] for parts in episodes.values()) >= 2
    # The check can fail: the lift with its gripper never closing does not succeed.
    lift = episodes[0][0]
    assert lift.family == "lift" and lift.success
    open_hand = lift.actions.copy()
    open_hand[:, 6] = 1.0
    assert replay([dataclasses.replace(lift, actions=open_hand)]) == ([False], False)
