"""Training rows from freshly sampled scenes, as the policy sees them when an instruction comes.

No demonstrations are needed: a scene of each seed is sampled with a task of a given family,
its first stage phrased (a random phrasing of the split, the task's knowledge) and, where the
head reads what the static view shows, labelled with a pixel class's share per vision token
(train/pointer_labels.py). The one-part stages that read the prefix against the frozen
vision tokens (train/goal_query.py, train/scene_pointer.py) build their rows here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class ScenePrompt:
    text: str
    knowledge: str
    voice: str | None  # spoken in this voice (key), else typed
    family: str
    target: str | None  # the pixel class labelled; None: the row has no label


def scene_rows(proc, vcfg, scenes: int, seed_base: int, split: str, voices: list[str],
               spoken: float, noise: float, seed: int, family_of, target_of, bare: float = 0.0,
               previews: int = 0, preview_steps: int = 40):  # fmt: skip
    """The prompts, (N, 3, S, S) stacked frames (normalized) and (N, T) labels of scenes
    `seed_base + i` (i < `scenes`) with a task of `family_of(i)`. Each scene gives its home
    frame and `previews` frames 1..`preview_steps` scripted expert steps on the way to the
    target (train/relabel.py `expert_chunk`, kinematic), all with the same prompt.
    `target_of(task)` names the pixel class labelled (None: zeros); scenes without a task of
    the family, or whose target the static camera does not show, are skipped. Each prompt has
    a speaker's knowledge (the task's, or a random one where it needs none, as the cell
    retrieves one for whoever speaks), but a share `bare` of them none; with probability
    `noise` some of its words are made up and put in (train/destination.py `noisy`, never an
    object's name); a share `spoken` is spoken in one of `voices`."""
    from sim_bridge.cell import SimCell
    from sim_bridge.tasks import TaskSamplingError
    from tqdm import tqdm
    from voice_rag.knowledge import render_knowledge

    from vlas_policy.data import paraphrases
    from vlas_policy.data.record import phrasing_key, stage_values, task_knowledge
    from vlas_policy.train.destination import noisy
    from vlas_policy.train.pointer_labels import pointer_target
    from vlas_policy.train.relabel import expert_chunk

    rng = np.random.default_rng(seed)
    prompts, pixels, labels = [], [], []
    cell = SimCell("ur5", camera_size=(vcfg.image_size, vcfg.image_size))

    def label(target) -> np.ndarray:
        if target is None:
            return np.zeros(vcfg.token_side**2, np.float32)
        static = cell.scene.label_map(cell.world.render_segmented("static")[1])
        return pointer_target(static, target, vcfg)

    try:
        for i in tqdm(range(scenes), desc=f"scene frames ({split})"):
            family = family_of(i)
            try:
                task = cell.reset(seed=seed_base + i, family=family)
            except TaskSamplingError:
                continue
            target = target_of(task)
            first = label(target)
            if target is not None and not first.any():
                continue
            names = cell.scene.object_names()
            knowledge, aliases = task_knowledge(task, rng, names)
            text, _ = paraphrases.render(phrasing_key(task, 0), stage_values(task, 0, aliases),
                                         rng, split)  # fmt: skip
            if rng.random() < noise:
                text = noisy(text, {w for n in (*names, "tray") for w in n.split()}, rng)
            voice = voices[int(rng.integers(len(voices)))] if rng.random() < spoken else None
            prompt = ScenePrompt(text, "" if rng.random() < bare else render_knowledge(knowledge),
                                 voice, family, target)  # fmt: skip
            for k in range(previews + 1):
                shares = first
                if k:
                    expert_chunk(cell, task.stages[0].obj, int(rng.integers(1, preview_steps + 1)))
                    shares = label(target)
                    if target is not None and not shares.any():
                        continue
                obs = cell.observe(images=True)
                prompts.append(prompt)
                pixels.append(proc.pixels(obs.static_rgb, obs.gripper_rgb))
                labels.append(torch.from_numpy(shares))
    finally:
        cell.close()
    return prompts, torch.stack(pixels), torch.stack(labels)


@torch.no_grad()
def frame_keys(model, pixels: torch.Tensor, batch: int = 64) -> torch.Tensor:
    """(N, T, width) the target pointer's frozen keys of (N, 3, S, S) frames' vision tokens."""
    return torch.cat([model.pointer.k(model._modal_tokens(pixels[i : i + batch], None)[0]).float()
                      for i in range(0, len(pixels), batch)])  # fmt: skip


def per_family(ok: np.ndarray, prompts: list[ScenePrompt], families, name: str,
               rows: np.ndarray | None = None) -> dict:  # fmt: skip
    """`{name}_{family}_{typed|spoken}`: the share of (N,) `ok` over each family's typed and
    spoken rows (of `rows` only, if given), None where there are none."""
    spoken = np.array([p.voice is not None for p in prompts])
    out = {}
    for family in families:
        of = np.array([p.family == family for p in prompts])
        if rows is not None:
            of &= rows
        for kind, sel in (("typed", of & ~spoken), ("spoken", of & spoken)):
            out[f"{name}_{family}_{kind}"] = float(ok[sel].mean()) if sel.any() else None
    return out


def family_hits(log_attn: torch.Tensor, labels: torch.Tensor, prompts: list[ScenePrompt],
                side: int, families) -> dict:  # fmt: skip
    """Per family of `families`, typed and spoken: the share of the labelled rows whose most
    attended token of the static view (the stacked image's top half) shows the target."""
    peak = log_attn[:, : (side // 2) * side].argmax(1)
    hit = (labels[torch.arange(len(labels)), peak] > 0).numpy()
    return per_family(hit, prompts, families, "val_hit", (labels.sum(1) > 0).numpy())
