"""Where demonstration generation spends its time: CPU per episode by part of the hot path.

    python bench/bench_data.py                  # 10 episodes (one per family), one process
    python bench/bench_data.py --episodes 20 --image-size 64

Runs the generator's own shard maker under cProfile in this process and splits the time
into physics (pybullet stepSimulation), rendering (getCameraImage, both views every step),
speech synthesis (espeak-ng), a fresh sim per episode, IK and the scripted expert, writing
the HDF5 shard, and the rest. CPU seconds are this process's (espeak-ng runs as a child
and is counted as the time waited for it). The throughput of a 2-worker run follows from
the CPU per episode when the two cores are free; the generator's summary prints the wall
figure of a real run.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import tempfile
import time
from pathlib import Path

from vlas_policy.data.config import GenConfig
from vlas_policy.data.generate import make_shard
from vlas_policy.data.loader import DemoDataset

# (label, function names whose own time counts for it)
PARTS = (
    ("physics (stepSimulation)", {"stepSimulation"}),
    ("rendering (2 views/step)", {"getCameraImage"}),
    ("speech (espeak-ng, resample)", {"poll", "read", "resample_poly", "_communicate"}),
    ("fresh sim per episode", {"connect", "loadURDF", "createMultiBody", "disconnect"}),
    ("IK + expert", {"ik", "act", "action_toward", "solve", "fk", "computeFrameJacobian"}),
    ("HDF5 write + gzip", {"make_new_dset", "write_shard", "write_direct", "flush", "close"}),
)


def short_name(name: str) -> str:
    """'<built-in method pybullet.stepSimulation>' -> 'stepSimulation'; "<method 'poll' ..." -> 'poll'."""
    if name.startswith("<built-in method "):
        return name[len("<built-in method ") : -1].split(".")[-1]
    if name.startswith("<method '"):
        return name.split("'")[1]
    return name


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--seed", type=int, default=5)
    a = ap.parse_args()
    cfg = GenConfig(
        episodes=a.episodes, shard_size=a.episodes, seed=a.seed, image_size=a.image_size
    )
    out = Path(tempfile.mkdtemp(prefix="bench_data_"))
    make_shard(GenConfig(episodes=1, shard_size=1, seed=a.seed + 1), 0, Path(tempfile.mkdtemp()))
    prof = cProfile.Profile()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    prof.enable()
    res = make_shard(cfg, 0, out)
    prof.disable()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    stats = pstats.Stats(prof).stats
    own: dict[str, float] = {}
    for (_, _, name), (_, _, tt, _, _) in stats.items():
        own[short_name(name)] = own.get(short_name(name), 0.0) + tt
    total = sum(own.values())
    n = res.n_records
    steps = sum(DemoDataset(out).actions(j).shape[0] for j in range(len(DemoDataset(out))))
    print(f"{n} episodes, {a.image_size}px views: CPU {cpu:.1f} s ({cpu / n:.2f} s per episode), "
          f"wall {wall:.1f} s; {steps / n:.0f} steps per episode")  # fmt: skip
    accounted = 0.0
    for label, names in PARTS:
        t = sum(own.get(k, 0.0) for k in names)
        accounted += t
        print(f"  {label:32s} {1000 * t / n:8.0f} ms/episode  {100 * t / total:5.1f}%")
    rest = total - accounted
    print(
        f"  {'everything else':32s} {1000 * rest / n:8.0f} ms/episode  {100 * rest / total:5.1f}%"
    )
    print(f"  if both cores were free: about {120.0 / (cpu / n):.0f} episodes/min with 2 workers, "
          f"2000 episodes in {2000 * cpu / n / 2 / 60:.0f} min")  # fmt: skip


if __name__ == "__main__":
    main()
