"""The action token scheme shared by the model (labels, decoding) and the detokenizer.

VLAS uses OpenVLA's tokenizer: each of the 7 action dimensions, clipped to [-1, 1], falls
into one of 256 uniform bins and is written as one of the 256 least used ids at the tail of
the language model's vocabulary:

    edges = linspace(-1, 1, 256);  d = digitize(clip(a, -1, 1), edges)  in 1..256
    id = vocab_size - d                 (vocab 32000 -> ids 31744..31999)
    decode: centers[clip(vocab_size - id - 1, 0, 254)]   (255 bin centers)

A decoded value is within half a bin width (1/255) of the encoded one. Plain numpy, so the
real-time detokenizer loads it without torch.
"""

from __future__ import annotations

import numpy as np

N_BINS = 256
ACTION_DIM = 7
# The vocabulary size of the cell's policy model: 2048 text id slots (the project's BPE
# tokenizer trains up to 2000, the rest stay unused) then the 256 action ids 2048..2303. The
# model config and the detokenizer_node's `vocab_size` parameter both take it from here; a
# pretrained Llama vocabulary (32000 -> action ids 31744..31999) is a parameter away.
DEFAULT_VOCAB_SIZE = 2304

BIN_EDGES = np.linspace(-1.0, 1.0, N_BINS)  # (256,)
BIN_CENTERS = (BIN_EDGES[:-1] + BIN_EDGES[1:]) / 2.0  # (255,)
BIN_WIDTH = float(BIN_EDGES[1] - BIN_EDGES[0])  # 2 / 255


def _check_vocab(vocab_size: int) -> int:
    if int(vocab_size) != vocab_size or vocab_size <= N_BINS:
        raise ValueError(f"vocab_size must be an integer > {N_BINS}, got {vocab_size!r}")
    return int(vocab_size)


def action_token_range(vocab_size: int) -> tuple[int, int]:
    """(lowest, highest) action token id, both inclusive."""
    v = _check_vocab(vocab_size)
    return v - N_BINS, v - 1


def is_action_token(ids, vocab_size: int) -> np.ndarray:
    """Elementwise: is each id one of the action ids of this vocabulary."""
    lo, hi = action_token_range(vocab_size)
    ids = np.asarray(ids)
    return (ids >= lo) & (ids <= hi)


def encode(actions: np.ndarray, vocab_size: int) -> np.ndarray:
    """Actions [..., 7] (finite; clipped to [-1, 1]) -> token ids [..., 7] (int64)."""
    v = _check_vocab(vocab_size)
    a = np.asarray(actions, dtype=float)
    if a.ndim == 0 or a.shape[-1] != ACTION_DIM:
        raise ValueError(f"actions must have shape [..., {ACTION_DIM}], got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("actions must be finite to be tokenized")
    d = np.digitize(np.clip(a, -1.0, 1.0), BIN_EDGES)  # 1..256
    return (v - d).astype(np.int64)


def decode(ids, vocab_size: int) -> np.ndarray:
    """Token ids (any shape) -> bin-center actions in [-1, 1]; ValueError on a non-action id."""
    v = _check_vocab(vocab_size)
    ids = np.asarray(ids)
    if not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"token ids must be integers, got dtype {ids.dtype}")
    bad = ~is_action_token(ids, v)
    if np.any(bad):
        lo, hi = action_token_range(v)
        raise ValueError(
            f"{int(bad.sum())} token id(s) outside the action range [{lo}, {hi}], "
            f"e.g. {int(ids[bad].flat[0])}"
        )
    idx = np.clip(v - ids.astype(np.int64) - 1, 0, N_BINS - 2)
    return BIN_CENTERS[idx]
