"""The default checkpoint's recipe: every stage of VLAS and the VLA baseline, in one command.

    python -m vlas_policy.train.recipe --data data --out runs/default \
        --export src/vlas_policy/checkpoints/default

    text (shared) --+--> asr (I) --> [sqa (II), if data/sqa exists] --> robot (III)  = VLAS
                    +--> vla (the text-only baseline, same steps, batch and lr as robot)

The two branches run at the same time as two processes (one thread each, 2 cores). Each
stage is `python -m vlas_policy.train.run` in `<out>/<stage>/` with its log in
`<out>/<stage>.log`; a stage already finished is skipped and one cut off resumes, so the
same command again continues where it stopped. `recipe.json` and `timings.json` in `<out>`
record the recipe and the wall time of every stage. `--export` copies the VLAS checkpoint
(config, weights, tokenizer, normalization, train config, loss curve) to the shipped path.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from vlas_policy.model.checkpoint import FILES


@dataclass
class RecipeConfig:
    text_steps: int = 300
    asr_steps: int = 300
    sqa_steps: int = 300
    robot_steps: int = 3000
    batch_size: int = 16
    robot_lr: float = 6e-4
    speech_fraction: float = 0.5
    seed: int = 0
    threads: int = 1  # per branch

    def __post_init__(self):
        for name in ("text_steps", "asr_steps", "sqa_steps", "robot_steps", "batch_size"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)}: must be >= 0")


def finished(out: Path, steps: int) -> bool:
    """A stage whose resume state reached `steps` and whose checkpoint is written."""
    progress = out / "resume" / "progress.json"
    if not progress.exists() or not all((out / f).exists() for f in FILES):
        return False
    return json.loads(progress.read_text())["step"] >= steps


def stage_cmd(stage, rc: RecipeConfig, data, out, init, store, steps, lr=None) -> list[str]:
    cmd = [sys.executable, "-m", "vlas_policy.train.run", "--stage", stage, "--data", str(data),
           "--out", str(out), "--steps", str(steps), "--batch-size", str(rc.batch_size),
           "--seed", str(rc.seed), "--threads", str(rc.threads), "--speech-store", str(store),
           "--speech-fraction", str(rc.speech_fraction)]  # fmt: skip
    if init:
        cmd += ["--init-from", str(init)]
    if lr:
        cmd += ["--lr", str(lr)]
    return cmd


class Branch:
    """A chain of stages run one after another in a child process each."""

    def __init__(self, name: str, stages: list[tuple[str, list[str], Path, int]], root: Path):
        self.name, self.stages, self.root = name, stages, root
        self.proc: subprocess.Popen | None = None
        self.i = -1
        self.timings: dict[str, float] = {}
        self.t0 = 0.0
        self.failed: str | None = None

    def poll(self) -> bool:
        """Advance; True while the branch still has work."""
        if self.failed:
            return False
        if self.proc is not None:
            rc = self.proc.poll()
            if rc is None:
                return True
            stage = self.stages[self.i][0]
            self.timings[stage] = round(time.monotonic() - self.t0, 1)
            if rc != 0:
                self.failed = f"{stage} exited {rc} (see {self.root / stage}.log)"
                return False
            self.proc = None
        while self.i + 1 < len(self.stages):
            self.i += 1
            stage, cmd, out, steps = self.stages[self.i]
            if finished(out, steps):
                print(f"[{self.name}] {stage}: already finished, skipped", flush=True)
                continue
            print(f"[{self.name}] {stage}: {' '.join(cmd[2:])}", flush=True)
            log = open(self.root / f"{stage}.log", "a")  # noqa: SIM115 (closed with the process)
            self.t0 = time.monotonic()
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
            log.close()
            return True
        return False


def run_recipe(rc: RecipeConfig, data: Path, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    (out / "recipe.json").write_text(json.dumps(asdict(rc), indent=2) + "\n")
    store = out / "speech_states.h5"
    text = ("text", out / "text")
    stage = lambda name, init, steps, lr=None: (  # noqa: E731
        name,
        stage_cmd(name, rc, data, out / name, init, store, steps, lr),
        out / name,
        steps,
    )
    first = Branch("text", [stage("text", None, rc.text_steps)], out)
    vlas = [stage("asr", text[1], rc.asr_steps)]
    prev = out / "asr"
    if (data / "sqa").is_dir() and rc.sqa_steps:
        vlas.append(stage("sqa", prev, rc.sqa_steps))
        prev = out / "sqa"
    vlas.append(stage("robot", prev, rc.robot_steps, rc.robot_lr))
    branches = [Branch("vlas", vlas, out),
                Branch("vla", [stage("vla", text[1], rc.robot_steps, rc.robot_lr)], out)]  # fmt: skip
    start = time.monotonic()
    for group in ([first], branches):
        while any([b.poll() for b in group]):  # a list: every branch advances each pass
            time.sleep(2.0)
        failed = [b.failed for b in group if b.failed]
        if failed:
            raise RuntimeError("; ".join(failed))
    timings = {k: v for b in (first, *branches) for k, v in b.timings.items()}
    timings["total_wall_s"] = round(time.monotonic() - start, 1)
    old = json.loads((out / "timings.json").read_text()) if (out / "timings.json").exists() else {}
    (out / "timings.json").write_text(
        json.dumps({"runs": [*old.get("runs", []), timings]}, indent=2)
    )
    return timings


def export(src: Path, dst: Path) -> None:
    """Copy a finished checkpoint (and what documents it) to the shipped location."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in (*FILES, "train_config.json", "loss.png", "loss.csv"):
        if (src / name).exists():
            shutil.copyfile(src / name, dst / name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--export", type=Path, default=None)
    for f in RecipeConfig.__dataclass_fields__.values():
        ap.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    a = ap.parse_args(argv)
    rc = RecipeConfig(**{k: getattr(a, k) for k in RecipeConfig.__dataclass_fields__})
    timings = run_recipe(rc, a.data, a.out)
    print(json.dumps(timings))
    if a.export:
        export(a.out / "robot", a.export)
        print(f"exported {a.out / 'robot'} -> {a.export}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
