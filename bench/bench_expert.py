"""Scripted-expert success per task family on both robots, over seeded episodes.

    python bench/bench_expert.py                 # 100 episodes per family and robot
    python bench/bench_expert.py --episodes 5    # quick look
    python bench/bench_expert.py --first-seed 7000 --episodes 20   # seeds no test uses

Ctrl-C (SIGINT) or SIGTERM stops early and prints the table of the episodes finished so far; episodes
run seed by seed across every robot and family, so that table stays balanced.

Each episode: a new scene from its seed (0..N-1), a task of the family sampled for it, the
expert acting through SimCell.step_action at 10 Hz until it is done; success is the task
monitor's ground-truth verdict. Both 64x64 camera views are rendered every step (as the data
generator records them) unless --no-images, so the CPU time per episode is the real cost.
"""

from __future__ import annotations

import argparse
import signal
import time
from multiprocessing import Pool

from sim_bridge.cell import SimCell
from sim_bridge.expert import run_expert_episode
from sim_bridge.tasks import FAMILIES
from tqdm import tqdm
from vlas_description.robots import ROBOTS

_cells: dict[str, SimCell] = {}
_images = True


def _init(images: bool) -> None:
    global _images
    _images = images
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the parent, which reports
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # and terminates the workers


def _episode(job: tuple[str, str, int]) -> tuple[str, str, int, bool, int, float]:
    robot, family, seed = job
    cell = _cells.get(robot) or _cells.setdefault(robot, SimCell(robot, camera_size=(64, 64)))
    t0 = time.process_time()
    cell.reset(seed, family=family)
    record = (lambda obs, action: None) if _images else None
    result = run_expert_episode(cell, images=_images, on_step=record)
    return robot, family, seed, result.success, result.steps, time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--episodes", type=int, default=100, help="seeded episodes per family and robot"
    )
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first..first+episodes-1")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--robots", nargs="+", default=list(ROBOTS), choices=ROBOTS)
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), choices=FAMILIES)
    ap.add_argument("--no-images", action="store_true", help="skip rendering the two views")
    args = ap.parse_args()

    # Seed-major order, so a run stopped early (Ctrl-C) still covers every family and robot.
    jobs = [
        (r, f, s)
        for s in range(args.first_seed, args.first_seed + args.episodes)
        for r in args.robots
        for f in args.families
    ]
    results = []
    t0 = time.monotonic()
    # Stop early on Ctrl-C or SIGTERM, also when started in the background (SIGINT ignored).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    pool = Pool(args.workers, initializer=_init, initargs=(not args.no_images,))
    try:
        for res in tqdm(pool.imap_unordered(_episode, jobs), total=len(jobs), desc="episodes"):
            results.append(res)
            if not res[3]:
                tqdm.write(f"failed: {res[0]} {res[1]} seed {res[2]} after {res[4]} steps")
    except KeyboardInterrupt:
        tqdm.write(f"stopped: the table covers the {len(results)} episodes finished so far")
    finally:
        pool.terminate()
        pool.join()
    wall = time.monotonic() - t0

    last = args.first_seed + args.episodes - 1
    print(
        f"\nexpert success over seeded episodes per family (seeds {args.first_seed}..{last}; "
        f"{len(results)} of {len(jobs)} episodes run)"
    )
    print("| family | " + " | ".join(args.robots) + " |")
    print("|---|" + "---|" * len(args.robots))
    for family in args.families:
        cells = []
        for robot in args.robots:
            ok = [r[3] for r in results if r[0] == robot and r[1] == family]
            rate = f"{100.0 * sum(ok) / len(ok):.0f}%" if ok else "-"
            cells.append(f"{rate} ({sum(ok)}/{len(ok)})")
        print(f"| {family} | " + " | ".join(cells) + " |")
    for robot in args.robots:
        mine = [r for r in results if r[0] == robot]
        if not mine:
            continue
        failed = sorted((r[1], r[2]) for r in mine if not r[3])
        cpu = sum(r[5] for r in mine) / len(mine)
        steps = sum(r[4] for r in mine) / len(mine)
        print(
            f"{robot}: mean {steps:.0f} steps, {cpu:.2f} s CPU per episode "
            f"({'with' if not args.no_images else 'without'} 2x64x64 images per step); "
            f"failed (family, seed): {failed}"
        )
    print(f"wall {wall:.0f} s with {args.workers} workers for {len(results)} episodes")


if __name__ == "__main__":
    main()
