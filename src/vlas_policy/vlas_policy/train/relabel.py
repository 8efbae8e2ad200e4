"""Home-pose relabeling: every object of every demo scene as the target of a first chunk.

    python -m vlas_policy.train.relabel --data data/demos --out data/relabel.npz
    python -m vlas_policy.train.run --stage robot ... --relabel data/relabel.npz

At the home pose the arm's pose says nothing about the task, so the first chunk is the one
decision that the views and the instruction alone must make (later steps can also be read off
where the arm already is: see VLASConfig.proprio_keep). A demonstration makes that decision
once per scene, for one object. Here each demo scene is rebuilt in the sim from its seed
(kept only when its rendered home view matches the stored first frame), and for every object
in it the scripted expert's first r actions towards that object are recorded (stepped
kinematically: the approach is in free space), under a training
phrasing of "lift <object>" and of "pick up my <alias>" with knowledge saying the speaker owns
it (drawn as the generator draws personal knowledge). Text instructions only; no goal target
(NaN: the goal loss skips these rows).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vlas_policy.model.processor import VLASProcessor
from vlas_policy.train.batches import StepTable

FRAME_TOLERANCE = 2.0  # mean |uint8 difference| between the rebuilt and the stored home view


def owner_task(obj: str, scene_names: list[str], rng: np.random.Generator):
    """An ownership task on `obj`, with a random owned object of the other kind."""
    from sim_bridge.tasks import REGIONS, Stage, Task

    kind = obj.split()[-1]
    owns = {kind: obj}
    for other in ("cup", "block"):
        names = [n for n in scene_names if n.endswith(other)]
        if other != kind and names:
            owns[other] = str(rng.choice(names))
    knowledge = {"owns": owns, "prefers_region": str(rng.choice(list(REGIONS)))}
    return Task("ownership", (Stage("lift", obj, None, f"pick up my {kind}"),), knowledge,
                ("owns",))  # fmt: skip


def rebuilt_scenes(episodes: Iterable, robot: str, skipped: list[int]):
    """(episode, cell) for each stage-0 `robot` record among `episodes` whose scene the sim
    rebuilds at the home pose exactly as stored (within FRAME_TOLERANCE); the others are
    counted in `skipped[0]`. The cell is reused between scenes and closed at the end."""
    from sim_bridge.cell import SimCell
    from sim_bridge.tasks import Task

    from vlas_policy.data.record import quiet_native_output

    cell = None
    try:
        for ep in episodes:
            meta = ep.meta
            if meta.get("stage", 0) != 0 or meta.get("robot", robot) != robot:
                continue
            size = int(ep.static_rgb.shape[1])
            if cell is None or cell.world.camera_size != (size, size):
                if cell is not None:
                    cell.close()
                with quiet_native_output():
                    cell = SimCell(robot, camera_size=(size, size))
            cell.reset_recorded(meta["seed"], Task.from_dict(meta["task"]))
            home = cell.observe(images=True).static_rgb.astype(np.float64)
            if np.abs(home - ep.static_rgb[0]).mean() > FRAME_TOLERANCE:
                skipped[0] += 1
                continue
            yield ep, cell
    finally:
        if cell is not None:
            cell.close()


def lift_task(obj: str):
    from sim_bridge.tasks import Stage, Task

    return Task("lift", (Stage("lift", obj, None, f"lift the {obj}"),))


def expert_chunk(cell, obj: str, steps: int) -> list[np.ndarray]:
    """From the home pose, the scripted expert's first `steps` actions of lifting `obj`,
    stepped kinematically (the objects stay put: the arm only previews free moves)."""
    from sim_bridge.expert import ScriptedExpert

    cell.rehome(lift_task(obj))
    expert = ScriptedExpert(cell)
    chunk = []
    for _ in range(steps):
        chunk.append(expert.act().astype(np.float32))
        cell.step_action(chunk[-1].astype(np.float64), physics=False)
    return chunk


def relabel_samples(episodes: Iterable, r: int, robot: str, seed: int = 0, progress=True) -> dict:
    """Arrays of the relabeled samples of the stage-0 `robot` records among `episodes`:
    per scene its first frames and proprio, per sample its scene, chunk, texts and the object
    it goes to."""
    from voice_rag.knowledge import render_knowledge

    from vlas_policy.data import paraphrases
    from vlas_policy.data.record import stage_values, task_knowledge

    rng = np.random.default_rng([seed, 31])
    scenes: dict[str, list] = {"static": [], "gripper": [], "proprio": [], "episode": []}
    rows: dict[str, list] = {k: [] for k in ("scene", "chunk", "instruction", "knowledge",
                                             "target")}  # fmt: skip
    skipped = [0]
    scenes_it = rebuilt_scenes(episodes, robot, skipped)
    for ep, cell in tqdm(scenes_it, desc="relabel", disable=not progress):
        s = len(scenes["static"])
        scenes["static"].append(ep.static_rgb[0])
        scenes["gripper"].append(ep.gripper_rgb[0])
        scenes["proprio"].append(ep.proprio(0))
        scenes["episode"].append(int(ep.meta["episode"]))
        names = cell.scene.object_names()
        for obj in names:
            chunk = expert_chunk(cell, obj, r)
            lift = lift_task(obj)
            own = owner_task(obj, names, rng)
            knowledge, aliases = task_knowledge(own, rng, names)
            for text, know in (
                (paraphrases.render("lift", stage_values(lift, 0, {}), rng)[0], ""),
                (paraphrases.render("ownership", stage_values(own, 0, aliases), rng)[0],
                 render_knowledge(knowledge)),
            ):  # fmt: skip
                rows["scene"].append(s)
                rows["chunk"].append(np.stack(chunk))
                rows["instruction"].append(text)
                rows["knowledge"].append(know)
                rows["target"].append(obj)
    if not rows["scene"]:
        raise ValueError(
            f"no demo scene could be rebuilt ({skipped[0]} differed from their frames)"
        )
    if progress:
        print(f"relabel: {len(scenes['static'])} scenes, {len(rows['scene'])} samples; "
              f"{skipped[0]} scenes differed from their stored frames, skipped")  # fmt: skip
    out = {k: np.stack(v) for k, v in scenes.items()}
    out.update(scene=np.asarray(rows["scene"]), chunk=np.stack(rows["chunk"]),
               instruction=np.asarray(rows["instruction"]),
               knowledge=np.asarray(rows["knowledge"]), target=np.asarray(rows["target"]))  # fmt: skip
    return out


def save(samples: dict, path: Path) -> None:
    """Written to a temp name, then renamed: a killed run leaves no half file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez(tmp, **samples)
    os.replace(tmp, path)


