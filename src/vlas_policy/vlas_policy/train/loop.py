"""One training loop for every stage: seeded, resumable, with progress bar and loss curves.

Batches are drawn by a function of the step number alone (its own seeded generator), so a
resumed run sees exactly the batches the uninterrupted one would have. Every `ckpt_every`
steps the model, the optimizer and the loss log are written to `<out>/resume/` (a temp
directory renamed into place, so a kill never leaves a half-written state); a new run with
the same `out_dir` continues from there. The checkpoint files and `loss.png` in `<out>` are
rewritten at every one of those points too (so a cut-off run still leaves a usable
checkpoint), and at the end with the train config and `loss.csv`.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from safetensors.torch import load_model, save_model
from tqdm import tqdm

from vlas_policy.model.checkpoint import carry_documents, load_checkpoint, save_checkpoint
from vlas_policy.model.modeling import Batch, VLASModel
from vlas_policy.model.processor import VLASProcessor

STAGES = ("text", "asr", "sqa", "robot", "vla")


@dataclass
class TrainConfig:
    """One stage's run. stage: text (0, LM warm-up on the project text), asr (I), sqa (II),
    robot (III, VLAS: speech and text instructions) or vla (the text-only baseline)."""

    stage: str
    out_dir: str
    init_from: str | None = None  # previous stage's checkpoint directory
    steps: int = 1000
    batch_size: int = 16
    lr: float = 3e-4
    warmup_ratio: float = 0.03
    grad_clip: float = 1.0
    speech_fraction: float = 0.5  # robot stage: share of samples given as speech
    goal_weight: float = 0.0  # robot and vla stages: the auxiliary goal loss (VLASConfig)
    proprio_keep: list[str] | None = None  # robot and vla: VLASConfig.proprio_keep; None: keep
    relabel: str | None = None  # robot and vla: home-pose relabeled samples (train/relabel.py)
    dagger: list[str] | None = None  # robot and vla: DAgger rows' files (train/dagger.py)
    dagger_share: float = 0.25  # share of each batch drawn from the DAgger rows
    freeze_vision: bool = False  # robot and vla: keep the (grounded) CLIP tower as loaded
    pointer_weight: float = 0.0  # robot and vla: the target pointer's loss (VLASConfig)
    pointer_labels: str | None = None  # its labels: data/grounding.npz (train/pointer_labels.py)
    place_weight: float = 0.0  # robot and vla: the pointer's place loss (VLASConfig)
    place_servo: bool = False  # robot and vla: its servo prior on the action tokens (VLASConfig)
    held_pointer: bool = False  # robot and vla: the held pointer's query (VLASConfig)
    seed: int = 0
    ckpt_every: int = 200
    eval_every: int = 100
    threads: int = 2
    bf16: bool = False  # bfloat16 autocast for the forward pass (about 25% faster on AVX512-BF16)

    def __post_init__(self):
        def check(ok, name, why):
            if not ok:
                raise ValueError(f"{name}={getattr(self, name)!r}: {why}")

        check(self.stage in STAGES, "stage", f"one of {STAGES}")
        check(self.steps >= 1, "steps", "must be >= 1")
        check(self.batch_size >= 1, "batch_size", "must be >= 1")
        check(0 < self.lr < 1, "lr", "in (0, 1)")
        check(0 <= self.warmup_ratio < 1, "warmup_ratio", "in [0, 1)")
        check(0 <= self.speech_fraction <= 1, "speech_fraction", "in [0, 1]")
        check(self.goal_weight >= 0, "goal_weight", "must be >= 0")
        check(0 <= self.dagger_share < 1, "dagger_share", "in [0, 1)")
        check(self.pointer_weight >= 0, "pointer_weight", "must be >= 0")
        check(self.place_weight >= 0, "place_weight", "must be >= 0")
        check(not self.place_weight or self.pointer_weight, "place_weight",
              "the place head needs the pointer")  # fmt: skip
        check(not self.place_servo or self.place_weight, "place_servo",
              "the servo prior needs the place head")  # fmt: skip
        check(not self.pointer_weight or self.pointer_labels, "pointer_labels",
              "the pointer needs its labels")  # fmt: skip
        check(not self.held_pointer or self.place_weight, "held_pointer",
              "the held pointer needs the place head")  # fmt: skip
        check(self.ckpt_every >= 1, "ckpt_every", "must be >= 1")
        check(self.eval_every >= 1, "eval_every", "must be >= 1")
        check(self.threads >= 1, "threads", "must be >= 1")

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self), indent=2) + "\n")


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warmup over warmup_ratio of the steps, then cosine to zero (the paper's schedule)."""
    warm = max(1, int(cfg.warmup_ratio * cfg.steps))
    if step < warm:
        return cfg.lr * (step + 1) / warm
    t = (step - warm) / max(1, cfg.steps - warm)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * t))


