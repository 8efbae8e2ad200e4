"""The ROS-free policy core (LeRobot-style): reset(), an action chunk queue, predict_chunk().

    policy = VLASPolicy.from_checkpoint("path/to/checkpoint")
    policy.set_instruction(speech_samples=samples, knowledge="Alice's cup is the blue one.")
    chunk = policy.predict_chunk(obs)       # Chunk(tokens (r, 7) int64, stop)
    tokens = policy.select_action(obs)      # one (7,) row, refilling the queue when empty

Per instruction, the Whisper states are computed once and the prompt prefix (speech or text
instruction + knowledge) is run once through the LLM; each chunk then reuses that KV cache
and runs only the observation suffix and the 7*r generated tokens. Both caches can be
switched off to measure what they save (bench/bench_policy_latency.py).

The learned stop: after the r*7 action tokens the model emits a status token, <stop> on the
chunk where its demonstrations ended; `Chunk.stop` reports it (read only when r equals the
trained chunk size, since other positions were never trained).

Decoding is greedy, but for the checks on the proprio that the config switches on: the
jaws opened after a missed grasp (grasp_check.py) or a full turn (turn_check.py), kept shut
on an object held high (release_check.py), and a chunk begun with the arm standing still
drawn from the softmax (stall_check.py); and, in the model, jaws that carried an object
opened once it is lowered onto the release point read (VLASConfig.touchdown_release).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vlas_policy.grasp_check import GraspCheck
from vlas_policy.model.checkpoint import load_checkpoint
from vlas_policy.model.config import PROPRIO_CHECKS
from vlas_policy.model.fine_place import PlaceHold
from vlas_policy.model.modeling import DRAFT_TOKENS, VLASModel
from vlas_policy.model.processor import VLASProcessor
from vlas_policy.model.speech_encoder import SpeechEncoder
from vlas_policy.release_check import ReleaseCheck
from vlas_policy.stall_check import StallCheck
from vlas_policy.turn_check import TurnCheck

# Chunks in a row that must end in <stop> before a task counts as ended by the model: a lone
# <stop> was often premature (src/vlas_policy/EXPERIMENTS.md, *Servo gate and stop patience*).
STOP_PATIENCE = 3


@dataclass
class Observation:
    static_rgb: np.ndarray  # (H, W, 3) uint8
    gripper_rgb: np.ndarray  # (H, W, 3) uint8
    proprio: np.ndarray  # joint positions in config.proprio_joints order


@dataclass
class Chunk:
    tokens: np.ndarray  # (r, 7) action token ids
    stop: bool  # the model's own end-of-task signal


class VLASPolicy:
    def __init__(
        self,
        model: VLASModel,
        processor: VLASProcessor,
        speech_encoder: SpeechEncoder | None = None,
        r: int | None = None,
        prefix_cache: bool = True,
        speech_cache: bool = True,
        draft_tokens: int = DRAFT_TOKENS,
        seed: int = 0,
    ):
        self.model, self.proc = model.eval(), processor
        self.seed = seed  # of the draws of stalled chunks (VLASConfig.stall_temperature)
        self.speech_encoder = speech_encoder
        self.r = int(r or model.cfg.chunk_size)
        if not 1 <= self.r <= 64:
            raise ValueError(f"r={self.r}: must be in 1..64")
        self.prefix_cache, self.speech_cache = prefix_cache, speech_cache
        self.draft_tokens = draft_tokens  # guesses per decoding forward (0: one token each)
        self.queue: deque[np.ndarray] = deque(maxlen=self.r)
        self.reset()

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str = "cpu", r: int | None = None, **kw
    ) -> VLASPolicy:
        model, proc = load_checkpoint(path, device)
        encoder = SpeechEncoder(model.cfg.speech, device=device)
        return cls(model, proc, encoder, r=r, **kw)

    @property
    def vocab_size(self) -> int:
        return self.model.cfg.vocab_size

    def reset(self) -> None:
        """Forget the instruction, its caches and any queued actions."""
        self.queue.clear()
        self._text: str | None = None
        self._samples: np.ndarray | None = None
        self._states: np.ndarray | None = None
        self._knowledge = ""
        self._prefix = None
        self._cache = None
        self._prefix_len = 0
        self._prefix_state = None
        self._destination = None
        self._hold = PlaceHold()  # the fine place's reading, per instruction
        self._last_step = None  # the last chunk's last row: the decoder's first guess
        self._jaw_checks, self._release, self._stall = self._new_checks()
        self._draws = torch.Generator().manual_seed(self.seed)  # the same draws per instruction
        self.stalled_chunks = 0  # chunks drawn since the instruction, the arm standing still
        self.stopped = False

    def _new_checks(
        self,
    ) -> tuple[list[GraspCheck | TurnCheck], ReleaseCheck | None, StallCheck | None]:
        """A new instruction's checks on the proprio (config.PROPRIO_CHECKS), those on: the
        ones that open the jaws (grasp_retry: the grasp check, turn_release: the turn check),
        the one that keeps them shut (release_below: the release check) and the stall check
        (stall_temperature)."""
        cfg = self.model.cfg
        on = [name for name in PROPRIO_CHECKS if getattr(cfg, name)]
        if not on:
            return [], None, None
        from vlas_description.robots import load_robot

        robot = load_robot(cfg.robot)
        if robot.gripper_joint not in cfg.proprio_joints:
            raise ValueError(f"{on[0]} needs {robot.gripper_joint!r} in proprio_joints")
        grip_at = cfg.proprio_joints.index(robot.gripper_joint)
        tcp_at = len(cfg.proprio_joints)  # the FK TCP after the joints: x, y, z, r, p, yaw
        z_at, yaw_at = tcp_at + 2, tcp_at + 5
        checks: list[GraspCheck | TurnCheck] = []
        if cfg.grasp_retry:
            checks.append(GraspCheck(robot.jaws_open_above, robot.jaws_empty_below, grip_at, z_at))
        if cfg.turn_release:
            checks.append(TurnCheck(robot.jaws_open_above, cfg.turn_release, grip_at, z_at, yaw_at))
        release = None
        if cfg.release_below:
            release = ReleaseCheck(robot.jaws_open_above, robot.jaws_empty_below,
                                   cfg.release_below, grip_at, z_at)  # fmt: skip
        stall = StallCheck(grip_at, tcp_at, yaw_at) if cfg.stall_temperature else None
        return checks, release, stall

    @property
    def has_instruction(self) -> bool:
        return self._text is not None or self._samples is not None or self._states is not None

    def set_instruction(
        self,
        text: str | None = None,
        speech_samples: np.ndarray | None = None,
        speech_states: np.ndarray | None = None,
        knowledge: str = "",
    ) -> None:
        """A new instruction: drops the queue; speech wins over text when both are given."""
        self.reset()
        if speech_samples is None and speech_states is None and not text:
            raise ValueError("an instruction needs text, speech_samples or speech_states")
        if speech_samples is not None and speech_states is None and self.speech_encoder is None:
            raise ValueError("speech_samples given but the policy has no speech encoder")
        self._text, self._samples, self._states = text, speech_samples, speech_states
        self.set_knowledge(knowledge)

    def set_knowledge(self, knowledge: str) -> None:
        """Knowledge that arrived after the instruction: rebuild the prefix, keep the speech."""
        self._knowledge = knowledge or ""
        self._prefix = self._cache = None
        self._hold = PlaceHold()  # the pointer may pick another object now
        self.queue.clear()

    def _speech_states(self) -> np.ndarray | None:
        if self._states is not None:
            return self._states
        if self._samples is None:
            return None
        states = self.speech_encoder.encode(self._samples)
        if self.speech_cache:
            self._states = states
        return states

    def _prefix_parts(self):
        if self._prefix is None or not self.speech_cache:
            states = self._speech_states()
            text = None if states is not None else self._text
            self._prefix = self.proc.prefix(text, states, self._knowledge)
            self._cache = None
        return self._prefix

    def predict_chunk(self, obs: Observation) -> Chunk:
        """r steps of 7 action tokens for this observation, and the learned stop."""
        if not self.has_instruction:
            raise RuntimeError("predict_chunk before set_instruction")
        prefix = self._prefix_parts()
        if self.prefix_cache:
            self._prefilled(prefix)
        pixels = self.proc.pixels(obs.static_rgb, obs.gripper_rgb)
        proprio = self.proc.proprio(obs.proprio)
        stalled = self._stall is not None and self._stall(obs.proprio)
        self.stalled_chunks += stalled
        tokens, stop = self.model.decode_chunk(
            self.proc.suffix(),
            pixels,
            proprio,
            self.r,
            self.proc.status_ids,
            cache=self._cache if self.prefix_cache else None,
            prefix_len=self._prefix_len,
            prefix=prefix,
            prefix_state=self._prefix_state if self.prefix_cache else None,
            place_hold=self._hold,
            draft=self._last_step,
            draft_tokens=self.draft_tokens,
            destination=self._destination if self.prefix_cache else None,
            open_jaws=any([check(obs.proprio) for check in self._jaw_checks]),
            shut_jaws=self._release is not None and self._release(obs.proprio),
            sample=(self.model.cfg.stall_temperature, self._draws) if stalled else None,
        )
        self._last_step = tokens[-1]
        stop = stop and self.r == self.model.cfg.chunk_size
        self.stopped = self.stopped or stop
        return Chunk(tokens, stop)

    @torch.no_grad()
    def pointer_readout(self, obs: Observation, hold: bool = True
                        ) -> tuple[np.ndarray, np.ndarray | None] | None:  # fmt: skip
        """The target pointer's (n_tokens,) attention over the vision tokens of `obs` under the
        current instruction and, with a place head, the (3,) place it reads (m, base_link);
        None without a pointer (model/pointer.py). `hold` False reads them without the
        instruction's held readings (fine_place.PlaceHold), which it leaves as they are."""
        if self.model.pointer is None:
            return None
        state, dest = self._prefix_readings()
        pixels = self.proc.pixels(obs.static_rgb, obs.gripper_rgb)[None]
        tokens, _, objects = self.model._modal_tokens(pixels, None)
        proprio = self.proc.proprio(obs.proprio)[None]
        _, log_attn, reading = self.model.point(state[None], tokens, proprio, pixels,
                                                self._hold if hold else None, dest, objects)  # fmt: skip
        attn = log_attn.exp()[0].float().numpy()
        return attn, None if reading is None else reading.place[0].float().numpy()

    def destination_readout(self) -> str | None:
        """The region (or the tray, with the drop spot) the destination reading sends a held
        object to under the current instruction and knowledge
        (VLASConfig.destination_regions); None where it reads none (the held pointer's place
        stands). ValueError without a destination reading."""
        destination = self.model.destination
        if destination is None:
            raise ValueError("the checkpoint has no destination reading (destination_regions)")
        dest = self._prefix_readings()[1]
        return self.model.cfg.destination_regions[int(dest.index[0])] if dest.region[0] else None

    def _prefix_readings(self):
        """The prefix state and the destination reading of the current instruction."""
        return self._prefilled(self._prefix_parts())[2:]

    def _prefilled(self, prefix):
        """The prefill of the instruction's `prefix` (VLASModel.prefill: its KV cache, length,
        last state and DestinationReading): with the prefix cache made once per instruction,
        by whichever of predict_chunk and the readouts asks first, and kept; else anew."""
        if not self.prefix_cache:
            return self.model.prefill(prefix)
        if self._cache is None:
            self._cache, self._prefix_len, self._prefix_state, self._destination = (
                self.model.prefill(prefix)
            )
        return self._cache, self._prefix_len, self._prefix_state, self._destination

    def select_action(self, obs: Observation) -> np.ndarray:
        """One (7,) token row; a new chunk is predicted only when the queue is empty."""
        if not self.queue:
            self.queue.extend(self.predict_chunk(obs).tokens)
        return self.queue.popleft()


