"""Regenerate the committed demonstration fixture (tests/vlas_policy/fixtures/data_demos/).

Two real expert episodes (a lift and a personal ownership task) in one version-1 shard,
64 px views, with its stats.json: what tests and other components load to check that they
read the format. Run after a format change:

    python scripts/make_data_fixture.py
"""

from __future__ import annotations

import shutil
from pathlib import Path

from vlas_policy.data.config import GenConfig
from vlas_policy.data.generate import format_summary, generate

OUT = Path(__file__).resolve().parents[1] / "tests" / "vlas_policy" / "fixtures" / "data_demos"
CONFIG = GenConfig(kind="demos", episodes=2, seed=7, shard_size=2, families=("lift", "ownership"))
MAX_BYTES = 1_000_000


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
