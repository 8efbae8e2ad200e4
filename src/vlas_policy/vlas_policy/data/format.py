"""The on-disk format of the cell's generated data, version 1: one HDF5 file per shard.

A dataset directory holds shards `{kind}-{k:05d}.h5` (kind: demos, asr or sqa), a
`stats.json` beside them and nothing else the loader reads. Each shard:

    /                      attrs: format_version (int), kind, shard_index, n_records,
                                  n_episodes (generator episodes; a two-stage demo is two
                                  records), config (JSON of the generator config)
    /records/{i:05d}       one group per record (an episode, or one ASR / SQA sample)
        attrs: meta        JSON object (fields below), n_steps (int), checksum (hex sha256)
        datasets           per kind, below; the speech clip is `speech_wav`, uint8 (bytes,)

demos (one scripted-expert episode, T steps):
    static_rgb   (T, H, W, 3) uint8   static camera view at each step, before the action
    gripper_rgb  (T, H, W, 3) uint8   gripper camera view
    joints       (T, J) float32       measured arm joints (rad), then the gripper opening (m)
    tcp_pose     (T, 6) float32       TCP [x, y, z, roll, pitch, yaw] in base_link (m, rad)
    gripper      (T,) float32         gripper opening (m, per finger)
    actions      (T, 7) float32       the 7-D relative action executed at the step, in [-1, 1]
    speech_wav   (B,) uint8           WAV bytes of the spoken instruction
    meta: robot, family, task (task params), instruction, template, modality (text|speech),
          voice (voice key), speaker, knowledge, success, seed, episode, image_size
asr (Stage I): speech_wav; meta: text, voice, seed, record
sqa (Stage II): static_rgb, gripper_rgb (H, W, 3) uint8, speech_wav;
    meta: question, answer, category (color|position|count|ownership), voice, speaker,
          knowledge, seed, record

The checksum is the sha256 of the canonical meta JSON followed by every dataset's bytes in
sorted name order, so a flipped bit in the data or the meta is caught on read. Shards are
written to a temporary name and renamed when complete, so a finished shard is never partial;
a truncated or damaged file still raises DataFormatError naming the file and what is wrong.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

FORMAT_VERSION = 1
KINDS = ("demos", "asr", "sqa")
RECORDS_GROUP = "records"
DEMO_ARRAYS = ("static_rgb", "gripper_rgb", "joints", "tcp_pose", "gripper", "actions")
SPEECH_KEY = "speech_wav"
# Image arrays compress well (flat sim colors); gzip level 4 is the speed/size balance.
_IMAGE_COMPRESSION = {"compression": "gzip", "compression_opts": 4}


class DataFormatError(ValueError):
    """A shard that cannot be trusted: wrong version, truncated, corrupted, or inconsistent."""


@dataclass(frozen=True)
class Record:
    """One stored record: its meta (a JSON object) and its arrays by name."""

    meta: dict
    arrays: dict[str, np.ndarray]

    @property
    def speech_wav(self) -> bytes:
        return self.arrays[SPEECH_KEY].tobytes()


def shard_name(kind: str, index: int) -> str:
    check_kind(kind)
    return f"{kind}-{index:05d}.h5"


def check_kind(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return kind


def wav_array(wav: bytes) -> np.ndarray:
    return np.frombuffer(bytes(wav), dtype=np.uint8)


def checksum(meta: dict, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(canonical_json(meta).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def canonical_json(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def write_shard(
    path: Path, kind: str, index: int, records: list[Record], config: dict, n_episodes: int
) -> None:
    """Write a complete shard atomically: a temporary file, fsync, then rename over `path`.

    `n_episodes` counts generator episodes; a two-stage demo episode is two records.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["kind"] = check_kind(kind)
            f.attrs["shard_index"] = int(index)
            f.attrs["n_records"] = len(records)
            f.attrs["n_episodes"] = int(n_episodes)
            f.attrs["config"] = canonical_json(config)
            group = f.create_group(RECORDS_GROUP)
            for i, rec in enumerate(records):
                g = group.create_group(f"{i:05d}")
                for name, a in rec.arrays.items():
                    a = np.ascontiguousarray(a)
                    opts = _IMAGE_COMPRESSION if a.dtype == np.uint8 and a.ndim >= 3 else {}
                    g.create_dataset(name, data=a, **opts)
                g.attrs["meta"] = canonical_json(rec.meta)
                g.attrs["n_steps"] = _n_steps(kind, rec.arrays)
                g.attrs["checksum"] = checksum(rec.meta, rec.arrays)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _n_steps(kind: str, arrays: dict[str, np.ndarray]) -> int:
    return int(arrays["actions"].shape[0]) if kind == "demos" else 1


