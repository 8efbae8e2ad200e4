"""Closed-loop evaluation of the policy core on the in-process sim (no ROS), as the cell runs it.

Each episode: a scene from an unseen seed, a task of the family, the speaker one of
SPEAKERS different held-out people of the voice bank (`episode_voice`) saying a (by default
held-out) phrasing of the instruction, and the speaker's knowledge drawn as the data
generator draws it and rendered by voice_rag. The
policy (`VLASPolicy`, the class policy_node wraps) gets the clip's Whisper states or the
text, the knowledge (or none), and both camera views plus /joint_states-ordered proprio
through `ProprioBuilder`; its token chunks are decoded with the shared token scheme and
executed step by step with `SimCell.step_action` (the detokenizer's action semantics).

An episode ends as policy_node ends a task: the sim's success signal, the model's learned
<stop> (`stop_patience` chunks in a row), or the step cap (`cap_factor` times the scripted
expert's steps on the same scene, plus 20). A two-stage task gets its second instruction (a new clip in the
same voice) once the first stage succeeds; it succeeds when both have. Seeds where the
expert itself fails are skipped (counted). Every condition of a family sees the same scenes,
voices, phrasings and knowledge, so the rows are paired.

Conditions (policy, instruction modality, knowledge):
    basic families:    text (VLAS, text + RAG), speech (VLAS, speech + RAG)
    personal families: vlas_rag (speech + RAG), vlas_no_rag (speech, no knowledge),
                       vla (VLA baseline, text, no knowledge), vla_rag (VLA, text + RAG),
                       vla_asr_rag (the ASR cascade: the clip transcribed by faster-whisper
                       on the same Whisper-base, then the VLA with text + RAG; optional)
"""

from __future__ import annotations

import functools
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from sim_bridge.cell import SimCell
from sim_bridge.expert import run_expert_episode
from sim_bridge.tasks import (
    CALVIN_FAMILIES,
    FAILURES,
    PERSONAL_FAMILIES,
    Task,
    TaskSamplingError,
)
from vlas_speech.frontend import decode_audio
from vlas_speech.voices import Voice, sample_voices, synthesize
from voice_rag.knowledge import render_knowledge

from vlas_policy.action_tokens import decode
from vlas_policy.data import paraphrases
from vlas_policy.data.record import phrasing_key, stage_values, task_knowledge
from vlas_policy.policy import STOP_PATIENCE, Observation, ProprioBuilder, VLASPolicy

EVAL_SEED_BASE = 3_000_000_000  # scene seeds above every seed the generator draws (< 2**31)
SPEAKERS = 60  # held-out people the benchmarks speak with (the held-out bank has 66)


@dataclass(frozen=True)
class Condition:
    name: str
    policy: str  # "vlas" or "vla"
    modality: str  # "speech" or "text"
    knowledge: bool  # the Voice RAG knowledge in the prompt


BASIC_CONDITIONS = (
    Condition("text", "vlas", "text", True),
    Condition("speech", "vlas", "speech", True),
)
PERSONAL_CONDITIONS = (
    Condition("vlas_rag", "vlas", "speech", True),
    Condition("vlas_no_rag", "vlas", "speech", False),
    Condition("vla", "vla", "text", False),
    Condition("vla_rag", "vla", "text", True),
    Condition("vla_asr_rag", "vla", "asr", True),
)


def conditions_for(family: str) -> tuple[Condition, ...]:
    return PERSONAL_CONDITIONS if family in PERSONAL_FAMILIES else BASIC_CONDITIONS


@dataclass
class EpisodeSpec:
    """Everything one evaluation episode needs, fixed before any policy runs."""

    family: str
    index: int
    seed: int
    task: Task
    voice: Voice
    instructions: list[str]
    knowledge: str
    max_steps: int
    speech_states: list[np.ndarray] = field(default_factory=list)  # one per stage
    transcripts: list[str] = field(default_factory=list)  # ASR of each stage's clip
    profile: dict = field(default_factory=dict)  # the knowledge as a profile stores it
    template_ids: list[str] = field(default_factory=list)  # each stage's (paraphrases.render)


