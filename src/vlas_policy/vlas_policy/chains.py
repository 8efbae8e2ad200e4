"""CALVIN-style long-horizon evaluation: chains of 5 basic subtasks in one scene.

As CALVIN's protocol: a chain starts from a new scene (an unseen seed) with the robot at
home; each subtask is a basic-family task sampled on the scene as the previous subtasks left
it (the robot is not reset), given as one instruction (a held-out phrasing, as text or as
speech by one held-out person per chain, `evaluation.speakers`); the chain stops at its
first failure. Reported: the share of chains that completed 1..5 subtasks in a row, and
Len, the mean number completed.

    results = [run_chain(cell, policy, spec) for spec in chain_specs(...)]
    summarize_chains(results)   # {"success_in_a_row": [..5], "len": 2.4, "n": 20}
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from sim_bridge.cell import SimCell
from sim_bridge.tasks import CALVIN_FAMILIES, TaskSamplingError, sample_task
from vlas_speech.frontend import decode_audio
from vlas_speech.voices import synthesize

from vlas_policy.data import paraphrases
from vlas_policy.data.record import phrasing_key, stage_values
from vlas_policy.evaluation import run_stage, speakers
from vlas_policy.policy import STOP_PATIENCE, VLASPolicy

CHAIN_LENGTH = 5
CHAIN_SEED_BASE = 4_000_000_000  # apart from training seeds and the single-task evaluation
SUBTASK_STEPS = 200  # steps per subtask (CALVIN: 360 at 30 Hz; ours run at 10 Hz)


@dataclass
class ChainResult:
    seed: int
    modality: str
    voice: str
    instructions: list[str] = field(default_factory=list)
    families: list[str] = field(default_factory=list)
    completed: int = 0
    chunk_ms: list[float] = field(default_factory=list)


def run_chain(
    cell: SimCell,
    policy: VLASPolicy,
    index: int,
    modality: str,
    speech_encoder=None,
    stop_patience: int = STOP_PATIENCE,
) -> ChainResult:
    """Chain `index` (its scene seed, subtasks, phrasings and voice are fixed by the index,
    so text and speech runs see the same chains)."""
    seed = CHAIN_SEED_BASE + index
    rng = np.random.default_rng([seed, 11])
    people = speakers()
    voice = people[index % len(people)]
    cell.reset(seed=seed)
    result = ChainResult(seed, modality, voice.key)
    for _ in range(CHAIN_LENGTH):
        task = None
        for family in rng.permutation(CALVIN_FAMILIES):
            try:
                task = sample_task(rng, cell.scene, str(family))
                break
            except TaskSamplingError:
                continue
        if task is None:
            break
        text, _ = paraphrases.render(
            phrasing_key(task, 0), stage_values(task, 0, {}), rng, "held_out"
        )
        result.instructions.append(text)
        result.families.append(task.family)
        cell.set_task(task)
        if modality == "speech":
            samples, _ = decode_audio(synthesize(text, voice))
            policy.set_instruction(speech_states=speech_encoder.encode(samples), knowledge="")
        else:
            policy.set_instruction(text=text, knowledge="")
        passed, _, _, chunk_s = run_stage(cell, policy, SUBTASK_STEPS, stop_patience)
        result.chunk_ms += [round(1000 * s, 1) for s in chunk_s]
        if not passed:
            break
        result.completed += 1
    return result


def summarize_chains(results: list[ChainResult]) -> dict:
    """Share of chains with at least k subtasks done in a row (k = 1..5) and Len."""
    done = np.array([r.completed for r in results])
    return {
        "n": len(results),
        "success_in_a_row": [float(np.mean(done >= k)) for k in range(1, CHAIN_LENGTH + 1)],
        "len": float(done.mean()) if len(done) else 0.0,
    }
