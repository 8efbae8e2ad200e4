"""The voices the shipped threshold is calibrated on: training people, never the fit voices."""

from __future__ import annotations

import sys
from pathlib import Path

from vlas_speech.voices import distinct

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import voice_data as vd  # noqa: E402


def test_calibration_sets_are_training_people_outside_the_fit_set():
    fit = vd.fit_voices(4)
    people = vd.calibration_sets(60, fit, 3, people=True)
    assert [len(s) for s in people] == [60, 60, 60] and people[0] != people[1]
    for s in people:
        assert all(v.split == "train" and v not in fit for v in s)
        assert all(distinct(a, b) for i, a in enumerate(s) for b in s[i + 1 :])
    random_sets = vd.calibration_sets(60, fit, 3, people=False)
    flat = [v for s in random_sets for v in s]
    assert len(set(flat)) == 180 and not set(flat) & set(fit)