@dataclass
class EpisodeResult:
    family: str
    condition: str
    seed: int
    voice: str
    instructions: list[str]
    success: bool
    stages_done: int
    steps: int
    ended_by: str  # success | model_stop | step_cap
    chunks: int
    chunk_ms_mean: float
    failure: str = ""  # why the stage it ended on did not pass (sim_bridge.tasks.FAILURES)
    template_ids: list[str] = field(default_factory=list)  # each stage's (paraphrases.render)
    stalled_chunks: int = 0  # chunks sampled, the arm standing still (stall_check.py)
    taken: str = ""  # the object a wrong_object stage acted on instead (TaskMonitor.taken)
    objects: list[str] = field(default_factory=list)  # each stage's object, as the task has it
    pointed: list[str] = field(default_factory=list)  # per stage begun: `pointed_object`


def make_spec(
    cell: SimCell,
    family: str,
    index: int,
    phrasings: str,
    speech_encoder,
    asr=None,
    cap_factor: float = 1.5,
) -> EpisodeSpec | None:
    """The episode `index` of `family`; None when the scripted expert fails on its scene."""
    seed = EVAL_SEED_BASE + 1000 * index + _family_id(family)
    rng = np.random.default_rng([seed, 7])
    try:
        task = cell.reset(seed=seed, family=family)
    except TaskSamplingError:
        return None
    seed = cell.scene.seed  # where the family has no task on seed's scene, the cell redrew it
    expert = run_expert_episode(cell, images=False)
    if not expert.success:
        return None
    knowledge, aliases = task_knowledge(task, rng, cell.scene.object_names())
    rendered = [
        paraphrases.render(phrasing_key(task, i), stage_values(task, i, aliases), rng, phrasings)
        for i in range(len(task.stages))
    ]
    instructions = [text for text, _ in rendered]
    voice = episode_voice(family, index)
    states, transcripts = [], []
    if speech_encoder is not None or asr is not None:
        for text in instructions:
            samples, _ = decode_audio(synthesize(text, voice))
            if speech_encoder is not None:
                states.append(speech_encoder.encode(samples))
            if asr is not None:
                transcripts.append(asr.transcribe(samples))
    return EpisodeSpec(
        family, index, seed, task, voice, instructions, render_knowledge(knowledge),
        int(cap_factor * expert.steps) + 20, states, transcripts, knowledge.to_dict(),
        [template_id for _, template_id in rendered],
    )  # fmt: skip


def needed_knowledge(spec: EpisodeSpec) -> str:
    """The episode's knowledge text with only the facts its task relies on (Task.needs: the
    owned objects, the place preference), an ablation of the rest of the speaker's profile
    (objects the task does not use, a favorite color)."""
    needs, prof = spec.task.needs, spec.profile
    return render_knowledge({
        "ownership": prof["ownership"] if "owns" in needs else [],
        "preferences": [p for p in prof["preferences"]
                        if p["key"] == "place" and "prefers_region" in needs],
        "notes": [],
    })  # fmt: skip


@functools.cache
def speakers() -> tuple[Voice, ...]:
    """The benchmarks' speakers: SPEAKERS pairwise `distinct` held-out voices, people who
    differ in timbre or clearly in pitch, never heard in training."""
    return tuple(sample_voices("held_out", SPEAKERS, seed=0, people=True))


def episode_voice(family: str, index: int) -> Voice:
    """Who speaks episode `index` of `family`: within the basic and within the personal
    families every episode has another person until the speakers run out (10 episodes per
    family: 60 and 40 different people)."""
    group = PERSONAL_FAMILIES if family in PERSONAL_FAMILIES else CALVIN_FAMILIES
    people = speakers()
    return people[(index * len(group) + group.index(family)) % len(people)]


def _family_id(family: str) -> int:
    return (CALVIN_FAMILIES + PERSONAL_FAMILIES).index(family)


