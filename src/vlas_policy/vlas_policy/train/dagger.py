"""DAgger rows: the scripted expert's next chunk from the states a trained policy reaches.

    python -m vlas_policy.train.dagger --policy runs/x/robot_pointer --out data/dagger.npz \
        --episodes 160 --seed 0
    python -m vlas_policy.train.run --stage robot ... --dagger data/dagger.npz

The demonstrations only show the expert's own states: it never misses a grasp, so a policy
that closes its jaws 4 cm beside the object has never seen what to do next (the copycat
and compounding-error problem of behaviour cloning; DAgger, Ross et al. 2011). Here the
policy runs on training scenes (random seeds of the generator's range, training phrasings,
the speaker's knowledge as the generator draws it, text instructions) and before each of
its chunks the expert, taking over from exactly that state (`ScriptedExpert.take_over`),
previews its next r actions inside `SimCell.lookahead()` (undone afterwards): the label.
With probability `beta` that chunk is executed instead of the policy's (`beta_after_grasp`
once the expert is past the grasp, or the push's start), so the episodes also reach later
phases: the carry, the lowering over the destination, the release. An episode ends on the
task's success, the policy's <stop>, or `max_steps`.

The file has the layout of train/relabel.py's (one scene per row) plus per row: `done` (the
expert ends the stage within the chunk), `place` (where the expert grasps the stage's
object; once it holds it, where it will let it go, `ScriptedExpert.release_pos`; NaN
otherwise and for pushes), `static_labels` (the static view's pixel
classes now, for the pointer's target while the object is still to be reached) and the
row's `family`, `phase` and `seed`. It is rewritten (temp file, rename) every
`--save-every` episodes; the same command resumes after the episodes already in it, and
episode i depends only on (seed, i), so a resumed file equals an uninterrupted one, and
`--workers N` (N processes, gathered in order) writes the same file as one.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vlas_policy.train.relabel import save

TRAIN_SEED_RANGE = 2**31 - 1  # scene seeds as the generator draws them (below the evaluation's)
PRE_GRASP = ("approach", "descend", "close", "pre_push")  # phases with the object still in place
CARRIED = ("lift", "carry", "lower", "raise", "turn")  # phases with the object in the jaws
FIELDS = ("static", "gripper", "proprio", "chunk", "done", "place", "static_labels",
          "instruction", "knowledge", "target", "family", "phase", "seed", "episode")  # fmt: skip


def expert_label(cell, r: int):
    """(chunk (r, 7), done, phase, place (3,): the grasp, or the release once past it) of the
    expert taking over the cell's state, or None when it has nothing left to do. The chunk
    ends early when the stage is done and is padded as the demos are (hold still, the last
    gripper command)."""
    from sim_bridge.expert import ScriptedExpert

    with cell.lookahead():
        expert = ScriptedExpert(cell)
        expert.take_over()
        if expert.done:
            return None
        stage, phase = expert.stage_index, expert.phase
        place = np.full(3, np.nan, np.float32)
        release = expert.release_pos(cell.world.tcp_pose()) if phase in CARRIED else None
        if phase in PRE_GRASP[:3]:
            place[:] = expert.grasp_pos(expert.stage.obj)
        elif release is not None:
            place[:] = release
        actions = []
        while len(actions) < r:
            a = expert.act()
            if expert.done or expert.stage_index != stage:
                break
            actions.append(a.astype(np.float32))
            cell.step_action(a)
    if not actions:
        return None
    done = len(actions) < r
    chunk = np.zeros((r, 7), np.float32)
    chunk[: len(actions)] = actions
    chunk[len(actions) :, 6] = actions[-1][6]
    return chunk, done, phase, place


def collect_episode(cell, policy, family: str, seed: int, index: int, beta: float,
                    max_steps: int, beta_after_grasp: float) -> list[dict]:  # fmt: skip
    """The rows of episode `index`: policy rollout on a fresh training scene, labeled."""
    from sim_bridge.tasks import TaskSamplingError
    from voice_rag.knowledge import render_knowledge

    from vlas_policy.data import paraphrases
    from vlas_policy.data.record import phrasing_key, stage_values, task_knowledge
    from vlas_policy.evaluation import run_stage

    rng = np.random.default_rng([seed, index])
    scene_seed = int(rng.integers(TRAIN_SEED_RANGE))
    try:
        task = cell.reset(seed=scene_seed, family=family)
    except TaskSamplingError:
        return []
    knowledge, aliases = task_knowledge(task, rng, cell.scene.object_names())
    know = render_knowledge(knowledge)
    rows, steps = [], 0

    def label(obs, seen):
        """Record the expert's chunk from here; execute it (not the policy's) with prob beta
        (beta_after_grasp past the grasp)."""
        out = expert_label(cell, policy.r)
        if out is None:
            return None
        chunk, done, phase, place = out
        labels = np.zeros(obs.static_rgb.shape[:2], np.uint8)
        if phase in PRE_GRASP:
            labels = cell.scene.label_map(cell.world.render_segmented("static")[1])
        rows.append({"static": obs.static_rgb, "gripper": obs.gripper_rgb,
                     "proprio": seen.proprio, "chunk": chunk, "done": done, "place": place,
                     "static_labels": labels, "instruction": text, "knowledge": know,
                     "target": task.stages[stage].obj, "family": family, "phase": phase,
                     "seed": scene_seed, "episode": index})  # fmt: skip
        share = beta if phase in PRE_GRASP else beta_after_grasp
        return chunk if rng.random() < share else None

    while not cell.monitor.done and steps < max_steps:
        stage = cell.monitor.stage_index
        text = paraphrases.render(phrasing_key(task, stage), stage_values(task, stage, aliases),
                                  rng)[0]  # fmt: skip
        policy.set_instruction(text=text, knowledge=know)
        passed, n, _, _ = run_stage(cell, policy, max_steps - steps, before_chunk=label)
        steps += n
        if not passed:
            break
    return rows


def to_arrays(rows: list[dict]) -> dict:
    """Rows -> the file's arrays (relabel.py's layout: every row its own scene)."""
    out = {k: np.stack([r[k] for r in rows]) for k in FIELDS}
    out["scene"] = np.arange(len(rows))
    return out


def from_arrays(d: dict) -> list[dict]:
    return [{k: d[k][i] for k in FIELDS} for i in range(len(d["scene"]))]


_WORKER: dict = {}  # this process's policy and sim, opened by its first episode


def _episode(job) -> list[dict]:
    import torch
    from sim_bridge.cell import SimCell

    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import VLASPolicy

    policy_dir, threads, family, seed, index, beta, max_steps, beta_after_grasp = job
    if not _WORKER:
        torch.set_num_threads(threads)
        _WORKER["policy"] = VLASPolicy.from_checkpoint(policy_dir)
        with quiet_native_output():
            _WORKER["cell"] = SimCell(_WORKER["policy"].model.cfg.robot, camera_size=(64, 64))
    return collect_episode(_WORKER["cell"], _WORKER["policy"], family, seed, index, beta,
                           max_steps, beta_after_grasp)  # fmt: skip


def collect(policy_dir: Path, out: Path, episodes: int, seed: int = 0, beta: float = 0.3,
            max_steps: int = 120, families: list[str] | None = None, save_every: int = 10,
            threads: int = 1, workers: int = 1, progress: bool = True,
            beta_after_grasp: float | None = None) -> int:  # fmt: skip
    """Collect (or resume) `episodes` episodes into `out`; returns the number of rows.

    With `workers` > 1 the episodes run in that many processes (each its own policy and sim)
    and are gathered in order, so the file is the same as with one."""
    from sim_bridge.tasks import FAMILIES

    families = list(families or FAMILIES)
    beta_after_grasp = beta if beta_after_grasp is None else beta_after_grasp
    rows: list[dict] = []
    if out.exists():
        with np.load(out) as f:
            rows = from_arrays({k: f[k] for k in f.files})
    start = 1 + max((int(r["episode"]) for r in rows), default=-1)
    jobs = [(policy_dir, threads, families[i % len(families)], seed, i, beta, max_steps,
             beta_after_grasp) for i in range(start, episodes)]  # fmt: skip
    pool = None
    if workers > 1 and len(jobs) > 1:
        # Fresh interpreters: a forked child of a process that has run torch's thread pool
        # can hang in it, and inherits the parent's sim connection.
        pool = mp.get_context("spawn").Pool(min(workers, len(jobs)))
    try:
        results = pool.imap(_episode, jobs) if pool else map(_episode, jobs)
        bar = tqdm(results, desc="dagger", disable=not progress, initial=start, total=episodes)
        for i, episode in enumerate(bar, start):
            rows += episode
            bar.set_postfix(rows=len(rows))
            if rows and ((i + 1) % save_every == 0 or i + 1 == episodes):
                save(to_arrays(rows), out)
    finally:
        if pool:
            pool.terminate()
            pool.join()
        if "cell" in _WORKER:
            _WORKER.pop("cell").close()
        _WORKER.clear()
    return len(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--policy", type=Path, required=True, help="the checkpoint that rolls out")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=160)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--beta", type=float, default=0.3, help="share of chunks the expert executes")
    ap.add_argument("--beta-after-grasp", type=float, default=None,
                    help="share once the expert is past the grasp (default: --beta)")  # fmt: skip
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--families", nargs="*", default=None)
    ap.add_argument("--save-every", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process")
    ap.add_argument("--workers", type=int, default=1, help="processes rolling out episodes")
    a = ap.parse_args(argv)
    n = collect(a.policy, a.out, a.episodes, a.seed, a.beta, a.max_steps, a.families,
                a.save_every, a.threads, a.workers, beta_after_grasp=a.beta_after_grasp)  # fmt: skip
    print(f"dagger: {n} rows -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
