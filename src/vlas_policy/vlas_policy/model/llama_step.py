"""A lean KV-cached forward of transformers' LlamaModel, for decoding action chunks.

The same weights and arithmetic as `LlamaModel.forward` with a cache, without its per-call
work (mask building, cache objects, output containers: about a seventh of a one-position
step at the default config's size, bench/bench_decode_step.py). It feeds any number of
positions and goes back by setting `length`, which drops the positions of wrong guesses: what
the drafted decoding (VLASModel._greedy) needs. The keys and values live in buffers
preallocated for the chunk, started from the first `length` positions of a prefix's
DynamicCache, which is only read: the prefix cache stays as prefill made it, for the next
chunk.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from transformers import DynamicCache
from transformers.models.llama.modeling_llama import LlamaModel, apply_rotary_pos_emb


class LlamaStepper:
    """Feeds (n, width) input embeddings through `model` after the positions already seen;
    returns the final-norm hidden states, as `model(...).last_hidden_state[0]` would."""

    def __init__(self, model: LlamaModel, cache: DynamicCache | None, length: int, room: int):
        cfg = model.config
        self.model = model
        self.head_dim = getattr(cfg, "head_dim", None) or cfg.hidden_size // cfg.num_attention_heads
        self.gqa = cfg.num_key_value_heads != cfg.num_attention_heads
        weight = model.layers[0].self_attn.k_proj.weight
        shape = (cfg.num_key_value_heads, length + room, self.head_dim)
        self.keys, self.values = [], []
        for i in range(cfg.num_hidden_layers):
            k = weight.new_empty(shape)
            v = weight.new_empty(shape)
            if length:
                k[:, :length] = cache.layers[i].keys[0, :, :length]
                v[:, :length] = cache.layers[i].values[0, :, :length]
            self.keys.append(k)
            self.values.append(v)
        self.length = length

    @torch.no_grad()
    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        n, at = x.shape[0], self.length
        end = at + n
        if end > self.keys[0].shape[1]:
            raise ValueError(
                f"the stepper has room for {self.keys[0].shape[1]} positions, not {end}"
            )
        positions = torch.arange(at, end, device=x.device)[None]
        cos, sin = self.model.rotary_emb(x[None], position_ids=positions)
        cos, sin = cos[0], sin[0]
        mask = None
        if n > 1:  # causal among the new positions; all earlier ones are visible
            mask = torch.arange(end, device=x.device)[None] <= positions[0, :, None]
        for i, layer in enumerate(self.model.layers):
            attn = layer.self_attn
            h = layer.input_layernorm(x)
            q = attn.q_proj(h).view(n, -1, self.head_dim).transpose(0, 1)
            k = attn.k_proj(h).view(n, -1, self.head_dim).transpose(0, 1)
            v = attn.v_proj(h).view(n, -1, self.head_dim).transpose(0, 1)
            q, k = apply_rotary_pos_emb(q, k, cos, sin, unsqueeze_dim=0)
            self.keys[i][:, at:end] = k
            self.values[i][:, at:end] = v
            o = F.scaled_dot_product_attention(
                q, self.keys[i][:, :end], self.values[i][:, :end], attn_mask=mask,
                scale=attn.scaling, enable_gqa=self.gqa,
            )  # fmt: skip
            x = x + attn.o_proj(o.transpose(0, 1).reshape(n, -1))
            x = x + layer.mlp(layer.post_attention_layernorm(x))
        self.length = end
        return self.model.norm(x)
