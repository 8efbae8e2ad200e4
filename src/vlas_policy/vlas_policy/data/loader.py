"""Read generated data for training: episodes and steps of demos, ASR and SQA samples.

    demos = DemoDataset("data/demos")        # validates every shard header on open
    ep = demos[0]                            # Episode: arrays (T, ...) + meta, checksum checked
    for step in demos.steps(): ...           # Step: one time step with its episode's meta
    chunk = ep.action_chunk(t, r=5)          # (5, 7) actions from t, padded at the end
    asr = AsrDataset("data/asr"); sqa = SqaDataset("data/sqa")

Every read checks the format version, the record count, the per-record lengths and the
checksum; anything wrong raises DataFormatError naming the file and the record. Files are
opened per read, so a dataset object is safe to hand to forked DataLoader workers.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from vlas_description.ee_action import ACTION_DIM

from vlas_policy.data.format import (
    DEMO_ARRAYS,
    DataFormatError,
    Record,
    check_kind,
    open_shard,
    read_header,
    read_record,
)

STATS_FILE = "stats.json"


@dataclass(frozen=True)
class Episode:
    """One scripted-expert episode; arrays are indexed by step t in 0..n_steps-1."""

    meta: dict
    static_rgb: np.ndarray  # (T, H, W, 3) uint8
    gripper_rgb: np.ndarray  # (T, H, W, 3) uint8
    joints: np.ndarray  # (T, J) float32: arm joints (rad), gripper opening (m)
    tcp_pose: np.ndarray  # (T, 6) float32: x, y, z (m), roll, pitch, yaw (rad)
    gripper: np.ndarray  # (T,) float32 opening (m)
    actions: np.ndarray  # (T, 7) float32 relative actions in [-1, 1]
    speech_wav: bytes  # WAV of the instruction in `meta["voice"]`

    @property
    def n_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def instruction(self) -> str:
        return self.meta["instruction"]

    @property
    def modality(self) -> str:
        """'speech' or 'text': how this episode's instruction is given to the model."""
        return self.meta["modality"]

    @property
    def knowledge(self) -> str:
        return self.meta["knowledge"]

    @property
    def family(self) -> str:
        return self.meta["family"]

    @property
    def success(self) -> bool:
        return bool(self.meta["success"])

    def proprio(self, t: int) -> np.ndarray:
        """(J + 6,) float32: joints then TCP pose at step t."""
        return np.concatenate([self.joints[t], self.tcp_pose[t]]).astype(np.float32)

    def action_chunk(self, t: int, r: int) -> np.ndarray:
        """(r, 7) actions from step t; past the end, hold still with the last gripper command."""
        if not 0 <= t < self.n_steps:
            raise IndexError(f"step {t} outside 0..{self.n_steps - 1}")
        chunk = self.actions[t : t + r]
        if len(chunk) < r:
            hold = np.zeros((r - len(chunk), ACTION_DIM), dtype=np.float32)
            hold[:, 6] = self.actions[-1, 6]
            chunk = np.concatenate([chunk, hold])
        return chunk

    @classmethod
    def from_record(cls, rec: Record) -> Episode:
        a = rec.arrays
        return cls(rec.meta, *(a[name] for name in DEMO_ARRAYS), speech_wav=rec.speech_wav)


@dataclass(frozen=True)
class Step:
    """One time step of an episode: what the model sees and the action the expert took."""

    episode: Episode
    t: int

    @property
    def static_rgb(self) -> np.ndarray:
        return self.episode.static_rgb[self.t]

    @property
    def gripper_rgb(self) -> np.ndarray:
        return self.episode.gripper_rgb[self.t]

    @property
    def proprio(self) -> np.ndarray:
        return self.episode.proprio(self.t)

    @property
    def action(self) -> np.ndarray:
        return self.episode.actions[self.t]


@dataclass(frozen=True)
class AsrSample:
    """Stage I: a spoken sentence and its transcript."""

    text: str
    voice: str
    speech_wav: bytes
    meta: dict


