"""The one data generator: demonstrations, the Stage I ASR corpus or the Stage II SQA corpus.

    python -m vlas_policy.data.generate --kind demos --out data/demos --episodes 2000 --seed 0 --workers 2

Shards are independent (shard k depends only on the config and k), written atomically and
skipped on a rerun when already complete, so a killed run loses at most the shards in
progress. Workers are processes, each with its own sim. At the end stats.json is written
beside the shards and a summary is printed: records, success rate, per-family counts,
voices, wall time and throughput.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from vlas_policy.data.config import ROBOTS, GenConfig
from vlas_policy.data.format import (
    DataFormatError,
    open_shard,
    read_header,
    shard_is_complete,
    shard_name,
    write_shard,
)
from vlas_policy.data.stats import write_stats

DEFAULT_ROOT = Path("data")  # relative to where it runs: the repository root (git-ignored)
SUMMARY_FILE = "summary.txt"  # the printed summary of the latest run that made records


@dataclass
class ShardResult:
    index: int
    n_records: int
    seconds: float
    families: Counter = field(default_factory=Counter)
    successes: int = 0


def _producer(kind: str):
    """The per-process record maker for `kind` (imported lazily: sim and speech are heavy)."""
    if kind == "demos":
        from vlas_policy.data.record import EpisodeRecorder

        return EpisodeRecorder()
    from vlas_policy.data.corpora import AsrMaker, SqaMaker

    return AsrMaker() if kind == "asr" else SqaMaker()


_WORKER: dict = {}


def make_shard(cfg: GenConfig, k: int, out: Path) -> ShardResult:
    """Produce and write shard k of `cfg` into `out`."""
    start = time.perf_counter()
    maker = _WORKER.get(cfg.kind)
    if maker is None:
        maker = _WORKER[cfg.kind] = _producer(cfg.kind)
    episodes = [maker.make(cfg, g) for g in cfg.shard_records(k)]
    records = [rec for recs in episodes for rec in recs]
    write_shard(out / shard_name(cfg.kind, k), cfg.kind, k, records, cfg.to_dict(), len(episodes))
    res = ShardResult(k, len(episodes), time.perf_counter() - start)
    for recs in episodes:  # an episode counts once, by its last record (its final success)
        last = recs[-1].meta
        res.families[last.get("family", last.get("category", cfg.kind))] += 1
        res.successes += bool(last.get("episode_success", True))
    return res


def _make_shard_star(args) -> ShardResult:
    return make_shard(*args)


def pending_shards(cfg: GenConfig, out: Path) -> list[int]:
    """Shards not yet complete in `out` for this config (the resume rule).

    A directory holding readable shards of another config is refused, never overwritten.
    """
    cfg_dict = cfg.to_dict()
    for path in sorted(out.glob(f"{cfg.kind}-*.h5")):
        try:
            with open_shard(path) as f:
                other = read_header(f, cfg.kind).config
        except DataFormatError:
            continue  # damaged: made again below
        if other != cfg_dict:
            raise ValueError(
                f"{out} holds shards of another config ({path.name}: {other}); "
                f"use another --out or the same options"
            )
    return [
        k
        for k in range(cfg.n_shards)
        if not shard_is_complete(
            out / shard_name(cfg.kind, k), cfg.kind, len(cfg.shard_records(k)), cfg_dict
        )
    ]


def generate(cfg: GenConfig, out: Path, workers: int = 2, progress: bool = True) -> dict:
    """Make every missing shard of `cfg` in `out`, write stats.json; returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(f".{cfg.kind}-*.h5.tmp-*"):  # left by a killed run
        stale.unlink()
    todo = pending_shards(cfg, out)
    start, cpu0 = time.perf_counter(), _cpu_seconds()
    n_new = sum(len(cfg.shard_records(k)) for k in todo)
    results: list[ShardResult] = []
    bar = tqdm(total=n_new, unit="ep", desc=cfg.kind, disable=not progress, smoothing=0.1)
    jobs = [(cfg, k, out) for k in todo]
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            results.append(_make_shard_star(job))
            bar.update(results[-1].n_records)
    else:
        # Each worker starts without the parent's makers (no inherited sim connections).
        pool = mp.get_context("fork").Pool(min(workers, len(jobs)), initializer=_WORKER.clear)
        try:
            for res in pool.imap_unordered(_make_shard_star, jobs):
                results.append(res)
                bar.update(res.n_records)
            pool.close()
        finally:
            pool.terminate()
            pool.join()  # reaped, so their CPU time is counted below
    bar.close()
    wall, cpu = time.perf_counter() - start, _cpu_seconds() - cpu0
    stats = write_stats(out, cfg.kind)
    return summarize(cfg, out, results, len(todo), wall, cpu, stats)


