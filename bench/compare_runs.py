"""Two evaluation runs compared episode by episode: is a candidate checkpoint better?

    python bench/compare_runs.py --a out/bm2/basic out/bm2/pers \
        --b out/cand/basic out/cand/pers --names default candidate

Each side is one or more results.json files of bench/eval_policy.py (or the folders holding
them). Episodes pair on family, condition and seed, so both sides must have run the same
--first-episode and --episodes; the table gives per family and condition each side's
successes, the episodes won and lost by b, and the exact sign test on those, then the same
over every paired episode. Ship a candidate on what this says, not on the averages alone.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def load(paths: list[Path]) -> list[dict]:
    """Every episode of the results.json files (or folders holding one) in `paths`."""
    episodes = []
    for p in paths:
        f = p / "results.json" if p.is_dir() else p
        episodes += json.loads(f.read_text())["episodes"]
    return episodes


def render(c: dict, names: tuple[str, str]) -> str:
    """`evaluation.compared`'s result as a plain-text table."""
    a, b = names
    head = f"{'family/condition':<28}{'episodes':>9}{a[:12]:>13}{b[:12]:>13}{'won':>6}{'lost':>6}{'p':>7}"
    lines = [head, "-" * len(head)]
    rows = sorted(c["groups"].items())
    if c["all"]:
        rows.append(("all", c["all"]))
    for g, s in rows:
        a_ok, b_ok = s["both"] + s["a_only"], s["both"] + s["b_only"]
        lines.append(f"{g:<28}{s['scenes']:>9}{a_ok:>13}{b_ok:>13}{s['b_only']:>6}"
                     f"{s['a_only']:>6}{s['sign_test_p']:>7.3f}")  # fmt: skip
    if c["unmatched"]:
        lines.append(f"({c['unmatched']} episodes on one side only, left out)")
    return "\n".join(lines)


def main(argv=None) -> int:
    from vlas_policy.evaluation import compared

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", nargs="+", type=Path, required=True, help="the reference run(s)")
    ap.add_argument("--b", nargs="+", type=Path, required=True, help="the candidate run(s)")
    ap.add_argument("--names", nargs=2, default=("a", "b"), help="the two sides' names")
    ap.add_argument("--json", type=Path, default=None, help="also write the comparison here")
    a = ap.parse_args(argv)
    c = compared(load(a.a), load(a.b), *a.names)
    if c["all"] is None:
        print("no episode is in both runs (same --first-episode and --episodes?)", file=sys.stderr)
        return 1
    print(render(c, tuple(a.names)))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(c, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