def load_table(path: Path, proc: VLASProcessor, exclude: set[int] = frozenset(),
               labels: dict[int, np.ndarray] | None = None) -> StepTable:  # fmt: skip
    """The samples of `path` as StepTable rows (views stacked at the model's resolution),
    leaving out the scenes of the demo episodes in `exclude` (the held-out ones); with
    `labels` (pointer_labels.home_label_maps) also their target pointer labels. A file of
    train/dagger.py's carries its own per-row `done`, `place` and `static_labels` (the
    pointer's labels then come from those; with the held pointer, also from its release
    places)."""
    with np.load(path) as f:
        d = {k: f[k] for k in f.files}
    if d["chunk"].shape[1] != proc.cfg.chunk_size:
        raise ValueError(f"{path}: chunks of {d['chunk'].shape[1]}, model r={proc.cfg.chunk_size}")
    own_labels = "static_labels" in d  # DAgger rows: not demo scenes, nothing to exclude
    if own_labels:
        rows = np.arange(len(d["scene"]))
    else:
        rows = np.flatnonzero(~np.isin(d["episode"][d["scene"]], sorted(exclude)))
    images = np.stack([proc.image(a, b) for a, b in zip(d["static"], d["gripper"], strict=True)])
    scene, n = d["scene"][rows], len(rows)
    pointer = None
    if labels is not None:
        from vlas_policy.train.pointer_labels import pointer_target

        if "target" not in d:
            raise ValueError(f"{path} names no target objects: build it again (relabel)")
        pointer = np.zeros((n, proc.cfg.vision.n_tokens), np.float32)
        for k, i in enumerate(rows):
            if own_labels:
                lab = d["static_labels"][d["scene"][i]]
            else:
                lab = labels.get(int(d["episode"][d["scene"][i]]))
            if lab is not None:
                pointer[k] = pointer_target(lab, str(d["target"][i]), proc.cfg.vision)
        if own_labels and proc.cfg.held_pointer:
            _held_targets(pointer, d, rows, proc.cfg)
    done = d["done"][rows].astype(bool) if "done" in d else np.zeros(n, bool)
    place = d["place"][rows].astype(np.float32) if "place" in d else None
    return StepTable(
        images[scene], d["proprio"][scene].astype(np.float32), d["chunk"][rows].astype(np.float32),
        done, np.full((n, 3), np.nan, np.float32), np.arange(n),
        [str(d["instruction"][i]) for i in rows], [str(d["knowledge"][i]) for i in rows],
        [None] * n, {}, pointer, place,
    )  # fmt: skip


def _held_targets(pointer: np.ndarray, d: dict, rows: np.ndarray, cfg) -> None:
    """The held pointer's targets of DAgger rows (in place): where the static camera sees
    the expert's release point (`place` of the rows that hold the object: a carrying phase,
    jaws closed), as pointer_labels.episode_targets labels the demonstrations' held steps."""
    from vlas_policy.train.dagger import CARRIED
    from vlas_policy.train.pointer_labels import holding, release_target

    scene = d["scene"][rows]
    held = np.isin(d["phase"][rows], CARRIED) & np.isfinite(d["place"][rows]).all(1)
    held &= holding(d["proprio"][scene], cfg)
    for k in np.flatnonzero(held):
        pointer[k] = release_target(d["place"][rows[k]], d["static"].shape[1:3], cfg.vision)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, required=True, help="a demos directory")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--r", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--limit", type=int, default=None, help="first N records only")
    a = ap.parse_args(argv)
    from itertools import islice

    from vlas_policy.data.loader import DemoDataset

    episodes = islice(iter(DemoDataset(a.data, successful_only=True)), a.limit)
    save(relabel_samples(episodes, a.r, a.robot, a.seed), a.out)
    print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