@dataclass(frozen=True)
class SqaSample:
    """Stage II: a spoken question about a scene image, with the text answer."""

    question: str
    answer: str
    category: str  # color | position | count | ownership
    knowledge: str  # the asker's knowledge as the policy sees it ('' when not needed)
    static_rgb: np.ndarray  # (H, W, 3) uint8
    gripper_rgb: np.ndarray  # (H, W, 3) uint8
    speech_wav: bytes
    meta: dict


class ShardedDataset:
    """Records of one kind across the shards of a directory, in shard then record order.

    Subclasses set `kind` and `sample` (Record -> the kind's sample object).
    """

    kind: str
    sample: Callable[[Record], object]

    def __init__(self, root: str | Path, successful_only: bool = False):
        """`successful_only` keeps the demos whose expert reached the goal (others: all)."""
        self.root = Path(root)
        check_kind(self.kind)
        paths = sorted(self.root.glob(f"{self.kind}-*.h5"))
        if not paths:
            raise DataFormatError(f"{self.root}: no {self.kind}-*.h5 shards")
        self._index: list[tuple[Path, int]] = []
        self.metas: list[dict] = []  # per record, read once (attributes only, no arrays)
        self.configs: list[dict] = []
        for path in paths:
            with open_shard(path) as f:
                header = read_header(f, self.kind)
                for i in range(header.n_records):
                    self.metas.append(read_record(f, self.kind, i, names=()).meta)
                    self._index.append((path, i))
            self.configs.append(header.config)
        if successful_only:
            keep = [j for j, m in enumerate(self.metas) if m.get("success", True)]
            self._index = [self._index[j] for j in keep]
            self.metas = [self.metas[j] for j in keep]

    def __len__(self) -> int:
        return len(self._index)

    def __getitem__(self, j: int):
        """Record j as this kind's sample type (checksum verified)."""
        return self.sample(self.record(j))

    def __iter__(self):
        for j in range(len(self)):
            yield self[j]

    def record(self, j: int, names: tuple[str, ...] | None = None) -> Record:
        """Record j; `names` reads only those arrays (no checksum check: it needs them all)."""
        path, i = self._index[j]
        with open_shard(path) as f:
            return read_record(f, self.kind, i, names)

    def meta(self, j: int) -> dict:
        return self.metas[j]

    @cached_property
    def stats(self) -> dict | None:
        """The stats.json beside the shards (stats.py), or None before it is written."""
        p = self.root / STATS_FILE
        return json.loads(p.read_text()) if p.is_file() else None


class DemoDataset(ShardedDataset):
    kind = "demos"
    sample = staticmethod(Episode.from_record)

    def episodes(self) -> Iterator[Episode]:
        yield from self

    def steps(self) -> Iterator[Step]:
        for ep in self.episodes():
            for t in range(ep.n_steps):
                yield Step(ep, t)

    def actions(self, j: int) -> np.ndarray:
        """(T, 7) actions of episode j without reading its images."""
        return self.record(j, names=("actions",)).arrays["actions"]


class AsrDataset(ShardedDataset):
    kind = "asr"

    @staticmethod
    def sample(rec: Record) -> AsrSample:
        return AsrSample(rec.meta["text"], rec.meta["voice"], rec.speech_wav, rec.meta)


class SqaDataset(ShardedDataset):
    kind = "sqa"

    @staticmethod
    def sample(rec: Record) -> SqaSample:
        m = rec.meta
        return SqaSample(
            m["question"], m["answer"], m["category"], m["knowledge"],
            rec.arrays["static_rgb"], rec.arrays["gripper_rgb"], rec.speech_wav, m,
        )  # fmt: skip


DATASETS = {"demos": DemoDataset, "asr": AsrDataset, "sqa": SqaDataset}


def open_dataset(root: str | Path, kind: str) -> ShardedDataset:
    return DATASETS[check_kind(kind)](root)
