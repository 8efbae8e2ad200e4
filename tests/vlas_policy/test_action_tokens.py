"""The action token scheme: OpenVLA's bins at the vocabulary tail, pinned by a golden file."""

import json
from pathlib import Path

import numpy as np
import pytest

from vlas_policy import action_tokens as tok

GOLDEN = Path(__file__).parent / "fixtures" / "action_tokens_golden.json"


def test_vocab_32000_uses_ids_31744_to_31999():
    assert tok.action_token_range(32000) == (31744, 31999)
    ids = tok.encode(np.linspace(-1.0, 1.0, 7 * 1000).reshape(-1, 7), 32000)
    assert ids.min() == 31744 and ids.max() == 31999
    assert tok.encode(np.full(7, -1.0), 32000).tolist() == [31999] * 7
    assert tok.encode(np.full(7, 1.0), 32000).tolist() == [31744] * 7
    assert tok.N_BINS == 256 and tok.BIN_CENTERS.shape == (255,)


def test_matches_the_golden_openvla_outputs():
    golden = json.loads(GOLDEN.read_text())
    assert golden["n_bins"] == tok.N_BINS
    for case in golden["cases"]:
        actions, vocab = np.array(case["actions"]), case["vocab_size"]
        ids = tok.encode(actions, vocab)
        np.testing.assert_array_equal(ids, np.array(case["ids"]))
        np.testing.assert_allclose(tok.decode(ids, vocab), np.array(case["decoded"]), atol=1e-12)


@pytest.mark.parametrize("vocab", [32000, 1000, 257])
def test_round_trip_within_half_a_bin(vocab):
    rng = np.random.default_rng(0)
    a = rng.uniform(-1.0, 1.0, size=(5000, 7))
    a[:7] = np.diag(np.ones(7)) * 2 - 1  # exact -1 / +1 corners
    a[7, :] = tok.BIN_EDGES[[0, 1, 127, 128, 200, 254, 255]]  # exact edges
    back = tok.decode(tok.encode(a, vocab), vocab)
    assert back.shape == a.shape
    assert np.max(np.abs(back - a)) <= tok.BIN_WIDTH / 2 + 1e-12
    # Decoded centers are fixed points of the scheme.
    np.testing.assert_array_equal(tok.decode(tok.encode(back, vocab), vocab), back)


def test_values_outside_the_range_are_clipped_and_zero_is_exact():
    ids = tok.encode(np.array([[-5.0, 5.0, 0.0, -1.0, 1.0, 0.0, 0.0]]), 32000)
    np.testing.assert_allclose(
        tok.decode(ids, 32000)[0, :3], [tok.BIN_CENTERS[0], tok.BIN_CENTERS[-1], 0.0], atol=1e-15
    )


def test_is_action_token_and_decode_rejects_other_ids():
    assert tok.is_action_token([31743, 31744, 31999, 32000], 32000).tolist() == [
        False,
        True,
        True,
        False,
    ]
    with pytest.raises(ValueError, match="outside the action range"):
        tok.decode(np.array([31744, 100]), 32000)
    with pytest.raises(ValueError, match="integers"):
        tok.decode(np.array([31744.0]), 32000)


def test_encode_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        tok.encode(np.zeros(6), 32000)
    with pytest.raises(ValueError, match="finite"):
        tok.encode(np.array([np.nan, 0, 0, 0, 0, 0, 0]), 32000)
    with pytest.raises(ValueError, match="vocab_size"):
        tok.encode(np.zeros(7), 200)


def test_default_vocab_puts_actions_after_2048_text_slots():
    assert tok.action_token_range(tok.DEFAULT_VOCAB_SIZE) == (2048, 2303)
