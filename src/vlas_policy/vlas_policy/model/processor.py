"""Everything between raw inputs and the network: prompt text, images, proprio normalization.

The prompt markers are plain text, so a pretrained tokenizer handles them too:

    prefix  = "<s> instruction:" {speech | text} "knowledge:" {knowledge}      (per instruction)
    suffix  = "observation:" {vision} [{pointer}] {proprio} "action:"         (per chunk)
    targets = 7*r action ids, then <go> | <stop>              (robot steps)
    ASR     = "<s> transcribe:" {speech} "text:"      -> transcript </s>
    SQA     = prefix ["observation:" {vision}] "answer:" -> answer </s>

Normalization statistics (proprio mean/std; action statistics for reference, since actions are
already the CALVIN-scaled [-1, 1] deltas that the token scheme and the detokenizer read) are
computed from the training data and saved with the checkpoint as normalization.json.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from vlas_policy.action_tokens import encode as encode_actions
from vlas_policy.model.config import VLASConfig
from vlas_policy.model.modeling import Part
from vlas_policy.model.tokenizer import TextTokenizer
from vlas_policy.model.vision import normalize_image, stack_views, stacked_image

MARKERS = (
    "instruction:",
    "knowledge:",
    "observation:",
    "action:",
    "transcribe:",
    "text:",
    "answer:",
)


@dataclass
class NormStats:
    """Per-dimension statistics saved beside the checkpoint."""

    proprio_mean: list[float]
    proprio_std: list[float]
    action_mean: list[float]
    action_std: list[float]
    action_q01: list[float]
    action_q99: list[float]
    n_steps: int

    @classmethod
    def from_data(cls, proprio: np.ndarray, actions: np.ndarray) -> NormStats:
        proprio = np.asarray(proprio, dtype=np.float64).reshape(-1, proprio.shape[-1])
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, 7)
        return cls(
            proprio_mean=proprio.mean(0).tolist(),
            proprio_std=np.maximum(proprio.std(0), 1e-3).tolist(),
            action_mean=actions.mean(0).tolist(),
            action_std=actions.std(0).tolist(),
            action_q01=np.quantile(actions, 0.01, axis=0).tolist(),
            action_q99=np.quantile(actions, 0.99, axis=0).tolist(),
            n_steps=int(proprio.shape[0]),
        )

    @classmethod
    def identity(cls, proprio_dim: int) -> NormStats:
        zeros, ones = [0.0] * 7, [1.0] * 7
        return cls([0.0] * proprio_dim, [1.0] * proprio_dim, zeros, ones, [-1.0] * 7, ones, 0)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> NormStats:
        return cls(**json.loads(Path(path).read_text()))


class VLASProcessor:
    """Builds prompt parts and targets from raw observations, text and speech states."""

    def __init__(self, cfg: VLASConfig, tokenizer: TextTokenizer, stats: NormStats):
        if len(stats.proprio_mean) != cfg.proprio_dim:
            raise ValueError(
                f"normalization proprio_mean has {len(stats.proprio_mean)} dims, "
                f"config proprio_joints has {cfg.proprio_dim}"
            )
        self.cfg, self.tok, self.stats = cfg, tokenizer, stats
        self.status_ids = tuple(tokenizer.token_id(t) for t in cfg.status_tokens)
        self._m = {m: tokenizer.encode(m) for m in MARKERS}
        self._p_mean = torch.tensor(stats.proprio_mean, dtype=torch.float32)
        self._p_std = torch.tensor(stats.proprio_std, dtype=torch.float32)
        names = [*cfg.proprio_joints, *(["tcp"] * 6 if cfg.proprio_tcp else [])]
        keep = set(names if cfg.proprio_keep is None else cfg.proprio_keep)
        self._p_keep = torch.tensor([n in keep for n in names], dtype=torch.float32)

    def _text(self, *pieces: list[int]) -> Part:
        return Part("text", [i for p in pieces for i in p])

    # ---- prompts ---------------------------------------------------------------------
    def prefix(
        self, instruction_text: str | None = None, speech_states=None, knowledge: str = ""
    ) -> list[Part]:
        """The per-instruction part: speech states if given, else the instruction text."""
        if speech_states is None and not instruction_text:
            raise ValueError("an instruction needs speech_states or instruction_text")
        parts = [self._text([self.tok.bos_id], self._m["instruction:"])]
        if speech_states is not None:
            parts.append(Part("speech", speech_states))
        else:
            parts.append(self._text(self.tok.encode(instruction_text)[: self.cfg.max_text_tokens]))
        know = self.tok.encode(knowledge)[: self.cfg.max_knowledge_tokens] if knowledge else []
        parts.append(self._text(self._m["knowledge:"], know))
        return parts

    def suffix(self, image_index: int = 0, proprio_index: int = 0) -> list[Part]:
        """With the target pointer, its token follows the vision tokens; pointer tokens are
        one per prompt, so robot prompts put prompt i's image at index i."""
        pointer = [Part("pointer", image_index)] if self.cfg.pointer_weight > 0 else []
        return [
            self._text(self._m["observation:"]),
            Part("image", image_index),
            *pointer,
            Part("proprio", proprio_index),
            self._text(self._m["action:"]),
        ]

    def asr_prompt(self, speech_states) -> list[Part]:
        return [
            self._text([self.tok.bos_id], self._m["transcribe:"]),
            Part("speech", speech_states),
            self._text(self._m["text:"]),
        ]

    def sqa_prompt(
        self, speech_states, knowledge: str = "", image_index: int | None = None
    ) -> list[Part]:
        """A spoken question (with the asker's knowledge and optionally the scene) -> answer."""
        parts = self.prefix(speech_states=speech_states, knowledge=knowledge)
        if image_index is not None:
            parts += [self._text(self._m["observation:"]), Part("image", image_index)]
        return [*parts, self._text(self._m["answer:"])]

    # ---- targets ---------------------------------------------------------------------
    def action_targets(self, action_chunk: np.ndarray, done: bool) -> list[int]:
        chunk = np.asarray(action_chunk, dtype=np.float32)
        if chunk.shape != (self.cfg.chunk_size, 7):
            raise ValueError(
                f"action_chunk: expected ({self.cfg.chunk_size}, 7), got {chunk.shape}"
            )
        ids = encode_actions(chunk, self.cfg.vocab_size).reshape(-1).tolist()
        return ids + [self.status_ids[1] if done else self.status_ids[0]]

    def text_targets(self, text: str, limit: int = 64) -> list[int]:
        return self.tok.encode(text)[:limit] + [self.tok.eos_id]

    # ---- observations ----------------------------------------------------------------
    def pixels(self, static_rgb: np.ndarray, gripper_rgb: np.ndarray) -> torch.Tensor:
        return stack_views(static_rgb, gripper_rgb, self.cfg.vision.image_size)

    def image(self, static_rgb: np.ndarray, gripper_rgb: np.ndarray) -> np.ndarray:
        """The stacked uint8 image `pixels` normalizes (training stores these)."""
        return stacked_image(static_rgb, gripper_rgb, self.cfg.vision.image_size)

    @staticmethod
    def pixels_from_image(image: np.ndarray) -> torch.Tensor:
        return normalize_image(image)

    def proprio(self, joints: np.ndarray) -> torch.Tensor:
        q = torch.as_tensor(np.asarray(joints, dtype=np.float32).reshape(-1))
        if q.shape[0] != self.cfg.proprio_dim:
            raise ValueError(f"proprio: expected {self.cfg.proprio_dim} values, got {q.shape[0]}")
        return (q - self._p_mean) / self._p_std * self._p_keep
