"""Set a checkpoint's servo-prior gate bias: a calibration of the trained model, chosen by
closed-loop success on validation episodes, not by a loss.

    python -m vlas_policy.train.servo_gate --checkpoint DIR --bias 1.0 [--carry-height 0.16] \\
        [--held-peak] [--held-not-grasped] [--held-fine] [--grasp-retry] [--turn-release 0.9] \\
        [--stall-temperature 3] [--release-below 0.1] [--held-gate 4]

The gate (model/pointer.py, TargetPlace) scales how strongly the offset to the read place
pulls the x, y, z action tokens: softplus(w . h + bias). Trained with the rest, its bias
barely leaves its nearly shut start (-4.0 -> -3.93 in the shipped recipe: Adam's per-step
bound), so the prior hardly acts; `bench/eval_policy.py --first-episode 1000 --servo-gate B`
measures a value on episodes the benchmark never sees (src/vlas_policy/EXPERIMENTS.md,
*Servo gate and stop patience*). `--carry-height` sets, for a held pointer, the height the
servo carries a held object at (VLASConfig.carry_height; `--carry-height` of eval_policy.py
measures it), and `--held-peak` that the held rows' place is read near the attention's peak
(VLASConfig.held_peak; eval_policy.py's `--held-peak on`), `--held-not-grasped` that, once
lifted, they leave the grasp's tokens out of their attention (VLASConfig.held_not_grasped),
`--held-fine` that they read an object to stack on to the pixel (VLASConfig.held_fine),
`--grasp-retry` that jaws that missed their grasp are opened (VLASConfig.grasp_retry;
eval_policy.py's `--grasp-retry on`), and `--turn-release RAD` that jaws that turned their
object RAD rad are opened (VLASConfig.turn_release; the demonstrations turn 0.9), and
`--stall-temperature T` that a chunk begun with the arm standing still is drawn at T
(VLASConfig.stall_temperature; stall_check.py), and `--release-below Z` that jaws holding an
object at or above Z m are kept shut (VLASConfig.release_below; release_check.py), and
`--held-gate B` that B is added to the gate's bias where an object is carried
(VLASConfig.held_gate). The checkpoint is rewritten in place, its
earlier bias kept in `servo_gate.json` beside it.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from vlas_policy.model.checkpoint import load_checkpoint, save_checkpoint

RECORD = "servo_gate.json"
# The inference settings set with the bias (VLASConfig fields, each with its VLASModel setter).
SETTINGS = ("carry_height", "held_peak", "held_not_grasped", "held_fine", "grasp_retry",
            "turn_release", "stall_temperature", "release_below", "held_gate")  # fmt: skip


def settings_given(args) -> dict:
    """The SETTINGS an argparse namespace gives (those it has and not None), an on|off flag
    (bench/eval_policy.py's) as its bool."""
    given = {name: getattr(args, name, None) for name in SETTINGS}
    return {name: value == "on" if isinstance(value, str) else value
            for name, value in given.items() if value is not None}  # fmt: skip


def apply_settings(model, **settings) -> None:
    """Set each of SETTINGS given (not None) on `model` (a VLASModel) with its setter; the
    setter's ValueError where the config refuses one."""
    if unknown := set(settings) - set(SETTINGS):
        raise ValueError(f"unknown settings {sorted(unknown)}: known are {SETTINGS}")
    for name, value in settings.items():
        if value is not None:
            getattr(model, f"set_{name}")(value)


def apply_flags(model, args, error) -> None:
    """Set on `model` the gate bias `args.servo_gate` (when given) and each of SETTINGS that
    `args` gives (settings_given), one by one: `error` (ArgumentParser.error) gets the
    message naming the flag whose value the checkpoint refuses."""
    given = {"servo_gate": args.servo_gate, **settings_given(args)}
    for name, value in given.items():
        try:
            if name == "servo_gate":
                if value is not None:
                    model.set_servo_gate_bias(value)
            else:
                apply_settings(model, **{name: value})
        except ValueError as exc:
            error(f"--{name.replace('_', '-')}: {exc}")


def set_servo_gate(checkpoint: str | Path, bias: float, **settings):
    """Rewrite `checkpoint` with the gate bias set to `bias` and each of SETTINGS given (not
    None) set; returns the bias it had."""
    if not math.isfinite(bias):
        raise ValueError(f"bias={bias}: must be finite")
    model, proc = load_checkpoint(checkpoint)
    before = model.set_servo_gate_bias(bias)
    apply_settings(model, **settings)
    save_checkpoint(checkpoint, model, proc)
    record = Path(checkpoint) / RECORD
    trained = json.loads(record.read_text())["trained_bias"] if record.exists() else before
    out = {"bias": bias, "trained_bias": trained}
    out |= {name: getattr(model.cfg, name) for name in SETTINGS if getattr(model.cfg, name)}
    record.write_text(json.dumps(out, indent=1) + "\n")
    return before


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--bias", type=float, required=True)
    ap.add_argument("--carry-height", type=float, default=None, metavar="Z",
                    help="m: the held rows' carry height (held pointer; 0: none)")  # fmt: skip
    ap.add_argument("--held-peak", action=argparse.BooleanOptionalAction, default=None,
                    help="read the held rows' place near the attention's peak (held pointer)")  # fmt: skip
    ap.add_argument("--held-not-grasped", action=argparse.BooleanOptionalAction, default=None,
                    help="leave the grasp's tokens out of the lifted rows' attention")  # fmt: skip
    ap.add_argument("--held-fine", action=argparse.BooleanOptionalAction, default=None,
                    help="read the held rows' object to stack on to the pixel (pixel classes)")  # fmt: skip
    ap.add_argument("--grasp-retry", action=argparse.BooleanOptionalAction, default=None,
                    help="open jaws that missed their grasp (TCP in the proprio)")  # fmt: skip
    ap.add_argument("--turn-release", type=float, default=None, metavar="RAD",
                    help="rad: open jaws that turned their object this far (0: never)")  # fmt: skip
    ap.add_argument("--stall-temperature", type=float, default=None, metavar="T",
                    help="draw the chunks begun with the arm standing still at T (0: greedy)")  # fmt: skip
    ap.add_argument("--release-below", type=float, default=None, metavar="Z",
                    help="m: keep jaws that hold an object at or above Z shut (0: never)")  # fmt: skip
    ap.add_argument("--held-gate", type=float, default=None, metavar="B",
                    help="add B to the servo gate's bias where an object is carried")  # fmt: skip
    a = ap.parse_args(argv)
    settings = settings_given(a)
    before = set_servo_gate(a.checkpoint, a.bias, **settings)
    given = "".join(f", {name} {value}" for name, value in settings.items())
    print(f"{a.checkpoint}: servo gate bias {before:.4f} -> {a.bias:.4f}{given}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