class ProprioBuilder:
    """/joint_states (names, positions) -> the checkpoint's proprio vector: the named joints,
    then (if the config says so) the FK TCP pose, as Episode.proprio(t) stores it."""

    def __init__(self, robot: str, joints: list[str], tcp: bool):
        from vlas_description.robots import load_robot

        self.joints, self.tcp = list(joints), tcp
        self.robot = load_robot(robot)
        self.kin = None
        if tcp:
            from vlas_description.kinematics import Kinematics

            self.kin = Kinematics(self.robot)

    def __call__(self, names: list[str], positions: list[float]) -> np.ndarray:
        """KeyError naming the first missing joint."""
        by_name = dict(zip(names, positions, strict=False))
        missing = [j for j in self.joints if j not in by_name]
        if missing:
            raise KeyError(f"joint state lacks {missing[0]!r}")
        q = np.array([by_name[j] for j in self.joints], dtype=np.float64)
        if self.kin is None:
            return q.astype(np.float32)
        arm = np.array([by_name[j] for j in self.robot.arm_joints], dtype=np.float64)
        return np.concatenate([q, self.kin.fk(arm).as_vector()]).astype(np.float32)


class ContextGate:
    """Matches a spoken instruction with its Voice RAG context by clip_id, or times out.

    Contexts may arrive before or after the clip; the last `keep` are remembered."""

    def __init__(self, timeout_s: float, keep: int = 16):
        self.timeout_s = timeout_s
        self.keep = keep
        self.contexts: dict[str, str] = {}
        self.pending: str | None = None
        self.deadline = 0.0

    def offer(self, clip: str, knowledge: str) -> bool:
        """Store a context; True when it is the one the pending instruction waits for."""
        self.contexts[clip] = knowledge
        while len(self.contexts) > self.keep:
            self.contexts.pop(next(iter(self.contexts)))
        return clip == self.pending

    def wait(self, clip: str, now: float) -> str | None:
        """Start waiting for `clip`'s context; returns its knowledge if already here."""
        if clip in self.contexts:
            self.pending = None
            return self.contexts[clip]
        self.pending, self.deadline = clip, now + self.timeout_s
        return None

    def expired(self, now: float) -> bool:
        return self.pending is not None and now >= self.deadline

    def clear(self) -> None:
        self.pending = None