def _cpu_seconds() -> float:
    """User + system CPU of this process and its reaped children (the workers)."""
    own, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def summarize(cfg, out, results, n_todo, wall, cpu, stats) -> dict:
    made = sum(r.n_records for r in results)
    families = sum((r.families for r in results), Counter())
    per_min = 60.0 * made / wall if made and wall > 0 else None
    return {
        "kind": cfg.kind,
        "out": str(out),
        "episodes_total": stats["records"] if cfg.kind != "demos" else stats["episodes"],
        "episodes_made": made,
        "shards_made": n_todo,
        "shards_skipped": cfg.n_shards - n_todo,
        "successes_made": sum(r.successes for r in results),
        "success_rate_made": (sum(r.successes for r in results) / made) if made else None,
        "per_family_made": dict(sorted(families.items())),
        "voices_total": stats["n_voices"],
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "episodes_per_min": round(per_min, 1) if per_min else None,
        "cpu_s_per_episode": round(cpu / made, 2) if made else None,
        "dataset": {k: stats[k] for k in ("success_rate", "families", "modality") if k in stats},
    }


def format_summary(s: dict) -> str:
    what = "episodes" if s["kind"] == "demos" else "samples"
    lines = [
        f"{s['kind']} -> {s['out']}",
        f"  {what}: {s['episodes_made']} made this run, {s['episodes_total']} in the dataset "
        f"({s['shards_made']} shards made, {s['shards_skipped']} already complete)",
        f"  wall time: {s['wall_s']} s, {s['episodes_per_min']} {what}/min; "
        f"CPU {s['cpu_s']} s ({s['cpu_s_per_episode']} s per {what[:-1]})",
    ]
    if s["episodes_per_min"] and s["kind"] == "demos":
        lines.append(
            f"  at this rate 2000 {what} take {2000 / s['episodes_per_min']:.1f} min of wall time"
        )
    if s["success_rate_made"] is not None and s["kind"] == "demos":
        ok, made = s["successes_made"], s["episodes_made"]
        lines.append(f"  expert success (made this run): {ok}/{made} ({100 * ok / made:.2f}%)")
    lines.append(f"  per family/category (made): {s['per_family_made']}")
    for key, value in s["dataset"].items():
        lines.append(f"  dataset {key}: {value}")
    lines.append(f"  voices in the dataset: {s['voices_total']} (all from the training split)")
    return "\n".join(lines)


def parse_args(argv=None) -> tuple[GenConfig, Path, int]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kind", choices=("demos", "asr", "sqa"), default="demos")
    p.add_argument("--out", type=Path, default=None, help="default: data/<kind>")
    p.add_argument("--episodes", type=int, default=2000, help="records in the dataset")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--shard-size", type=int, default=GenConfig.shard_size)
    p.add_argument("--robots", nargs="+", choices=ROBOTS, default=list(GenConfig.robots))
    p.add_argument("--families", nargs="*", default=[], help="default: every family")
    p.add_argument("--image-size", type=int, default=GenConfig.image_size)
    p.add_argument("--speech-fraction", type=float, default=GenConfig.speech_fraction)
    p.add_argument("--max-steps", type=int, default=GenConfig.max_steps)
    a = p.parse_args(argv)
    cfg = GenConfig(
        kind=a.kind, episodes=a.episodes, seed=a.seed, shard_size=a.shard_size,
        robots=tuple(a.robots), families=tuple(a.families), image_size=a.image_size,
        speech_fraction=a.speech_fraction, max_steps=a.max_steps,
    )  # fmt: skip
    return cfg, a.out or DEFAULT_ROOT / a.kind, a.workers


def main(argv=None) -> int:
    try:
        cfg, out, workers = parse_args(argv)
        summary = generate(cfg, out, workers)
    except (ValueError, DataFormatError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = format_summary(summary)
    print(text)
    if summary["episodes_made"]:  # a rerun with nothing left to make keeps the last summary
        (out / SUMMARY_FILE).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
