"""Regenerate the committed demonstration fixture (tests/vlas_policy/fixtures/data_demos/).

Three real expert episodes (a lift, a personal ownership task and a two-stage personal task,
stored as two records) in one version-1 shard, 64 px views, with its stats.json: what tests
load to check that they read the format and that stored actions replay to the recorded
success in today's sim. Run after a change to the format, the sim's physics or the tasks:

    python scripts/make_data_fixture.py
"""

from __future__ import annotations

import shutil
from pathlib import Path

from vlas_policy.data.config import GenConfig
from vlas_policy.data.generate import format_summary, generate

OUT = Path(__file__).resolve().parents[1] / "tests" / "vlas_policy" / "fixtures" / "data_demos"
CONFIG = GenConfig(
    kind="demos", episodes=3, seed=7, shard_size=3, families=("lift", "ownership", "two_stage")
)
MAX_BYTES = 1_500_000


def main() -> None:
    if OUT.exists():
        shutil.rmtree(OUT)
    print(format_summary(generate(CONFIG, OUT, workers=1, progress=False)))
    size = sum(p.stat().st_size for p in OUT.iterdir())
    if size > MAX_BYTES:
        raise SystemExit(f"fixture is {size} bytes, more than {MAX_BYTES}")
    print(f"fixture: {size} bytes in {OUT}")


if __name__ == "__main__":
    main()
