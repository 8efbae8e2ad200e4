"""The default checkpoint's recipe: every stage of VLAS and the VLA baseline, in one command.

    python -m vlas_policy.train.recipe --data data --out runs/default \
        --export src/vlas_policy/checkpoints/default

    text (0) ----------------------------------> vla ---------> [*_grounded] -> [*_goal] ...
    speech prefill --(after text)--> asr (I) --> [sqa (II)] --> robot (III) -> (the same)

    ... [*_goal] -> [*_pointer] -> [*_dagger] -> [*_fine] -> [*_fine_dagger] -> [*_held]
        -> [*_destination] -> [*_unseen_words]

With --goal-steps N (0 by default; the shipped checkpoint's command:
src/vlas_policy/README.md), stage III runs in two parts: `robot` on the action tokens alone,
then `robot_goal` from it with the auxiliary goal loss added (VLASConfig.goal_weight;
goal_steps at goal_lr), the arm's pose hidden from the network (VLASConfig.proprio_keep =
goal_proprio_keep) and the home-pose relabeled samples (train/relabel.py, made once into
`<out>/relabel.npz` before the branches start). With --ground-steps M as well, the CLIP
tower of `robot` is first grounded (train/grounding.py: M steps on labeled frames of the
demo scenes, made once into `<out>/grounding.npz`; `token_pool` = ground_token_pool) and
`robot_goal` starts from that with the tower frozen. With --pointer-steps K as well,
`robot_pointer` continues from `robot_goal` with the target pointer (model/pointer.py;
pointer_weight, its labels from `<out>/grounding.npz`), the TCP shown again
(pointer_proprio_keep) and the tower frozen, and with --place-weight (and --place-servo) the
place head and its servo prior as well. With --dagger-episodes E --dagger-steps D,
`robot_pointer` then rolls out E episodes on training scenes, each chunk labeled with the
scripted expert's next chunk from that state (train/dagger.py, into
`<out>/robot_dagger.npz`, in --dagger-workers processes), and `robot_dagger` trains D more
steps from it with those rows added. With --fine-place-steps F, `robot_fine` adds the fine
place to the last of those (model/fine_place.py, train/fine_place.py: F steps with
everything else frozen, on labeled frames of --fine-place-scenes training scenes made once
into `<out>/fine_place.npz`). With --fine-dagger-episodes E2 --fine-dagger-steps D2 as well,
`robot_fine` is rolled out the same way (on other scenes: seed + 1; into
`<out>/robot_fine_dagger.npz`), the fine place now steering its grasps, and
`robot_fine_dagger` trains D2 steps from it with those rows. With --held-episodes E3
--held-steps D3 as well, a third round (on seed + 2's scenes; the expert executes
--held-beta-after-grasp of the chunks once the arm grasped, --held-max-steps per episode)
trains `robot_held` with the held pointer (`train.run --held-pointer`: where the held object
goes). With --destination-steps N as well, `robot_destination` trains the destination
reading on it (train/destination.py, LLM frozen, --destination-unknown,
--destination-variants prompts per record, the spoken ones in --destination-voices training
voices; the VLA's prompts all typed). --unseen-steps U trains the typed words no training
prompt holds (train/unseen_words.py, `robot_unseen_words`), and --goal-query-steps G with
--destination-steps the goal query last (train/goal_query.py, on first frames of
--goal-query-scenes sampled scenes; `robot_goal_query`). --grasp-height, with
--fine-place-steps, fits the fine place's grasp height last (train/fine_place.py height, on
`<out>/fine_place.npz`; `robot_grasp_height`, a ridge fit, run again each time), and
--drop-spot-steps S with --destination-steps the drop spot after it (train/drop_spot.py, on
the same frames; `robot_drop_spot`). The last
of these stages is the checkpoint `--export` ships (`--export-vla`: the VLA's, the
baseline).

The VLA trains with the same steps, batch and lr in every part. The two branches run at the
same time as two processes (one thread each, 2 cores); the prefill encodes every demo clip
with the frozen Whisper once, beside the text stage. With --demo-only (the default, for the
2-core budget) stages 0 and I read only the demos' texts and clips and stage II is left out;
--no-demo-only adds data/asr to stage I and runs stage II on data/asr + data/sqa.

Each stage is a child process (`python -m vlas_policy.train.run`, or the module of a stage
that trains one part) in `<out>/<stage>/` with its log in `<out>/<stage>.log`; a stage already finished is skipped and one cut off resumes, so the
same command again continues where it stopped. `recipe.json` and `timings.json` in `<out>`
record the recipe and the wall time of every stage.

`--branches vla` trains the text-only baseline alone (`--branches vlas`: VLAS alone, its
text stage first). `--export` copies the VLAS checkpoint (weights, tokenizer, normalization
and every stage's documents) to the shipped path, with --servo-gate-bias B setting its servo
gate there (train/servo_gate.py; --carry-height Z with it: the held pointer's carry height;
--held-peak: its place read near the attention's peak; --held-not-grasped: its attention off
the grasped object; --held-fine: an object to stack on read to the pixel; --grasp-retry:
jaws that missed their grasp opened; --turn-release RAD: jaws that turned their object RAD
rad opened, 0.9 the demonstrations' turn; --stall-temperature T: a chunk begun with the arm
standing still drawn at T; --release-below Z: jaws holding an object Z m up or higher kept
shut; --held-gate B: B added to the gate's bias where an object is carried;
--touchdown-release M: jaws that carried an object opened once lowered within M m of the
release point read; --destination-margin L: a region read where its logit is within L of
none's).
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

from vlas_policy.model.checkpoint import DOCUMENTS, FILES, copy_documents
from vlas_policy.model.config import PROPRIO_CHECKS
from vlas_policy.train.loop import swap_dir
from vlas_policy.train.servo_gate import RECORD, SETTINGS, set_servo_gate

BRANCHES = ("vla", "vlas")  # the text-only baseline and VLAS; --branches picks some
RELABEL = "relabel.npz"  # in the recipe's out directory
GROUNDING = "grounding.npz"
FINE_PLACE = "fine_place.npz"


@dataclass
class RecipeConfig:
    text_steps: int = 300
    asr_steps: int = 300
    sqa_steps: int = 300
    robot_steps: int = 3000
    batch_size: int = 16
    robot_lr: float = 6e-4
    goal_steps: int = 0  # stage III's second part, with the auxiliary goal loss
    goal_lr: float = 3e-4
    goal_weight: float = 1.0
    goal_proprio_keep: str = "gripper_finger_joint"  # space-separated; "all" keeps every one
    ground_steps: int = 0  # with goal_steps: ground the tower first, then freeze it
    ground_token_pool: int = 1
    pointer_steps: int = 0  # with ground_steps: the target pointer stage after the goal stage
    pointer_lr: float = 3e-4
    pointer_weight: float = 1.0
    pointer_proprio_keep: str = "tcp gripper_finger_joint"
    place_weight: float = 0.0  # the pointer stage with the place head (model/pointer.py)
    place_servo: bool = False  # and its servo prior on the action tokens
    dagger_episodes: int = 0  # with pointer_steps: DAgger rows from the pointer stage's rollouts
    dagger_steps: int = 0  # and the pointer stage again on the demos plus those rows
    dagger_beta: float = 0.3  # share of rollout chunks the expert executes (train/dagger.py)
    dagger_share: float = 0.25  # share of each batch from the DAgger rows
    dagger_workers: int = 2  # processes rolling out the DAgger episodes
    dagger_max_steps: int = 120  # steps per rollout episode
    fine_place_steps: int = 0  # with place_weight: the fine place (train/fine_place.py) last
    fine_place_scenes: int = 4000  # scenes of its labeled frames
    fine_dagger_episodes: int = 0  # with fine_place_steps: DAgger rows from the fine stage's
    fine_dagger_steps: int = 0  # rollouts, and the pointer stage again on the demos plus them
    held_episodes: int = 0  # with fine_place_steps: DAgger rows of the last stage's rollouts
    held_steps: int = 0  # and the pointer stage again on them with the held pointer
    held_beta_after_grasp: float = 0.6  # share of chunks the expert executes once it grasped
    held_max_steps: int = 150
    destination_steps: int = 0  # with held_steps: the destination reading (LLM frozen)
    destination_unknown: float = 0.25  # its share of "where i like" with nothing known
    destination_variants: int = 10  # its prompts per demo record
    destination_voices: int = 0  # its spoken prompts' training voices (0: the records' own)
    unseen_steps: int = 0  # the typed words no training prompt holds, last (LLM frozen)
    goal_query_steps: int = 0  # with destination_steps: the goal query, after all (LLM frozen)
    goal_query_scenes: int = 6000  # its first frames of sampled scenes
    goal_query_val_scenes: int = 800  # and of the scenes it is scored on
    grasp_height: bool = False  # with fine_place_steps: the fine place's grasp height, last
    drop_spot_steps: int = 0  # with destination_steps: a region's clear release point, last
    speech_fraction: float = 0.5
    seed: int = 0
    threads: int = 1  # per branch (its DAgger workers share them)
    bf16: bool = True  # bfloat16 autocast in training
    ckpt_every: int = 100  # steps between resume points (and rewritten checkpoints)
    demo_only: bool = True  # stage 0/I on the demos' texts and clips only, no stage II (CPU)
    # At export: the servo prior's gate bias (train/servo_gate.py), chosen on validation
    # episodes; "" ships the trained one.
    servo_gate_bias: str = ""
    carry_height: float = 0.0  # m, at export with the gate bias: the held pointer's carry
    held_peak: bool = False  # at export with the gate bias: the held place near the peak
    held_not_grasped: bool = False  # at export with the gate bias: held attention off the grasp
    held_fine: bool = False  # at export with the gate bias: a block to stack on to the pixel
    grasp_retry: bool = False  # at export with the gate bias: missed grasps' jaws opened
    turn_release: float = 0.0  # rad, at export with the gate bias: turned objects' jaws opened
    stall_temperature: float = 0.0  # at export with the gate bias: stalled chunks drawn at it
    release_below: float = 0.0  # m, at export with the gate bias: held jaws shut this high
    held_gate: float = 0.0  # at export with the gate bias: added to it where one is carried
    touchdown_release: float = 0.0  # m, at export with the gate bias: carried jaws opened there
    approach_lock: float = 0.0  # tokens, at export with the gate bias: open jaws' attention lock
    destination_margin: float = 0.0  # logits, at export with the gate bias: regions over none

    def __post_init__(self):
        for name in ("text_steps", "asr_steps", "sqa_steps", "robot_steps", "goal_steps",
                     "ground_steps", "pointer_steps", "batch_size", "ckpt_every",
                     "dagger_episodes", "dagger_steps", "fine_place_steps",
                     "fine_place_scenes", "fine_dagger_episodes", "fine_dagger_steps",
                     "held_episodes", "held_steps", "destination_steps", "unseen_steps",
                     "goal_query_steps", "goal_query_scenes", "goal_query_val_scenes",
                     "drop_spot_steps"):  # fmt: skip
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)}: must be >= 0")
        if self.pointer_steps and not (self.goal_steps and self.ground_steps):
            raise ValueError("pointer_steps needs goal_steps and ground_steps (its labels)")
        if (self.place_weight or self.place_servo) and not self.pointer_steps:
            raise ValueError("place_weight and place_servo need pointer_steps (the pointer)")
        if self.place_servo and not self.place_weight:
            raise ValueError("place_servo needs place_weight (the place head)")
        if self.servo_gate_bias:
            if not self.place_servo:
                raise ValueError("servo_gate_bias needs place_servo (the servo prior)")
            float(self.servo_gate_bias)  # a ValueError unless it is a number
        if bool(self.dagger_episodes) != bool(self.dagger_steps) or (
            self.dagger_steps and not self.pointer_steps
        ):
            raise ValueError("dagger_episodes and dagger_steps go together, with pointer_steps")
        if self.fine_place_steps and not self.place_weight:
            raise ValueError("fine_place_steps needs place_weight (the place head it refines)")
        if bool(self.fine_dagger_episodes) != bool(self.fine_dagger_steps) or (
            self.fine_dagger_steps and not self.fine_place_steps
        ):
            raise ValueError(
                "fine_dagger_episodes and fine_dagger_steps go together, with fine_place_steps"
            )
        if bool(self.held_episodes) != bool(self.held_steps) or (
            self.held_steps and not self.fine_place_steps
        ):
            raise ValueError("held_episodes and held_steps go together, with fine_place_steps")
        if self.destination_steps and not self.held_steps:
            raise ValueError("destination_steps needs held_steps (the held pointer it steers)")
        if self.goal_query_steps and not self.destination_steps:
            raise ValueError("goal_query_steps needs destination_steps (the reading it joins)")
        if self.grasp_height and not self.fine_place_steps:
            raise ValueError("grasp_height needs fine_place_steps (the fine place it reads)")
        if self.drop_spot_steps and not self.destination_steps:
            raise ValueError("drop_spot_steps needs destination_steps (the regions it reads)")
        # the stage whose part each of these inference settings acts on
        stage_of = dict.fromkeys(("carry_height", "held_peak", "held_not_grasped", "held_fine",
                                  "held_gate", "touchdown_release"), "held_steps")  # fmt: skip
        stage_of["approach_lock"] = "fine_place_steps"
        stage_of["destination_margin"] = "destination_steps"
        for name, stage in stage_of.items():
            if getattr(self, name) and not (getattr(self, stage) and self.servo_gate_bias):
                raise ValueError(f"{name} needs {stage} and servo_gate_bias (set with it)")
        for name in PROPRIO_CHECKS:
            if getattr(self, name) and not self.servo_gate_bias:
                raise ValueError(f"{name} needs servo_gate_bias (set with it)")


def finished(out: Path, steps: int) -> bool:
    """A stage whose resume state reached `steps` and whose checkpoint is written."""
    progress = out / "resume" / "progress.json"
    if not progress.exists() or not all((out / f).exists() for f in FILES):
        return False
    return json.loads(progress.read_text())["step"] >= steps


def stage_cmd(stage, rc: RecipeConfig, data, out, init, store, steps, lr=None,
              relabel=None, freeze_vision=False, pointer_labels=None,
              dagger=None, held=False) -> list[str]:  # fmt: skip
    """train.run's command line; `relabel` (the relabeled samples' file) makes it a goal stage,
    `pointer_labels` (the grounding frames) a pointer stage, `dagger` (rows of
    train/dagger.py) adds those, `held` the held pointer."""
    cmd = [sys.executable, "-m", "vlas_policy.train.run", "--stage", stage, "--data", str(data),
           "--out", str(out), "--steps", str(steps), "--batch-size", str(rc.batch_size),
           "--seed", str(rc.seed), "--threads", str(rc.threads), "--speech-store", str(store),
           "--speech-fraction", str(rc.speech_fraction), "--ckpt-every", str(rc.ckpt_every),
           "--eval-every", str(rc.ckpt_every)]  # fmt: skip
    if init:
        cmd += ["--init-from", str(init)]
    if lr:
        cmd += ["--lr", str(lr)]
    if relabel:
        keep = rc.pointer_proprio_keep if pointer_labels else rc.goal_proprio_keep
        cmd += ["--goal-weight", str(rc.goal_weight), "--proprio-keep", *keep.split(),
                "--relabel", str(relabel)]  # fmt: skip
    if pointer_labels:
        cmd += ["--pointer-weight", str(rc.pointer_weight), "--pointer-labels",
                str(pointer_labels)]  # fmt: skip
        if rc.place_weight:
            cmd += ["--place-weight", str(rc.place_weight)]
        if rc.place_servo:
            cmd.append("--place-servo")
        if held:
            cmd.append("--held-pointer")
    if dagger:
        cmd += ["--dagger", str(dagger), "--dagger-share", str(rc.dagger_share)]
    if freeze_vision:
        cmd.append("--freeze-vision")
    if rc.bf16:
        cmd.append("--bf16")
    if rc.demo_only:
        cmd.append("--demo-only")
    return cmd


@dataclass
class Stage:
    name: str
    cmd: list[str]
    out: Path | None  # None: no resume state (always run; cheap when nothing is left)
    steps: int = 0
    after: tuple[Path, int] | None = None  # wait until this stage dir has finished

    def done(self) -> bool:
        return self.out is not None and finished(self.out, self.steps)

    def ready(self) -> bool:
        return self.after is None or finished(*self.after)


class Branch:
    """A chain of stages run one after another, each in a child process."""

    def __init__(self, name: str, stages: list[Stage], root: Path):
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
            name = self.stages[self.i].name
            self.timings[name] = round(time.monotonic() - self.t0, 1)
            if rc != 0:
                self.failed = f"{name} exited {rc} (see {self.root / name}.log)"
                return False
            self.proc = None
        while self.i + 1 < len(self.stages):
            st = self.stages[self.i + 1]
            if st.done():
                print(f"[{self.name}] {st.name}: already finished, skipped", flush=True)
                self.i += 1
                continue
            if not st.ready():
                return True  # waiting for the stage it starts from
            self.i += 1
            print(f"[{self.name}] {st.name}: {' '.join(st.cmd[2:])}", flush=True)
            log = open(self.root / f"{st.name}.log", "a")  # noqa: SIM115 (closed with the process)
            self.t0 = time.monotonic()
            self.proc = subprocess.Popen(st.cmd, stdout=log, stderr=subprocess.STDOUT)
            log.close()
            return True
        return False


def plan(rc: RecipeConfig, data: Path, out: Path) -> dict[str, list[Stage]]:
    """The two branches' stages: text -> vla, and speech prefill -> asr -> [sqa] -> robot."""
    store = out / "speech_states.h5"

    def stage(name, init, steps, lr=None, after=None) -> Stage:
        """Stage `name` of train.run, in `<out>/<name>`."""
        return Stage(name, stage_cmd(name, rc, data, out / name, init, store, steps, lr),
                     out / name, steps, after)  # fmt: skip

    def goal(kind: str) -> list[Stage]:
        init, stages = out / kind, []
        if rc.ground_steps:
            init = out / f"{kind}_grounded"
            cmd = [sys.executable, "-m", "vlas_policy.train.grounding", "train", "--from",
                   str(out / kind), "--data", str(out / GROUNDING), "--out", str(init),
                   "--token-pool", str(rc.ground_token_pool), "--steps", str(rc.ground_steps),
                   "--seed", str(rc.seed), "--threads", str(rc.threads)]  # fmt: skip
            stages.append(Stage(init.name, cmd, init, rc.ground_steps))
        cmd = stage_cmd(kind, rc, data, out / f"{kind}_goal", init, store, rc.goal_steps,
                        rc.goal_lr, out / RELABEL, freeze_vision=bool(rc.ground_steps))  # fmt: skip
        stages.append(Stage(f"{kind}_goal", cmd, out / f"{kind}_goal", rc.goal_steps))
        if rc.pointer_steps:
            stages.append(pointer_stage(kind, "pointer", stages[-1].out, rc.pointer_steps))
        if rc.dagger_steps:
            stages += dagger(kind, "dagger", stages[-1].out, rc.dagger_episodes,
                             rc.dagger_steps, rc.seed)  # fmt: skip
        if rc.fine_place_steps:
            stages.append(frozen_rest(kind, "fine", stages[-1].out, rc.fine_place_steps,
                                      ["fine_place", "train", "--data", str(out / FINE_PLACE)]))  # fmt: skip
        if rc.fine_dagger_steps:
            stages += dagger(kind, "fine_dagger", stages[-1].out, rc.fine_dagger_episodes,
                             rc.fine_dagger_steps, rc.seed + 1)  # fmt: skip
        if rc.held_steps:
            stages += dagger(kind, "held", stages[-1].out, rc.held_episodes, rc.held_steps,
                             rc.seed + 2, held=True)  # fmt: skip
        if rc.destination_steps:
            # The VLA reads typed prompts only; each branch has its own store (both may run).
            spoken = 0.5 if kind == "robot" else 0.0
            stages.append(frozen_rest(kind, "destination", stages[-1].out, rc.destination_steps,
                                      ["destination", "--data", str(data), "--speech-store",
                                       str(out / f"{kind}_destination_speech.h5"), "--unknown",
                                       str(rc.destination_unknown), "--spoken", str(spoken),
                                       "--variants", str(rc.destination_variants),
                                       "--train-voices", str(rc.destination_voices)]))  # fmt: skip
        return stages

    def frozen_rest(kind: str, suffix: str, init: Path, steps: int, args: list[str]) -> Stage:
        """`<kind>_<suffix>`: a stage that trains one part of `init` with all else frozen
        (`args`: its module under vlas_policy.train and its own options) for `steps` steps
        (0: a fit that takes none)."""
        name = f"{kind}_{suffix}"
        cmd = [sys.executable, "-m", f"vlas_policy.train.{args[0]}", *args[1:], "--from",
               str(init), "--out", str(out / name), *(["--steps", str(steps)] if steps else []),
               "--seed", str(rc.seed), "--threads", str(rc.threads)]  # fmt: skip
        return Stage(name, cmd, out / name, steps)

    def pointer_stage(kind: str, suffix: str, init: Path, steps: int, dagger=None,
                      held=False) -> Stage:  # fmt: skip
        """`<kind>_<suffix>`: the pointer stage's training (tower frozen, relabeled rows,
        pointer labels from the grounding frames), from `init`, with `dagger` rows if given
        and the held pointer if `held`."""
        name = f"{kind}_{suffix}"
        cmd = stage_cmd(kind, rc, data, out / name, init, store, steps, rc.pointer_lr,
                        out / RELABEL, freeze_vision=True, pointer_labels=out / GROUNDING,
                        dagger=dagger, held=held)  # fmt: skip
        return Stage(name, cmd, out / name, steps)

    def dagger(kind: str, suffix: str, init: Path, episodes: int, steps: int, seed: int,
               held: bool = False) -> list[Stage]:  # fmt: skip
        """Rollouts of `init` on the scenes of `seed`, labeled by the expert, then the pointer
        stage's training again from it with those rows added, as `<kind>_<suffix>`; `held`:
        the held pointer's round (the expert's own share once the arm grasped, longer
        rollouts, and the held pointer trained)."""
        rows = out / f"{kind}_{suffix}.npz"
        max_steps = rc.held_max_steps if held else rc.dagger_max_steps
        cmd = [sys.executable, "-m", "vlas_policy.train.dagger", "--policy", str(init), "--out",
               str(rows), "--episodes", str(episodes), "--seed", str(seed), "--beta",
               str(rc.dagger_beta), "--max-steps", str(max_steps), "--threads",
               str(max(1, rc.threads // rc.dagger_workers)), "--workers",
               str(rc.dagger_workers)]  # fmt: skip
        if held:
            cmd += ["--beta-after-grasp", str(rc.held_beta_after_grasp)]
        return [
            Stage(f"{kind}_{suffix}_rows", cmd, None),
            pointer_stage(kind, suffix, init, steps, rows, held),
        ]

    text = (out / "text", rc.text_steps)
    prefill = Stage("prefill", [sys.executable, "-m", "vlas_policy.train.prefill", "--data",
                                str(data), "--store", str(store)], None)  # fmt: skip
    vlas = [prefill, stage("asr", text[0], rc.asr_steps, after=text)]
    prev = out / "asr"
    if (data / "sqa").is_dir() and rc.sqa_steps and not rc.demo_only:
        vlas.append(stage("sqa", prev, rc.sqa_steps))
        prev = out / "sqa"
    vlas.append(stage("robot", prev, rc.robot_steps, rc.robot_lr))
    vla = [stage("text", None, rc.text_steps),
           stage("vla", text[0], rc.robot_steps, rc.robot_lr)]  # fmt: skip
    if rc.goal_steps:
        vlas += goal("robot")
        vla += goal("vla")

    def last_on_both(suffix: str, steps: int, args_of) -> None:
        """A `frozen_rest` stage `suffix` after the last stage of both branches (`args_of(kind)`:
        its module and options)."""
        for kind, branch in (("robot", vlas), ("vla", vla)):
            branch.append(frozen_rest(kind, suffix, out / branch[-1].name, steps, args_of(kind)))

    if rc.unseen_steps:
        last_on_both(
            "unseen_words", rc.unseen_steps, lambda kind: ["unseen_words", "--data", str(data)]
        )
    if rc.goal_query_steps:
        last_on_both("goal_query", rc.goal_query_steps, lambda kind: [
            "goal_query", "--speech-store", str(out / f"{kind}_goal_query_speech.h5"),
            "--scenes", str(rc.goal_query_scenes), "--val-scenes", str(rc.goal_query_val_scenes),
            # the VLA reads typed only
            "--spoken", str(rc.speech_fraction if kind == "robot" else 0.0),
        ])  # fmt: skip
    if rc.grasp_height:  # a ridge fit: no steps, no resume state, so fitted on every run
        last_on_both("grasp_height", 0,
                     lambda kind: ["fine_place", "height", "--data", str(out / FINE_PLACE)])  # fmt: skip
    if rc.drop_spot_steps:
        last_on_both("drop_spot", rc.drop_spot_steps,
                     lambda kind: ["drop_spot", "--data", str(out / FINE_PLACE)])  # fmt: skip
    return {"vla": vla, "vlas": vlas}


def prepare_samples(rc: RecipeConfig, data: Path, out: Path) -> None:
    """The relabeled samples and grounding frames both branches read, made once before them."""
    demos = str(data / "demos")
    made = {}
    if rc.goal_steps:
        made[RELABEL] = ["vlas_policy.train.relabel", "--data", demos]
        if rc.ground_steps:
            made[GROUNDING] = ["vlas_policy.train.grounding", "build", "--data", demos]
    if rc.fine_place_steps:
        made[FINE_PLACE] = ["vlas_policy.train.fine_place", "build", "--scenes",
                            str(rc.fine_place_scenes)]  # fmt: skip
    for name, args in made.items():
        if not (out / name).exists():
            cmd = [sys.executable, "-m", *args, "--out", str(out / name), "--seed", str(rc.seed)]
            with open(out / f"{Path(name).stem}.log", "a") as log:
                subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=True)


def run_recipe(rc: RecipeConfig, data: Path, out: Path, branches=BRANCHES) -> dict:
    """Run the chosen branches side by side; VLAS alone runs the text stage (which the VLA
    branch holds and VLAS starts from) first."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "recipe.json").write_text(json.dumps(asdict(rc), indent=2) + "\n")
    stages = plan(rc, data, out)
    if "vla" not in branches:
        stages["vlas"].insert(0, stages["vla"][0])
    branches = [Branch(name, stages[name], out) for name in BRANCHES if name in branches]
    start = time.monotonic()
    prepare_samples(rc, data, out)
    samples_s = round(time.monotonic() - start, 1)
    path = out / "timings.json"
    runs = json.loads(path.read_text())["runs"] if path.exists() else []

    def timings() -> dict:
        """This run's stage times so far, written as each stage ends (a kill keeps them)."""
        now = {"samples": samples_s, **{k: v for b in branches for k, v in b.timings.items()}}
        now["total_wall_s"] = round(time.monotonic() - start, 1)
        path.write_text(json.dumps({"runs": [*runs, now]}, indent=2) + "\n")
        return now

    done = 0
    while any([b.poll() for b in branches]):  # a list: every branch advances each pass
        ended = sum(len(b.timings) for b in branches)
        if ended != done:
            done = ended
            timings()
        time.sleep(2.0)
    failed = [b.failed for b in branches if b.failed]
    if failed:
        timings()
        raise RuntimeError("; ".join(failed))
    return timings()


def export(src: Path, dst: Path, servo_gate_bias: str = "", recipe: Path | None = None,
           **settings) -> None:  # fmt: skip
    """Put a finished checkpoint and what documents it (and the `recipe` file) in `dst`, with
    the servo gate's bias set when given, and with it the inference `settings`
    (servo_gate.SETTINGS) that are not falsy. It is made beside `dst` and swapped in whole:
    a kill leaves the old checkpoint or the new one, and nothing of an earlier export
    lingers."""
    tmp = dst.with_name(f".{dst.name}.export")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    copy_documents(src, tmp, (*FILES, *DOCUMENTS))
    (tmp / RECORD).unlink(missing_ok=True)
    if recipe:
        shutil.copyfile(recipe, tmp / "recipe.json")
    if servo_gate_bias:
        set_servo_gate(tmp, float(servo_gate_bias), **{k: v or None for k, v in settings.items()})
    swap_dir(tmp, dst)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--export", type=Path, default=None, help="where the VLAS checkpoint goes")
    ap.add_argument("--export-vla", type=Path, default=None, help="where the VLA's goes")
    ap.add_argument("--branches", nargs="+", choices=BRANCHES, default=list(BRANCHES),
                    help="which branches to run (the VLA alone: the baseline)")  # fmt: skip
    for f in RecipeConfig.__dataclass_fields__.values():
        flag = f"--{f.name.replace('_', '-')}"
        if isinstance(f.default, bool):
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            ap.add_argument(flag, type=type(f.default), default=f.default)
    a = ap.parse_args(argv)
    rc = RecipeConfig(**{k: getattr(a, k) for k in RecipeConfig.__dataclass_fields__})
    exports = {"vlas": a.export, "vla": a.export_vla}
    for branch, dst in exports.items():
        if dst and branch not in a.branches:
            ap.error(f"--export{'-vla' if branch == 'vla' else ''} needs {branch} in --branches")
    timings = run_recipe(rc, a.data, a.out, tuple(a.branches))
    print(json.dumps(timings))
    stages = plan(rc, a.data, a.out)
    for branch, dst in exports.items():
        if dst:
            final = stages[branch][-1].out
            settings = {name: getattr(rc, name) for name in SETTINGS}
            export(final, dst, rc.servo_gate_bias, a.out / "recipe.json", **settings)
            print(f"exported {final} -> {dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
