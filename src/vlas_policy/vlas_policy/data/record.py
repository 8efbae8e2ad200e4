"""Record scripted-expert demonstrations from the in-process sim cell (sim_bridge.cell).

One episode g: a fresh cell (so the physics never depends on earlier episodes and the
recording replays exactly), a random scene and a task of family g mod |families|, the
expert run closed loop, and per step both camera views, the joints, the TCP pose, the
gripper opening and the 7-D relative action executed (rounded to float32 before it is
executed, so the stored action is exactly the one that ran). Per episode: the instruction
in a random training phrasing, the speaker (a random training voice) saying it, the speaker's
knowledge drawn at random and rendered by voice_rag, the success flag and the seeds.

A two-stage task is stored as two consecutive records, one per stage with its own
instruction and clip (the person gives the second instruction once the first is done), both
with the same episode index; replaying them in order reproduces the whole episode.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

import numpy as np
from sim_bridge.cell import SimCell
from sim_bridge.expert import ScriptedExpert
from sim_bridge.tasks import FAMILIES, PERSONAL_FAMILIES, REGION_PHRASES, Task, TaskSamplingError
from voice_rag.knowledge import Knowledge, Ownership, Preference, render_knowledge

from vlas_policy.data import paraphrases
from vlas_policy.data.config import GenConfig
from vlas_policy.data.format import Record, wav_array
from vlas_policy.data.speakers import (
    ALIASES,
    FAVORITE_COLORS,
    draw_voice,
    random_knowledge,
    speak,
    speaker_name,
)

DEFAULT_MAX_STEPS = 400  # the expert finishes every family well within this at 10 Hz
SCENE_TRIES = 20  # scenes drawn until one admits a feasible task of the family
KNOWLEDGE_ON_BASIC = 0.5  # share of CALVIN-like episodes whose speaker has (unneeded) knowledge


def task_knowledge(task: Task, rng: np.random.Generator, names: list[str]):
    """(Knowledge, alias per owned kind) for the task's speaker, drawn at random.

    Personal tasks: the task's owners and preferred region (drawn at random per task by the
    task library), each owned object called by a random alias, and sometimes a favorite
    color that no task uses. CALVIN-like tasks: no knowledge, or random unneeded knowledge.
    """
    if task.family not in PERSONAL_FAMILIES:
        if rng.random() >= KNOWLEDGE_ON_BASIC:
            return Knowledge(), {}
        return random_knowledge(rng, names)
    owns = task.knowledge["owns"]
    aliases = {kind: str(rng.choice(ALIASES[kind])) for kind in sorted(owns)}
    prefs = [Preference("place", task.knowledge["prefers_region"])]
    if rng.random() < 0.25:
        prefs.append(Preference("color", str(rng.choice(FAVORITE_COLORS))))
    ownership = [Ownership(owns[k], aliases[k]) for k in sorted(owns)]
    return Knowledge(ownership, prefs), aliases


def phrasing_key(task: Task, stage_index: int) -> str:
    return f"two_stage/{stage_index}" if task.family == "two_stage" else task.family


def stage_values(task: Task, stage_index: int, aliases: dict[str, str]) -> dict[str, str]:
    """Template slot values of one stage; an owned object is called by its alias."""
    stage = task.stages[stage_index]
    owns = task.knowledge.get("owns", {})
    kind = next((k for k, o in owns.items() if o == stage.obj), None)
    return {
        "obj": stage.obj,
        "other": stage.obj,
        "base": stage.target or "",
        "dir": stage.target or "",
        "where": REGION_PHRASES.get(stage.target or "", ""),
        "alias": aliases.get(kind, kind or ""),
    }


def stage_phrasing(task: Task, stage_index: int, ownership: list[dict],
                   rng: np.random.Generator, split: str = "train") -> str:  # fmt: skip
    """A random `split` phrasing of one stage, its owned objects called as in `ownership`
    (the knowledge's {"object", "alias"} entries)."""
    aliases = {o["object"]: o["alias"] for o in ownership}
    kinds = {kind: aliases.get(obj, kind) for kind, obj in task.knowledge.get("owns", {}).items()}
    values = stage_values(task, stage_index, kinds)
    return paraphrases.render(phrasing_key(task, stage_index), values, rng, split)[0]


def stage_phrasings(task: Task, aliases: dict[str, str], rng: np.random.Generator):
    """[(instruction, template id)] per stage, in training phrasings."""
    return [
        paraphrases.render(phrasing_key(task, i), stage_values(task, i, aliases), rng)
        for i in range(len(task.stages))
    ]


@contextmanager
def quiet_native_output():
    """Silence stdout/stderr at the file-descriptor level (pybullet's URDF warnings are
    printed from C for every new cell and would bury the progress bar)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


class EpisodeRecorder:
    """Makes the records of one demonstration episode (per process; see generate.py)."""

    def __init__(self):
        self._cell: SimCell | None = None

    def _fresh_cell(self, robot: str, size: int) -> SimCell:
        if self._cell is not None:
            self._cell.close()
        with quiet_native_output():
            self._cell = SimCell(robot, camera_size=(size, size))
        return self._cell

    def make(self, cfg: GenConfig, g: int) -> list[Record]:
        rng = cfg.rng(g)
        families = cfg.families or FAMILIES
        family = families[g % len(families)]
        robot = str(rng.choice(cfg.robots))
        for _ in range(SCENE_TRIES):
            scene_seed = int(rng.integers(2**31 - 1))
            cell = self._fresh_cell(robot, cfg.image_size)
            try:
                task = cell.reset(seed=scene_seed, family=family)
                break
            except TaskSamplingError:
                continue
        else:
            raise RuntimeError(f"episode {g}: no feasible {family} task in {SCENE_TRIES} scenes")
        knowledge, aliases = task_knowledge(task, rng, cell.scene.object_names())
        phrasings = stage_phrasings(task, aliases, rng)
        voice = draw_voice(rng)
        modality = "speech" if rng.random() < cfg.speech_fraction else "text"
        segments, success = run_and_record(cell, cfg.max_steps or DEFAULT_MAX_STEPS)
        # "seed" is the seed asked for; a replay follows any redraw (SimCell.reset_recorded).
        common = {
            "robot": robot, "family": family, "task": task.to_dict(), "episode": g,
            "seed": scene_seed, "n_stages": len(task.stages), "modality": modality,
            "voice": voice.key, "speaker": speaker_name(voice),
            "knowledge": render_knowledge(knowledge), "knowledge_data": knowledge.to_dict(),
            "image_size": cfg.image_size, "episode_success": success,
        }  # fmt: skip
        records = []
        for i, arrays, seg_success in segments:
            text, template = phrasings[i]
            meta = dict(common, stage=i, instruction=text, template=template, success=seg_success)
            arrays["speech_wav"] = wav_array(speak(text, voice))
            records.append(Record(meta, arrays))
        return records


def run_and_record(cell: SimCell, max_steps: int) -> tuple[list[tuple[int, dict, bool]], bool]:
    """Run the expert on the cell's task; per stage reached: (stage, arrays, its success).

    A stage's steps are those the expert spends on it; it succeeded if the task monitor had
    passed it when the expert moved on (or at the end).
    """
    expert = ScriptedExpert(cell)
    n_stages = len(cell.task.stages)
    steps: list[list[tuple]] = [[] for _ in range(n_stages)]
    passed = [False] * n_stages
    total = 0
    while not expert.done and total < max_steps:
        stage = expert.stage_index
        obs = cell.observe(images=True)
        action = expert.act().astype(np.float32)
        if expert.done:
            break
        if expert.stage_index != stage:  # act() finished the stage without moving
            passed[stage] = cell.monitor.stage_index > stage
            stage = expert.stage_index
        steps[stage].append((obs, action))
        cell.step_action(action.astype(np.float64))
        total += 1
        passed[stage] = cell.monitor.stage_index > stage
    success = cell.success()
    segments = [(i, _arrays(s), bool(passed[i])) for i, s in enumerate(steps) if s]
    return segments, success


def replay(parts: list) -> tuple[list[bool], bool]:
    """Step the stored actions of one episode (its records in stage order: loader Episodes)
    through a fresh cell from the stored robot, seed and task; returns (whether each record's
    stage was passed at its end, whether the task succeeded): equal to the recorded flags
    when the data still matches the sim."""
    meta = parts[0].meta
    with quiet_native_output():
        cell = SimCell(meta["robot"], camera_size=(meta["image_size"],) * 2)
    try:
        cell.reset_recorded(meta["seed"], Task.from_dict(meta["task"]))
        passed = []
        for ep in parts:
            for action in ep.actions:
                cell.step_action(action.astype(np.float64))
            passed.append(cell.monitor.stage_index > ep.meta["stage"])
        return passed, cell.success()
    finally:
        cell.close()


def _arrays(steps: list[tuple]) -> dict[str, np.ndarray]:
    obs = [o for o, _ in steps]
    return {
        "static_rgb": np.stack([o.static_rgb for o in obs]),
        "gripper_rgb": np.stack([o.gripper_rgb for o in obs]),
        "joints": np.stack([o.joints for o in obs]).astype(np.float32),
        "tcp_pose": np.stack([o.tcp.as_vector() for o in obs]).astype(np.float32),
        "gripper": np.array([o.gripper_opening for o in obs], dtype=np.float32),
        "actions": np.stack([a for _, a in steps]),
    }