def run_stage(
    cell: SimCell, policy: VLASPolicy, max_steps: int, stop_patience: int = STOP_PATIENCE,
    on_chunk=None, before_chunk=None,
) -> tuple[bool, int, str, list[float]]:  # fmt: skip
    """Run the policy (its instruction already set) on the cell's current task stage until
    the stage passes, the model stops `stop_patience` chunks in a row, or `max_steps`;
    returns (passed, steps, ended_by, seconds per chunk). The loop policy_node runs, in-process.
    `on_chunk(obs, chunk, seen)`, if given, sees every observation, the chunk predicted from
    it and what the policy was given (its Observation). `before_chunk(obs, seen)`, if given,
    is asked first: the (r, 7) actions it returns are executed instead of a policy chunk (and
    count for no stop); None lets the policy act."""
    proprio = _proprio_of(policy)
    stage = cell.monitor.stage_index
    steps = stops = 0
    chunk_s = []
    while steps < max_steps:
        obs = cell.observe(images=True)
        t0 = time.perf_counter()
        seen = _seen(cell, obs, proprio)
        actions = None if before_chunk is None else before_chunk(obs, seen)
        chunk = None
        if actions is None:
            chunk = policy.predict_chunk(seen)
            chunk_s.append(time.perf_counter() - t0)
            if on_chunk is not None:
                on_chunk(obs, chunk, seen)
            actions = decode(chunk.tokens, policy.vocab_size)
        for action in actions:
            cell.step_action(np.asarray(action, dtype=np.float64))
            steps += 1
            if cell.monitor.stage_index != stage or steps >= max_steps:
                break
        if cell.monitor.stage_index != stage or cell.monitor.done:
            return True, steps, "success", chunk_s
        if chunk is not None:
            stops = stops + 1 if chunk.stop else 0
        if stops >= stop_patience:
            return False, steps, "model_stop", chunk_s
    return False, steps, "step_cap", chunk_s


def _proprio_of(policy: VLASPolicy) -> ProprioBuilder:
    cfg = policy.model.cfg
    return ProprioBuilder(cfg.robot, cfg.proprio_joints, cfg.proprio_tcp)


def _seen(cell: SimCell, obs, proprio: ProprioBuilder) -> Observation:
    """What the policy is given of the cell's observation `obs`."""
    return Observation(obs.static_rgb, obs.gripper_rgb,
                       proprio(list(cell.robot.joint_names), obs.joints))  # fmt: skip


def pointed_object(cell: SimCell, policy: VLASPolicy) -> str | None:
    """The object the target pointer's most attended token shows in the static view now,
    under the policy's current instruction (the sim's label map; "" where it shows none),
    read without the instruction's held readings; None without a pointer. On a stage's first
    frame it tells a target misread from the start from one lost on the way."""
    from sim_bridge.scene import PIXEL_CLASSES

    from vlas_policy.train.pointer_labels import token_classes

    seen = _seen(cell, cell.observe(images=True), _proprio_of(policy))
    read = policy.pointer_readout(seen, hold=False)
    if read is None:
        return None
    labels = cell.scene.label_map(cell.world.render_segmented("static")[1])
    shows = token_classes(labels, policy.model.cfg.vision)[int(read[0].argmax())]
    pixels = {n: shows[PIXEL_CLASSES.index(n)] for n in cell.scene.object_names()}
    best = max(pixels, key=pixels.get)
    return best if pixels[best] > 0 else ""


def instruct(policy: VLASPolicy, spec: EpisodeSpec, cond: Condition, stage: int) -> None:
    """Give the policy stage `stage`'s instruction of `spec` as `cond` has it: spoken (the
    episode's Whisper states), through the ASR transcript, or typed; with the speaker's
    knowledge where `cond` has it."""
    knowledge = spec.knowledge if cond.knowledge else ""
    if cond.modality == "speech":
        policy.set_instruction(speech_states=spec.speech_states[stage], knowledge=knowledge)
    elif cond.modality == "asr":
        policy.set_instruction(text=spec.transcripts[stage], knowledge=knowledge)
    else:
        policy.set_instruction(text=spec.instructions[stage], knowledge=knowledge)


