"""Set a checkpoint's servo-prior gate bias: a calibration of the trained model, chosen by
closed-loop success on validation episodes, not by a loss.

    python -m vlas_policy.train.servo_gate --checkpoint DIR --bias 1.0 [--carry-height 0.16] \\
        [--held-peak] [--held-not-grasped] [--held-fine] [--grasp-retry] [--turn-release 0.9] \\
        [--stall-temperature 3] [--release-below 0.1] [--held-gate 8] [--approach-lock 0.5] \\
        [--destination-margin 1]

The gate (model/pointer.py, TargetPlace) scales how strongly the offset to the read place
pulls the x, y, z action tokens: softplus(w . h + bias). Trained with the rest, its bias
barely leaves its nearly shut start (-4.0 -> -3.93 in the shipped recipe: Adam's per-step
bound), so the prior hardly acts; `bench/eval_policy.py --first-episode 1000 --servo-gate B`
measures a value on episodes the benchmark never sees (src/vlas_policy/EXPERIMENTS.md,
*Servo gate and stop patience*). The other inference settings, chosen the same way, are
set with it, one flag each (SETTINGS; `--help` says what each does; eval_policy.py and
trace_approach.py take the same flags, a bool one as on|off). The checkpoint is rewritten in
place, its earlier bias kept in `servo_gate.json` beside it.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from vlas_policy.model.checkpoint import load_checkpoint, save_checkpoint

RECORD = "servo_gate.json"
# The inference settings set with the bias (VLASConfig fields, each with its VLASModel setter):
# name -> (type, metavar, what it does), the flags of this script and of the bench scripts.
SETTINGS: dict[str, tuple[type, str | None, str]] = {
    "carry_height": (float, "Z", "m: the held rows' carry height (held pointer; 0: servo "
                                 "straight at the release point)"),
    "held_peak": (bool, None, "read the held rows' place near the attention's peak"),
    "held_not_grasped": (bool, None, "leave the grasp's tokens out of the attention of rows "
                                     "that hold an object lifted"),
    "held_fine": (bool, None, "read the release x, y of rows that hold an object lifted to the "
                              "pixel where they point at an object (pixel classes)"),
    "grasp_retry": (bool, None, "open jaws that missed their grasp (TCP in the proprio)"),
    "turn_release": (float, "RAD", "rad: open jaws that turned their object this far (the "
                                   "demonstrations turn 0.9; 0: never)"),
    "stall_temperature": (float, "T", "draw the chunks begun with the arm standing still at T "
                                      "(0: greedy)"),
    "release_below": (float, "Z", "m: keep jaws that hold an object at or above Z shut (0: "
                                  "never)"),
    "held_gate": (float, "B", "add B to the servo gate's bias where an object is carried (0: "
                              "none)"),
    "touchdown_release": (float, "M", "m: open jaws that carried an object once this near "
                                      "the release point read, down at its height (0: never)"),
    "destination_margin": (float, "L", "logits: read a region where its logit is within L of "
                                       "the destination reading's none (0: the argmax)"),
    "approach_lock": (float, "TOKENS", "tokens: keep the open jaws' pointer attention near "
                                       "the token it peaked on first, a Gaussian this wide "
                                       "(0: off)"),
}  # fmt: skip


def add_setting_flags(ap: argparse.ArgumentParser, on_off: bool, default: str) -> None:
    """A --flag per setting of SETTINGS, None where not given (`default` says what that
    means); a bool one --x/--no-x, or with `on_off` --x on|off (the bench scripts')."""
    for name, (kind, metavar, what) in SETTINGS.items():
        flag, text = f"--{name.replace('_', '-')}", f"{what} (VLASConfig.{name}); {default}"
        if kind is bool and on_off:
            ap.add_argument(flag, choices=("on", "off"), default=None, help=text)
        elif kind is bool:
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=text)
        else:
            ap.add_argument(flag, type=kind, default=None, metavar=metavar, help=text)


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
        raise ValueError(f"unknown settings {sorted(unknown)}: known are {tuple(SETTINGS)}")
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
    add_setting_flags(ap, on_off=False, default="default: left as it is")
    a = ap.parse_args(argv)
    settings = settings_given(a)
    before = set_servo_gate(a.checkpoint, a.bias, **settings)
    given = "".join(f", {name} {value}" for name, value in settings.items())
    print(f"{a.checkpoint}: servo gate bias {before:.4f} -> {a.bias:.4f}{given}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
