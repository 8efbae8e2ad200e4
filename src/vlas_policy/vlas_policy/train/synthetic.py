"""A tiny synthetic corpus in the loader's own record classes, for tests and smoke runs.

Each instruction moves the end effector along one axis; the static view's color tells the
object's side, the gripper closes at the end. Speech is a short tone whose pitch encodes the
instruction, so it goes through the real frontend and the real Whisper encoder. It proves
the training loop learns and resumes; it says nothing about the real tasks.
"""

from __future__ import annotations

import numpy as np
from vlas_speech.frontend import SAMPLE_RATE, encode_wav

from vlas_policy.data.loader import AsrSample, Episode, SqaSample

INSTRUCTIONS = ("move left", "move right", "move forward", "move back")
KNOWLEDGE = ("", "alice owns the red block", "bob likes the left side")


def tone_wav(k: int, seconds: float = 1.0) -> bytes:
    t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
    f0 = 180.0 + 90.0 * k
    x = 0.3 * np.sin(2 * np.pi * f0 * t) * np.hanning(len(t))
    return encode_wav(x.astype(np.float32))


def episodes(
    n: int, seed: int = 0, size: int = 64, steps: int = 12, robot: str = "ur5", n_joints: int = 7
):
    rng = np.random.default_rng(seed)
    out = []
    for e in range(n):
        k = int(rng.integers(len(INSTRUCTIONS)))
        static = np.zeros((steps, size, size, 3), np.uint8)
        static[..., k % 3] = 60 + 40 * k
        gripper = rng.integers(0, 50, (steps, size, size, 3), dtype=np.uint8)
        actions = np.zeros((steps, 7), np.float32)
        actions[:, k // 2] = 0.8 if k % 2 == 0 else -0.8
        actions[:, 6] = 1.0
        actions[-3:, 6] = -1.0
        joints = rng.normal(0, 0.3, (steps, n_joints)).astype(np.float32)
        tcp = rng.normal(0, 0.1, (steps, 6)).astype(np.float32)
        meta = {
            "robot": robot,
            "instruction": INSTRUCTIONS[k],
            "knowledge": KNOWLEDGE[e % len(KNOWLEDGE)],
            "modality": "speech",
            "success": True,
        }
        out.append(
            Episode(meta, static, gripper, joints, tcp, tcp[:, 0].copy(), actions, tone_wav(k))
        )
    return out


def asr_samples(n: int = 8) -> list[AsrSample]:
    return [AsrSample(INSTRUCTIONS[i % 4], "tone", tone_wav(i % 4), {}) for i in range(n)]


def sqa_samples(n: int = 8, size: int = 64) -> list[SqaSample]:
    img = np.zeros((size, size, 3), np.uint8)
    return [
        SqaSample(
            INSTRUCTIONS[i % 4], f"answer {i % 4}", "color", "", img, img, tone_wav(i % 4), {}
        )
        for i in range(n)
    ]