def run_episode(
    cell: SimCell, policy: VLASPolicy, spec: EpisodeSpec, cond: Condition,
    stop_patience: int = STOP_PATIENCE, on_chunk=None,
) -> EpisodeResult:  # fmt: skip
    """One episode of `spec` under `cond`: each stage gets its instruction, the step cap is
    shared by the stages (`on_chunk`: see run_stage)."""
    cell.reset(seed=spec.seed, task=spec.task)
    steps, ended_by, chunk_s, stalled, pointed = 0, "step_cap", [], 0, []
    while not cell.monitor.done and steps < spec.max_steps:
        instruct(policy, spec, cond, cell.monitor.stage_index)
        first = pointed_object(cell, policy)
        if first is not None:
            pointed.append(first)
        passed, n, ended_by, secs = run_stage(cell, policy, spec.max_steps - steps, stop_patience,
                                              on_chunk)  # fmt: skip
        steps += n
        chunk_s += secs
        stalled += policy.stalled_chunks
        if not passed:
            break
    if cell.monitor.done:
        ended_by = "success"
    return EpisodeResult(
        spec.family, cond.name, spec.seed, spec.voice.key, spec.instructions, cell.monitor.done,
        cell.monitor.stage_index, steps, ended_by, len(chunk_s),
        round(1000 * float(np.mean(chunk_s)) if chunk_s else 0.0, 1), cell.monitor.failure() or "",
        spec.template_ids, stalled, cell.monitor.taken() or "",
        [stage.obj for stage in spec.task.stages], pointed,
    )  # fmt: skip


def summarize(results: list[EpisodeResult]) -> dict:
    """family -> condition -> {n, success, rate, stage1_rate (two-stage), ended_by counts,
    failure counts, phrasing: the first stage's template id -> {n, success}}."""
    out: dict[str, dict] = {}
    for r in results:
        cell = out.setdefault(r.family, {}).setdefault(
            r.condition,
            {"n": 0, "success": 0, "stage1": 0, "ended_by": {}, "failure": {}, "phrasing": {},
             "pointer": {"stages": 0, "on_object": 0, "wrong_object": 0, "misread": 0}},
        )  # fmt: skip
        cell["n"] += 1
        cell["success"] += int(r.success)
        cell["stage1"] += int(r.stages_done >= 1)
        cell["ended_by"][r.ended_by] = cell["ended_by"].get(r.ended_by, 0) + 1
        if r.failure:
            cell["failure"][r.failure] = cell["failure"].get(r.failure, 0) + 1
        _count_pointed(cell["pointer"], r)
        if r.template_ids:
            said = cell["phrasing"].setdefault(r.template_ids[0], {"n": 0, "success": 0})
            said["n"] += 1
            said["success"] += int(r.success)
    for fam in out.values():
        for cell in fam.values():
            cell["rate"] = cell["success"] / cell["n"]
            cell["stage1_rate"] = cell["stage1"] / cell["n"]
    return out


def averages(summary: dict) -> dict:
    """Mean success over the basic families per condition and over the personal ones."""
    avg = {}
    for group, fams in (("basic", CALVIN_FAMILIES), ("personal", PERSONAL_FAMILIES)):
        conds = {c for f in fams if f in summary for c in summary[f]}
        for c in sorted(conds):
            rates = [summary[f][c]["rate"] for f in fams if f in summary and c in summary[f]]
            avg[f"{group}/{c}"] = float(np.mean(rates))
    return avg


def pair_stats(pairs: list[tuple[bool, bool]], a: str, b: str, margin: float = 0.03) -> dict:
    """Paired outcomes (x with `a`, y with `b`) counted: how many succeed both ways, `a` only,
    `b` only, neither; the difference b - a with its 95 % interval (normal approximation of a
    paired difference) and the exact two-sided sign test on the pairs that differ; and about
    how many pairs an interval of +-`margin` needs at that rate of differing pairs."""
    from math import comb, sqrt

    n = len(pairs)
    a_only = sum(x and not y for x, y in pairs)
    b_only = sum(y and not x for x, y in pairs)
    diff = (b_only - a_only) / n
    spread = (a_only + b_only) / n - diff**2  # the variance of one pair's difference
    half = 1.96 * sqrt(spread / n)
    k, m = min(a_only, b_only), a_only + b_only
    p = min(1.0, 2 * sum(comb(m, i) for i in range(k + 1)) / 2**m) if m else 1.0
    return {"a": a, "b": b, "scenes": n, "both": sum(x and y for x, y in pairs),
            "a_only": a_only, "b_only": b_only, "neither": sum(not (x or y) for x, y in pairs),
            "diff": diff, "ci95": [diff - half, diff + half], "sign_test_p": p,
            "scenes_for_margin": int(np.ceil(1.96**2 * spread / margin**2)) if spread else n,
            "margin": margin}  # fmt: skip


