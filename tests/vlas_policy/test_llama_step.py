"""LlamaStepper against transformers' own LlamaModel forward on the same weights."""

from __future__ import annotations

import pytest
import torch
from transformers import DynamicCache, LlamaConfig, LlamaForCausalLM
from vlas_policy.model.llama_step import LlamaStepper


@pytest.mark.parametrize("kv_heads, rope", [(4, None), (2, {"rope_type": "linear", "factor": 2.0})])
def test_stepper_matches_the_transformers_forward_and_rolls_back(kv_heads, rope):
    torch.manual_seed(0)
    cfg = LlamaConfig(vocab_size=50, hidden_size=32, num_hidden_layers=2, num_attention_heads=4,
                      num_key_value_heads=kv_heads, intermediate_size=64,
                      max_position_embeddings=64)  # fmt: skip
    if rope:
        cfg.rope_parameters = {**cfg.rope_parameters, **rope}
    model = LlamaForCausalLM(cfg).model.eval()
    x = torch.randn(12, 32)
    with torch.no_grad():
        whole = model(inputs_embeds=x[None]).last_hidden_state[0]
        cache = DynamicCache()
        model(inputs_embeds=x[None, :5], past_key_values=cache, use_cache=True)
    stepper = LlamaStepper(model, cache, 5, 7)
    out = [stepper(x[5:8])] + [stepper(x[i : i + 1]) for i in range(8, 12)]
    torch.testing.assert_close(torch.cat(out), whole[5:], atol=1e-5, rtol=1e-5)
    assert cache.get_seq_length() == 5  # the prefix cache is only read
    stepper.length = 6  # positions 6.. are dropped and fed again
    torch.testing.assert_close(stepper(x[6:12]), whole[6:], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="room for 12 positions, not 13"):
        stepper(x[:1])
    fresh = LlamaStepper(model, None, 0, 12)  # no prefix at all
    torch.testing.assert_close(fresh(x), whole, atol=1e-5, rtol=1e-5)
