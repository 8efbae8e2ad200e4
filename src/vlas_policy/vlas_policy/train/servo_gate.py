"""Set a checkpoint's servo-prior gate bias: a calibration of the trained model, chosen by
closed-loop success on validation episodes, not by a loss.

    python -m vlas_policy.train.servo_gate --checkpoint DIR --bias 1.0

The gate (model/pointer.py, TargetPlace) scales how strongly the offset to the read place
pulls the x, y, z action tokens: softplus(w . h + bias). Trained with the rest, its bias
barely leaves its nearly shut start (-4.0 -> -3.93 in the shipped recipe: Adam's per-step
bound), so the prior hardly acts; `bench/eval_policy.py --first-episode 1000 --servo-gate B`
measures a value on episodes the benchmark never sees (src/vlas_policy/README.md,
*Servo gate and stop patience*). The checkpoint is rewritten in place, its earlier bias kept
in `servo_gate.json` beside it.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from vlas_policy.model.checkpoint import load_checkpoint, save_checkpoint

RECORD = "servo_gate.json"


def set_servo_gate(checkpoint: str | Path, bias: float) -> float:
    """Rewrite `checkpoint` with the gate bias set to `bias`; returns the bias it had."""
    if not math.isfinite(bias):
        raise ValueError(f"bias={bias}: must be finite")
    model, proc = load_checkpoint(checkpoint)
    before = model.set_servo_gate_bias(bias)
    save_checkpoint(checkpoint, model, proc)
    record = Path(checkpoint) / RECORD
    trained = json.loads(record.read_text())["trained_bias"] if record.exists() else before
    record.write_text(json.dumps({"bias": bias, "trained_bias": trained}, indent=1) + "\n")
    return before


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--bias", type=float, required=True)
    a = ap.parse_args(argv)
    before = set_servo_gate(a.checkpoint, a.bias)
    print(f"{a.checkpoint}: servo gate bias {before:.4f} -> {a.bias:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
