"""What training reads, and how it becomes model batches.

The interface (vlas_policy.data.loader provides exactly these; tests build them directly):

- demo episodes: objects with `instruction` (str), `knowledge` (str, '' when none),
  `static_rgb` / `gripper_rgb` (T, H, W, 3) uint8, `actions` (T, 7) float32 in [-1, 1],
  `n_steps`, `proprio(t)` -> (J + 6,) float32 (joints in /joint_states order of
  `meta["robot"]`, then the TCP pose), `action_chunk(t, r)` -> (r, 7), `speech_wav` (bytes,
  the instruction spoken; b'' when none) and `meta` with "robot".
- ASR samples: `text`, `speech_wav`.   SQA samples: `question`, `answer`, `knowledge`,
  `static_rgb`, `gripper_rgb`, `speech_wav`.

Frozen Whisper states are computed once per clip (keyed by clip_id, the first 16 hex of the
sha256 of the WAV bytes) into an HDF5 `SpeechStore`, so training never runs the encoder
twice for a clip. Demo steps are flattened into an in-memory `StepTable`; the step t sample
is (views at t, proprio at t) -> (actions t..t+r-1, done = the episode ends in this chunk),
with the auxiliary goal: the offset from the TCP at t to the TCP where the gripper command
next changes (`goal_offsets`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from tqdm import tqdm
from vlas_speech.frontend import clip_id

from vlas_policy.model.modeling import Batch
from vlas_policy.model.processor import VLASProcessor


class SpeechStore:
    """clip_id -> (T, D) float16 Whisper states in one HDF5 file, filled once per clip.

    HDF5 keeps no journal: a process killed while the file is open for writing can leave
    all of it unreadable. So `fill` flushes every `FLUSH_EVERY` clips (a kill then costs
    at most those), and a file that cannot be read is moved aside to `<name>.unreadable`
    and started anew, since every state in it is encoded again from its clip."""

    FLUSH_EVERY = 64

    def __init__(self, path: str | Path, encoder_tag: str):
        self.path = Path(path)
        self.tag = encoder_tag
        self._mem: dict[str, np.ndarray] = {}
        if not self.path.exists():
            return
        try:
            f = h5py.File(self.path, "r")
        except OSError as e:
            aside = self.path.with_name(self.path.name + ".unreadable")
            self.path.replace(aside)
            print(f"speech store {self.path} unreadable ({e}); moved to {aside}, "
                  "its clips are encoded again", file=sys.stderr)  # fmt: skip
            return
        with f:
            if f.attrs.get("encoder", "") != encoder_tag:
                raise ValueError(
                    f"{self.path}: states of encoder {f.attrs.get('encoder')!r}, "
                    f"this model uses {encoder_tag!r}; pass another --speech-store"
                )
            for k in f:
                self._mem[k] = f[k][()]

    def __contains__(self, cid: str) -> bool:
        return cid in self._mem

    def __len__(self) -> int:
        return len(self._mem)

    def get(self, cid: str) -> np.ndarray:
        return self._mem[cid].astype(np.float32)

    def fill(self, wavs: Iterable[bytes], encoder, progress: bool = True) -> int:
        """Encode every clip not stored yet (decode -> log-mel -> Whisper); returns how many."""
        from vlas_speech.frontend import decode_audio

        todo = {}
        for wav in wavs:
            if wav:
                cid = clip_id(wav)
                if cid not in self._mem:
                    todo[cid] = wav
        if not todo:
            return 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(self.path, "a") as f:
            f.attrs["encoder"] = self.tag
            bar = tqdm(todo.items(), desc="speech states", disable=not progress)
            for i, (cid, wav) in enumerate(bar, 1):
                samples, _ = decode_audio(wav)
                states = encoder.encode(samples).astype(np.float16)
                f.create_dataset(cid, data=states)
                self._mem[cid] = states
                if i % self.FLUSH_EVERY == 0:
                    f.flush()
        return len(todo)


def speak_into(store, encoder, said: list[tuple[str, str]]) -> list[str]:
    """Speak every (text, voice key) of `said` and encode it into `store`; their clip ids."""
    from vlas_speech.frontend import decode_audio, encode_wav
    from vlas_speech.voices import Voice, synthesize

    wavs = [encode_wav(decode_audio(synthesize(t, Voice.from_key(v)))[0]) for t, v in said]
    store.fill(wavs, encoder)
    return [clip_id(w) for w in wavs]


def encoder_tag(speech_cfg) -> str:
    return f"{speech_cfg.backend}:{speech_cfg.path or 'whisper-base'}:trim={speech_cfg.trim_to_utterance}"


def gripper_events(gripper_cmd: np.ndarray) -> np.ndarray:
    """The steps whose gripper command differs in sign from the one before (grasp, release)."""
    sign = np.sign(np.asarray(gripper_cmd, dtype=np.float64))
    return np.flatnonzero(sign[1:] != sign[:-1]) + 1


def goal_offsets(tcp_xyz: np.ndarray, gripper_cmd: np.ndarray) -> np.ndarray:
    """(T, 3) m per step: TCP position at the next gripper event (`gripper_events`: the grasp
    or release point), or at the last step, minus the TCP now."""
    tcp = np.asarray(tcp_xyz, dtype=np.float64)
    events = gripper_events(gripper_cmd)
    n = len(tcp)
    nxt = np.searchsorted(events, np.arange(n), side="right")  # first event strictly after t
    target = np.append(events, n - 1)[nxt]
    return (tcp[target] - tcp).astype(np.float32)


def grasp_places(tcp_xyz: np.ndarray, gripper_cmd: np.ndarray) -> np.ndarray:
    """(T, 3) m per step: the TCP where the gripper first closes or opens (where the first
    stage's object is grasped), for the steps before it; NaN after it, and everywhere in an
    episode without a gripper event (a push: its TCP never stops at the object)."""
    out = np.full((len(tcp_xyz), 3), np.nan, np.float32)
    events = gripper_events(gripper_cmd)
    if len(events):
        out[: events[0]] = np.asarray(tcp_xyz)[events[0]]
    return out


def held_span(gripper_cmd: np.ndarray) -> tuple[int, int] | None:
    """(first, end) steps from the grasp (the first gripper event) to the release (the next,
    or the episode's end: a lift keeps the object), or None without a grasp (a push). The
    held steps' place is the TCP at `end` (the last step when it is the episode's end)."""
    events = gripper_events(gripper_cmd)
    if not len(events):
        return None
    return int(events[0]), int(events[1]) if len(events) > 1 else len(gripper_cmd)


def pointer_places(tcp_xyz: np.ndarray, gripper_cmd: np.ndarray, held: bool) -> np.ndarray:
    """`grasp_places`, and with `held` (the held pointer) on the held steps (`held_span`)
    the TCP where the object is let go."""
    out = grasp_places(tcp_xyz, gripper_cmd)
    span = held_span(gripper_cmd) if held else None
    if span is not None:
        first, end = span
        out[first:end] = np.asarray(tcp_xyz)[min(end, len(out) - 1)]
    return out


@dataclass
class StepTable:
    """Every demo step flattened: arrays indexed by global step, texts per episode."""

    image: np.ndarray  # (N, S, S, 3) uint8: both views stacked at the model's resolution
    proprio: np.ndarray  # (N, P) float32
    chunks: np.ndarray  # (N, r, 7) float32
    done: np.ndarray  # (N,) bool
    goal: np.ndarray  # (N, 3) float32 m: goal_offsets per episode
    episode: np.ndarray  # (N,) int: index into the per-episode lists
    instruction: list[str]
    knowledge: list[str]
    clip: list[str | None]  # clip_id of the spoken instruction
    wavs: dict[str, bytes]  # clip_id -> the WAV (to fill the SpeechStore)
    pointer: np.ndarray | None = None  # (N, T) float32 target pointer labels; zero rows: none
    place: np.ndarray | None = None  # (N, 3) float32 m: pointer_places per episode; NaN: none

    def __len__(self) -> int:
        return len(self.done)

    @classmethod
    def from_episodes(
        cls, episodes: Iterable, r: int, proc: VLASProcessor, robot: str | None = None,
        pointer: Callable | None = None,
    ) -> StepTable:  # fmt: skip
        """Episodes of `robot` only (the proprio layout is per robot); None keeps all.
        `pointer(ep)` gives an episode's (n_steps, T) target pointer labels (pointer_labels.py).

        `episodes` may be a lazy iterable: each episode's views are stacked at the model's
        resolution (`proc.image`) as it is read, so the raw frames are never all in memory."""
        if not proc.cfg.proprio_tcp:
            raise ValueError("the goal offsets need the TCP pose in proprio (proprio_tcp)")
        j = len(proc.cfg.proprio_joints)
        cols: dict[str, list] = {k: [] for k in ("i", "p", "c", "d", "g", "e", "t", "x")}
        instr, know, clips, wavs = [], [], [], {}
        for ep in episodes:
            if robot is not None and ep.meta.get("robot", robot) != robot:
                continue
            e, n = len(instr), ep.n_steps
            instr.append(ep.instruction)
            know.append(ep.knowledge or "")
            clips.append(clip_id(ep.speech_wav) if ep.speech_wav else None)
            if ep.speech_wav:
                wavs[clips[-1]] = bytes(ep.speech_wav)
            cols["i"].append(
                np.stack([proc.image(ep.static_rgb[t], ep.gripper_rgb[t]) for t in range(n)])
            )
            cols["p"].append(np.stack([ep.proprio(t) for t in range(n)]))
            cols["g"].append(goal_offsets(cols["p"][-1][:, j : j + 3], ep.actions[:, 6]))
            cols["x"].append(pointer_places(cols["p"][-1][:, j : j + 3], ep.actions[:, 6],
                                            proc.cfg.held_pointer))  # fmt: skip
            cols["c"].append(np.stack([ep.action_chunk(t, r) for t in range(n)]))
            cols["d"].append(np.arange(n) + r >= n)
            cols["e"].append(np.full(n, e))
            if pointer is not None:
                cols["t"].append(pointer(ep))
        if not instr:
            raise ValueError(f"no demo episodes (robot={robot!r})")
        cat = {k: np.concatenate(v) for k, v in cols.items() if v}
        return cls(
            cat["i"], cat["p"].astype(np.float32), cat["c"].astype(np.float32),
            cat["d"].astype(bool), cat["g"].astype(np.float32), cat["e"], instr, know, clips, wavs,
            cat.get("t"), cat["x"],
        )  # fmt: skip


def concat_tables(a: StepTable, b: StepTable) -> StepTable:
    """The steps of `a` then `b` (b's episode indices moved past a's; pointer labels where
    only one has them are zeros for the other, places NaN)."""
    off = len(a.instruction)
    pointer = None
    if a.pointer is not None or b.pointer is not None:
        width = (a.pointer if a.pointer is not None else b.pointer).shape[1]
        pointer = np.concatenate([
            t.pointer if t.pointer is not None else np.zeros((len(t), width), np.float32)
            for t in (a, b)
        ])  # fmt: skip
    place = np.concatenate([
        t.place if t.place is not None else np.full((len(t), 3), np.nan, np.float32)
        for t in (a, b)
    ])  # fmt: skip
    return StepTable(
        np.concatenate([a.image, b.image]), np.concatenate([a.proprio, b.proprio]),
        np.concatenate([a.chunks, b.chunks]), np.concatenate([a.done, b.done]),
        np.concatenate([a.goal, b.goal]), np.concatenate([a.episode, b.episode + off]),
        a.instruction + b.instruction, a.knowledge + b.knowledge, a.clip + b.clip,
        {**a.wavs, **b.wavs}, pointer, place,
    )  # fmt: skip


def robot_batch(
    table: StepTable,
    idx: Sequence[int],
    proc: VLASProcessor,
    store: SpeechStore | None,
    speech_fraction: float,
    rng: np.random.Generator,
) -> Batch:
    """Steps `idx` as one batch; each uses its spoken instruction with prob speech_fraction."""
    prompts, targets, pixels, proprio = [], [], [], []
    for i, j in enumerate(idx):
        e = int(table.episode[j])
        cid = table.clip[e]
        speak = (
            store is not None
            and cid is not None
            and cid in store
            and rng.random() < speech_fraction
        )
        states = store.get(cid) if speak else None
        text = None if speak else table.instruction[e]
        prompts.append(proc.prefix(text, states, table.knowledge[e]) + proc.suffix(i, i))
        targets.append(proc.action_targets(table.chunks[j], bool(table.done[j])))
        pixels.append(proc.pixels_from_image(table.image[j]))
        proprio.append(proc.proprio(table.proprio[j]))
    idx = np.asarray(idx)
    goal = torch.from_numpy(table.goal[idx])
    pointer = torch.from_numpy(table.pointer[idx]) if table.pointer is not None else None
    place = torch.from_numpy(table.place[idx]) if table.place is not None else None
    return Batch(prompts, targets, torch.stack(pixels), torch.stack(proprio), goal, pointer, place)


def speech_text_batch(samples: Sequence, proc: VLASProcessor, store: SpeechStore) -> Batch:
    """ASR samples (have `text`) and SQA samples (have `answer`, images) in one batch."""
    prompts, targets, pixels = [], [], []
    for s in samples:
        states = store.get(clip_id(s.speech_wav))
        if hasattr(s, "answer"):
            prompts.append(proc.sqa_prompt(states, s.knowledge, image_index=len(pixels)))
            pixels.append(proc.pixels(s.static_rgb, s.gripper_rgb))
            targets.append(proc.text_targets(s.answer))
        else:
            prompts.append(proc.asr_prompt(states))
            targets.append(proc.text_targets(s.text))
    return Batch(prompts, targets, torch.stack(pixels) if pixels else None, None)
