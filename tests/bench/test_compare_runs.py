"""Two evaluation runs compared episode by episode, as a candidate checkpoint is judged."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def episodes(outcomes: dict[tuple[str, str], list[bool]]) -> list[dict]:
    return [{"family": f, "condition": c, "seed": 1000 * i, "success": ok}
            for (f, c), oks in outcomes.items() for i, ok in enumerate(oks)]  # fmt: skip


def write(folder: Path, eps: list[dict]) -> Path:
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps({"episodes": eps}))
    return folder


def test_runs_pair_on_family_condition_and_seed(tmp_path):
    ref = episodes({("lift", "text"): [True, True, False, False],
                    ("lift", "speech"): [True, False, False, False]})  # fmt: skip
    cand = episodes({("lift", "text"): [True, False, True, True],
                     ("lift", "speech"): [True, False, False, False, True]})  # fmt: skip
    a = write(tmp_path / "a", ref)
    b = write(tmp_path / "b", cand[:4])
    b2 = write(tmp_path / "b2", cand[4:])  # a second folder of the same side
    out = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "compare_runs.py"), "--a", str(a), "--b", str(b),
         str(b2), "--names", "ref", "cand", "--json", str(tmp_path / "c.json")],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    c = json.loads((tmp_path / "c.json").read_text())
    text = c["groups"]["lift/text"]
    assert (text["scenes"], text["both"], text["a_only"], text["b_only"]) == (4, 1, 1, 2)
    assert c["groups"]["lift/speech"]["b_only"] == 0  # seed 4000 is the candidate's only
    assert c["all"]["scenes"] == 8 and c["unmatched"] == 1
    assert c["all"]["sign_test_p"] == pytest.approx(1.0)  # 2 won, 1 lost
    row = next(line for line in out.splitlines() if line.startswith("lift/text"))
    assert row.split()[1:6] == ["4", "2", "3", "2", "1"]
    assert "1 episodes on one side only" in out


def test_runs_with_no_episode_in_common_are_refused(tmp_path):
    a = write(tmp_path / "a", episodes({("lift", "text"): [True]}))
    b = write(tmp_path / "b", episodes({("push", "text"): [True]}))
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "compare_runs.py"), "--a", str(a),
                        "--b", str(b)], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 1 and "no episode is in both runs" in r.stderr


def test_render_totals_each_side():
    spec = importlib.util.spec_from_file_location(
        "compare_runs", ROOT / "bench" / "compare_runs.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    from vlas_policy.evaluation import compared

    c = compared(
        episodes({("push", "text"): [True] * 3}), episodes({("push", "text"): [False] * 3})
    )
    row = mod.render(c, ("x", "y")).splitlines()[-1].split()
    assert row == ["all", "3", "3", "0", "0", "3", "0.250"]