def paired(episodes: list[dict], a: str = "text", b: str = "speech",
           families=CALVIN_FAMILIES, margin: float = 0.03) -> dict | None:  # fmt: skip
    """Conditions `a` and `b` of one run compared scene by scene (the same family and seed),
    as `pair_stats` counts them. None when no scene has both."""
    by = {}
    for e in episodes:
        if e["family"] in families and e["condition"] in (a, b):
            by.setdefault((e["family"], e["seed"]), {})[e["condition"]] = bool(e["success"])
    pairs = [(v[a], v[b]) for v in by.values() if len(v) == 2]
    return pair_stats(pairs, a, b, margin) if pairs else None


def compared(a_episodes: list[dict], b_episodes: list[dict], a: str = "a", b: str = "b",
             margin: float = 0.03) -> dict:  # fmt: skip
    """Two runs (two checkpoints, or one with two settings) compared episode by episode: the
    same family, condition and seed in both. `pair_stats` per (family, condition) under
    "groups" (keyed "family/condition"), and over every shared episode under "all"; the
    episodes one run has and the other lacks are counted in "unmatched"."""

    def index(eps):
        return {(e["family"], e["condition"], e["seed"]): bool(e["success"]) for e in eps}

    ia, ib = index(a_episodes), index(b_episodes)
    shared = sorted(ia.keys() & ib.keys())
    groups: dict[str, list[tuple[bool, bool]]] = {}
    for key in shared:
        groups.setdefault(f"{key[0]}/{key[1]}", []).append((ia[key], ib[key]))
    return {"groups": {g: pair_stats(p, a, b, margin) for g, p in groups.items()},
            "all": pair_stats([(ia[k], ib[k]) for k in shared], a, b, margin) if shared else None,
            "unmatched": len(ia.keys() ^ ib.keys())}  # fmt: skip


def paired_text(c: dict) -> str:
    """One sentence of `paired`'s comparison, in points."""
    lo, hi = (100 * x for x in c["ci95"])
    return (f"Paired scene by scene ({c['scenes']} scenes): {c['both']} succeed both ways, "
            f"{c['a_only']} with {c['a']} only, {c['b_only']} with {c['b']} only, {c['neither']} "
            f"neither; {c['b']} - {c['a']} = {100 * c['diff']:+.1f} points (95 % interval "
            f"{lo:+.1f} to {hi:+.1f}), sign test p = {c['sign_test_p']:.2f}; an interval of "
            f"+-{100 * c['margin']:.0f} points needs about {c['scenes_for_margin']} scenes.")  # fmt: skip


def table(summary: dict) -> str:
    """A plain-text table: one row per condition, one column per family (success %)."""
    lines = []
    for group, fams, conds in (
        ("basic", CALVIN_FAMILIES, BASIC_CONDITIONS),
        ("personal", PERSONAL_FAMILIES, PERSONAL_CONDITIONS),
    ):
        fams = [f for f in fams if f in summary]
        if not fams:
            continue
        head = f"{group:<12}" + "".join(f"{f[:12]:>13}" for f in fams) + f"{'average':>10}"
        lines.append(head)
        for c in conds:
            cells = [summary[f].get(c.name) for f in fams]
            if not any(cells):
                continue
            row = f"{c.name:<12}"
            for cell in cells:
                row += (
                    f"{'-':>13}"
                    if cell is None
                    else (f"{100 * cell['rate']:>7.1f}% n={cell['n']:<3}")
                )
            rates = [cell["rate"] for cell in cells if cell]
            lines.append(row + f"{100 * np.mean(rates):>9.1f}%")
        lines.append("")
    return "\n".join(lines)


