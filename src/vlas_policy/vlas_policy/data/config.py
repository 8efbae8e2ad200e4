"""Data generation config: one validated dataclass, stored in every shard it produced.

Record g of a dataset depends only on (config, g): its random stream is seeded from
(seed, kind, g), so shard k (records k*shard_size ...) is the same whoever makes it, in
whatever order, on however many workers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from vlas_policy.data.format import KINDS

ROBOTS = ("ur5", "panda")


def _check(cond: bool, name: str, value, why: str) -> None:
    if not cond:
        raise ValueError(f"{name}={value!r}: {why}")


@dataclass(frozen=True)
class GenConfig:
    kind: str = "demos"
    episodes: int = 2000  # records in the dataset (episodes, ASR clips or SQA questions)
    seed: int = 0
    shard_size: int = 10  # records per shard file: what a killed run can lose at most
    robots: tuple[str, ...] = ("ur5",)  # drawn uniformly per episode
    families: tuple[str, ...] = ()  # task families to draw from; () = all the sim offers
    image_size: int = 64  # per camera view, square
    speech_fraction: float = 0.5  # share of demos whose instruction is given as speech
    max_steps: int = 0  # step cap per episode; 0 = the task's own limit

    def __post_init__(self):
        _check(self.kind in KINDS, "kind", self.kind, f"one of {KINDS}")
        _check(self.episodes >= 1, "episodes", self.episodes, "must be >= 1")
        _check(self.shard_size >= 1, "shard_size", self.shard_size, "must be >= 1")
        _check(0 <= self.seed < 2**63, "seed", self.seed, "must be in [0, 2**63)")
        _check(
            len(self.robots) > 0 and set(self.robots) <= set(ROBOTS),
            "robots", self.robots, f"a non-empty subset of {ROBOTS}",
        )  # fmt: skip
        _check(16 <= self.image_size <= 512, "image_size", self.image_size, "in 16..512 px")
        _check(
            0.0 <= self.speech_fraction <= 1.0, "speech_fraction", self.speech_fraction, "in [0, 1]"
        )
        _check(self.max_steps >= 0, "max_steps", self.max_steps, "must be >= 0")
        if self.families:
            from sim_bridge.tasks import FAMILIES

            _check(self.kind == "demos", "families", self.families, "only for kind 'demos'")
            _check(
                set(self.families) <= set(FAMILIES),
                "families",
                self.families,
                f"must be among {FAMILIES}",
            )
        object.__setattr__(self, "robots", tuple(self.robots))
        object.__setattr__(self, "families", tuple(self.families))

    @property
    def n_shards(self) -> int:
        return -(-self.episodes // self.shard_size)

    def shard_records(self, k: int) -> range:
        """Global record indices of shard k."""
        return range(k * self.shard_size, min((k + 1) * self.shard_size, self.episodes))

    def to_dict(self) -> dict:
        """What a shard stores; `episodes` is left out so a dataset can be grown on resume."""
        d = asdict(self)
        d.pop("episodes")
        d["robots"], d["families"] = list(self.robots), list(self.families)
        return d

    def rng(self, g: int) -> np.random.Generator:
        """The random stream of record g."""
        return np.random.default_rng([self.seed, KINDS.index(self.kind), g])