@dataclass(frozen=True)
class ShardHeader:
    path: Path
    kind: str
    index: int
    n_records: int
    n_episodes: int
    config: dict


def _fail(path: Path, what: str) -> DataFormatError:
    return DataFormatError(f"{path}: {what}")


def open_shard(path: Path) -> h5py.File:
    """Open a shard read-only; a file that is not (or no longer) valid HDF5 raises clearly."""
    path = Path(path)
    if not path.is_file():
        raise _fail(path, "no such shard file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise _fail(path, f"not a readable HDF5 shard (truncated or corrupted?): {exc}") from exc


def read_header(f: h5py.File, expect_kind: str | None = None) -> ShardHeader:
    """Validate the root attributes and the record count; no record data is read."""
    path = Path(f.filename)
    try:
        version = int(f.attrs["format_version"])
        kind = str(f.attrs["kind"])
        header = ShardHeader(
            path, kind, int(f.attrs["shard_index"]), int(f.attrs["n_records"]),
            int(f.attrs["n_episodes"]), json.loads(str(f.attrs["config"])),
        )  # fmt: skip
        n_groups = len(f[RECORDS_GROUP])
    except (KeyError, OSError, ValueError) as exc:
        raise _fail(path, f"missing or unreadable shard attributes: {exc}") from exc
    if version != FORMAT_VERSION:
        raise _fail(path, f"format_version {version}, this loader reads {FORMAT_VERSION}")
    if expect_kind is not None and kind != expect_kind:
        raise _fail(path, f"kind {kind!r}, expected {expect_kind!r}")
    if n_groups != header.n_records:
        raise _fail(path, f"holds {n_groups} records, header says {header.n_records}")
    return header


def read_record(f: h5py.File, kind: str, i: int, names: tuple[str, ...] | None = None) -> Record:
    """Read record `i`; with `names` None every array is read and the checksum verified."""
    path = Path(f.filename)
    key = f"{RECORDS_GROUP}/{i:05d}"
    try:
        g = f[key]
        meta = json.loads(str(g.attrs["meta"]))
        n_steps = int(g.attrs["n_steps"])
        want = tuple(g.keys()) if names is None else names
        arrays = {name: g[name][()] for name in want}
        stored = str(g.attrs["checksum"])
    except (KeyError, OSError, ValueError, RuntimeError) as exc:
        raise _fail(path, f"record {i} is unreadable (truncated or corrupted?): {exc}") from exc
    lengths = {n: a.shape[0] for n, a in arrays.items() if n in DEMO_ARRAYS}
    if kind == "demos" and any(v != n_steps for v in lengths.values()):
        raise _fail(path, f"record {i}: array lengths {lengths} != n_steps {n_steps}")
    if names is None and checksum(meta, arrays) != stored:
        raise _fail(path, f"record {i}: checksum mismatch, the data is corrupted")
    return Record(meta, arrays)


def shard_is_complete(path: Path, kind: str, n_episodes: int, config: dict) -> bool:
    """True when `path` is a finished shard of this kind, size and generator config (resume)."""
    try:
        with open_shard(path) as f:
            h = read_header(f, kind)
    except DataFormatError:
        return False
    return h.n_episodes == n_episodes and h.config == config