def _count_pointed(counts: dict, r: EpisodeResult) -> None:
    """Add episode `r`'s first-frame pointer readings (EpisodeResult.pointed) to `counts`:
    stages begun with a reading, those on the stage's object, wrong_object failures, and of
    those the ones whose failed stage began with the pointer on another object or none."""
    if not r.pointed:
        return
    counts["stages"] += len(r.pointed)
    counts["on_object"] += sum(p == o for p, o in zip(r.pointed, r.objects, strict=False))
    if r.failure == "wrong_object":
        counts["wrong_object"] += 1
        stage = min(r.stages_done, len(r.pointed) - 1)
        counts["misread"] += int(r.pointed[stage] != r.objects[stage])


def pointer_table(summary: dict) -> str:
    """A plain-text table of where the target pointer looked on each stage's first frame:
    per family and condition, the stages begun, those it showed the stage's object in, and
    of the wrong_object failures how many began on another object (misread from the start;
    the rest were lost on the way)."""
    lines = [f"{'pointed in':<24}{'stages':>8}{'on object':>11}{'wrong_object':>14}"
             f"{'misread':>9}"]  # fmt: skip
    for fam, conds in summary.items():
        for cond, cell in conds.items():
            c = cell.get("pointer")
            if c and c["stages"]:
                lines.append(f"{fam + '/' + cond:<24}{c['stages']:>8}{c['on_object']:>11}"
                             f"{c['wrong_object']:>14}{c['misread']:>9}")  # fmt: skip
    return "\n".join(lines)


def failure_table(summary: dict) -> str:
    """A plain-text table of why episodes failed: one row per family and condition, one
    column per sim_bridge.tasks.FAILURES (counts of episodes)."""
    head = f"{'failed in':<24}" + "".join(f"{f:>14}" for f in FAILURES)
    lines = [head]
    for fam, conds in summary.items():
        for cond, cell in conds.items():
            counts = cell.get("failure", {})
            if counts:
                lines.append(f"{fam + '/' + cond:<24}"
                             + "".join(f"{counts.get(f, 0):>14}" for f in FAILURES))  # fmt: skip
    return "\n".join(lines)


def phrasing_table(summary: dict) -> str:
    """A plain-text table of success per phrasing: one row per family, condition and the
    template its (first) instruction was said in, successes of episodes."""
    lines = [f"{'phrased in':<24}{'success':>12}  template"]
    for fam, conds in summary.items():
        for cond, cell in conds.items():
            said = cell.get("phrasing", {})
            for tid in sorted(said, key=paraphrases.split_id):
                c = said[tid]
                lines.append(f"{fam + '/' + cond:<24}{c['success']:>5} of {c['n']:<4}  "
                             f"{paraphrases.template(tid)}")  # fmt: skip
    return "\n".join(lines)


def plot(summary: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fams = [f for f in (*CALVIN_FAMILIES, *PERSONAL_FAMILIES) if f in summary]
    conds = [c.name for c in (*BASIC_CONDITIONS, *PERSONAL_CONDITIONS)]
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(fams)), 4))
    n_slots = len(PERSONAL_CONDITIONS)
    width = 0.8 / n_slots
    for k, c in enumerate(conds):
        xs = [i for i, f in enumerate(fams) if c in summary[f]]
        if not xs:
            continue
        slot = k if k < len(BASIC_CONDITIONS) else k - len(BASIC_CONDITIONS)  # shared slots
        ax.bar([x + (slot - (n_slots - 1) / 2) * width for x in xs],
               [100 * summary[fams[x]][c]["rate"] for x in xs], width, label=c)  # fmt: skip
    ax.set_xticks(range(len(fams)), fams, rotation=30, ha="right")
    ax.set_ylabel("success %")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=3)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def result_dicts(results: list[EpisodeResult]) -> list[dict]:
    return [asdict(r) for r in results]