def swap_dir(tmp: Path, final: Path) -> None:
    """Put the finished directory `tmp` in `final`'s place whole: a kill leaves the old one or
    the new one."""
    old = final.with_name(f".{final.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.replace(old)
    tmp.replace(final)
    shutil.rmtree(old, ignore_errors=True)


def save_resume(out: Path, model, opt, log: list[dict], step: int) -> None:
    tmp = out / ".resume.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_model(model, str(tmp / "model.safetensors"))
    torch.save(opt.state_dict(), tmp / "optimizer.pt")
    (tmp / "progress.json").write_text(json.dumps({"step": step, "log": log}))
    swap_dir(tmp, out / "resume")


def load_resume(out: Path, model, opt) -> tuple[int, list[dict]]:
    state = out / "resume"
    if not (state / "progress.json").exists():
        return 0, []
    load_model(model, str(state / "model.safetensors"))
    opt.load_state_dict(torch.load(state / "optimizer.pt", weights_only=True))
    progress = json.loads((state / "progress.json").read_text())
    return int(progress["step"]), progress["log"]


def plot_losses(log: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    train = [(r["step"], r["loss"]) for r in log if "loss" in r]
    val = [(r["step"], r["val_loss"]) for r in log if "val_loss" in r]
    if train:
        ax.plot(*zip(*train, strict=True), label="train", lw=0.8)
    if val:
        ax.plot(*zip(*val, strict=True), "o-", label="held out", ms=3)
    ax.set_xlabel("step")
    ax.set_ylabel("cross-entropy")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_dir(args, config_name: str) -> Path:
    """`<args.out>`, made, with the command's arguments (argparse) in `<out>/<config_name>`."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / config_name).write_text(json.dumps(
        {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}, indent=2))  # fmt: skip
    return out


def head_arguments(ap, steps: int, batch_size: int, lr: float, eval_every: int = 250,
                   ckpt_every: int = 250) -> None:  # fmt: skip
    """The options of every stage that trains one part (train_head), with its defaults:
    --steps, --batch-size, --lr, --seed, --threads, --eval-every and --ckpt-every."""
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--batch-size", type=int, default=batch_size)
    ap.add_argument("--lr", type=float, default=lr)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--eval-every", type=int, default=eval_every)
    ap.add_argument("--ckpt-every", type=int, default=ckpt_every)


def frozen_start(args, config_name: str) -> tuple[Path, VLASModel, VLASProcessor]:
    """The start of a stage that trains one part of checkpoint `args.src`: torch's threads and
    seed from `args`, the run directory (run_dir) and the checkpoint with every parameter
    frozen (the stage unfreezes its part). Returns (out, model, processor)."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out = run_dir(args, config_name)
    model, proc = load_checkpoint(args.src)
    model.requires_grad_(False)
    return out, model, proc


def finish_head(src, out: Path, own: tuple[str, str, str], record: dict) -> dict:
    """The end of a stage that trains one part: the other stages' documents carried from
    checkpoint `src` into `out`, and this stage's `record` (`own`: its config, loss curve and
    record names) written beside them. Returns the record."""
    carry_documents(src, out, own)
    (out / own[2]).write_text(json.dumps(record, indent=1) + "\n")
    return record


def train_head(
    out: Path, model: VLASModel, proc: VLASProcessor, module: torch.nn.Module, params: list,
    opt, steps: int, lr: float, step_loss: Callable[[int], tuple[torch.Tensor, dict]],
    evaluate: Callable[[], dict], eval_every: int, ckpt_every: int, plot: tuple[str, str],
    sizes: dict,
) -> dict:  # fmt: skip
    """The loop of the stages that train one part of a model on their own data (the tower's
    grounding, the fine place): resume `module` and `opt` from `<out>/resume/`, then
    `steps` steps of `step_loss(step)` -> (loss, more log fields) at the stages' schedule,
    `evaluate()` every `eval_every`, a resume point and the loss curve (`plot`: file name,
    title) every `ckpt_every`; then the whole model's checkpoint in `out`. Returns (and
    prints) the last log record with this run's wall time and `sizes`."""
    t0 = time.monotonic()
    start, log = load_resume(out, module, opt)
    schedule = TrainConfig(stage="robot", out_dir=str(out), steps=steps, lr=lr)
    module.train()
    for step in tqdm(range(start, steps), initial=start, total=steps, desc=plot[1]):
        lr_now = lr_at(step, schedule)  # warmup, then cosine, as every stage
        for g in opt.param_groups:
            g["lr"] = lr_now
        loss, more = step_loss(step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        rec = {"step": step + 1, "loss": float(loss.detach()), "lr": lr_now, **more}
        if (step + 1) % eval_every == 0 or step + 1 == steps:
            rec.update(evaluate())
        log.append(rec)
        if (step + 1) % ckpt_every == 0 or step + 1 == steps:
            save_resume(out, module, opt, log, step + 1)
            plot_losses(log, out / plot[0], plot[1])
    save_checkpoint(out, model, proc)
    plot_losses(log, out / plot[0], plot[1])
    last = {**log[-1], "wall_s_this_run": time.monotonic() - t0, **sizes}
    print(json.dumps(last))
    return last


def train(
    cfg: TrainConfig,
    model: VLASModel,
    proc: VLASProcessor,
    trainable: list[torch.nn.Parameter],
    make_batch: Callable[[int], Batch],
    eval_batches: list[Batch] | None = None,
    progress: bool = True,
    stop_after: int | None = None,
) -> list[dict]:
    """Run (or resume) `cfg.steps` steps of AdamW on `trainable`; returns the loss log.

    `stop_after` ends the run early at that step (as a kill would, after its resume point)."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg.save(out / "train_config.json")
    model.requires_grad_(False)
    for p in trainable:
        p.requires_grad_(True)
    opt = torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=0.0)
    start, log = load_resume(out, model, opt)
    model.train()
    bar = tqdm(
        range(start, cfg.steps),
        initial=start,
        total=cfg.steps,
        desc=cfg.stage,
        disable=not progress,
    )
    t0 = time.monotonic()
    for step in bar:
        for group in opt.param_groups:
            group["lr"] = lr_at(step, cfg)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
            out_ = model(make_batch(step))
        opt.zero_grad(set_to_none=True)
        out_["loss"].backward()
        torch.nn.utils.clip_grad_norm_(trainable, cfg.grad_clip)
        opt.step()
        rec = {
            "step": step + 1,
            "loss": float(out_["loss"].detach()),
            "lr": opt.param_groups[0]["lr"],
        }
        for k in ("goal_loss", "pointer_loss", "pointer_acc", "place_loss", "place_err"):
            if k in out_:
                rec[k] = float(out_[k])
        if not math.isnan(float(out_["action_acc"])):
            rec["action_acc"] = float(out_["action_acc"])
        if eval_batches and ((step + 1) % cfg.eval_every == 0 or step + 1 == cfg.steps):
            rec.update(evaluate(model, eval_batches))
            model.train()
        log.append(rec)
        bar.set_postfix(loss=f"{rec['loss']:.3f}")
        if (step + 1) % cfg.ckpt_every == 0 or step + 1 == cfg.steps:
            save_resume(out, model, opt, log, step + 1)
            save_checkpoint(out, model, proc)  # a usable checkpoint even if the run is cut off
            plot_losses(log, out / "loss.png", f"stage {cfg.stage}")
        if stop_after is not None and step + 1 >= stop_after:
            break
    model.eval()
    save_checkpoint(out, model, proc)
    _write_log(log, out / "loss.csv")
    plot_losses(log, out / "loss.png", f"stage {cfg.stage}")
    if log:
        log[-1]["wall_s_this_run"] = time.monotonic() - t0
    return log


@torch.no_grad()
def evaluate(model: VLASModel, batches: list[Batch]) -> dict:
    model.eval()
    seen: dict[str, list[float]] = {}
    for b in batches:
        o = model(b)
        for k in ("loss", "action_acc", "pointer_acc", "place_err"):
            if k in o and not math.isnan(float(o[k])):
                seen.setdefault(k, []).append(float(o[k]))
    return {f"val_{k}": sum(v) / len(v) for k, v in seen.items()}


def _write_log(log: list[dict], path: Path) -> None:
    keys = sorted({k for r in log for k in r})
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(log)
