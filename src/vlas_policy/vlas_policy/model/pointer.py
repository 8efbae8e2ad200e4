"""The target pointer: which vision tokens show what the instruction is about.

Trained through the action loss alone, the 4-layer LLM did not learn to bind the words of an
instruction to the vision tokens of the named object (src/vlas_policy/README.md, *Vision
grounding and class words*). The pointer makes that binding one explicit, supervised step,
as referring-expression heads do: the LLM's last hidden state of the per-instruction prefix
(speech or text, then the knowledge) is the query, each vision token a key; the softmax over
the tokens is trained to match the share of the target object's pixels in each token (the
sim's label maps, train/pointer_labels.py), and what it points at (the attended content and
its expected grid row and column) enters the prompt as one token after the vision tokens,
and is also added to the input of every later position (proprio, "action:" and each action
token), as a conditioning signal: read through attention alone, a 4-layer LLM carried only
part of where the target is to the action tokens (src/vlas_policy/README.md). The query is
computed once per instruction, with the prefix KV cache; the attention per chunk.
"""

from __future__ import annotations

import torch
from torch import nn


def unit_coords(cells: torch.Tensor, side: int) -> torch.Tensor:
    """(..., 2) (row, column) in token cells (0 .. side-1) -> the pointer's [-1, 1] units."""
    return cells / max(1, side - 1) * 2 - 1


class TargetPointer(nn.Module):
    """(B, width) prefix states, (B, T, width) vision tokens -> (B, width) pointer token and
    (B, T) log attention over the tokens."""

    def __init__(self, width: int, side: int):
        super().__init__()
        self.q = nn.Linear(width, width)
        self.k = nn.Linear(width, width)
        self.out = nn.Linear(width + 2, width)
        rows, cols = torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij")
        grid = torch.stack([rows, cols], -1).reshape(-1, 2).float()
        # token (row, column) in [-1, 1], row-major as the tower's tokens
        self.register_buffer("coords", unit_coords(grid, side), persistent=False)

    def forward(self, state: torch.Tensor, tokens: torch.Tensor):
        score = (self.k(tokens) * self.q(state)[:, None]).sum(-1) / tokens.shape[-1] ** 0.5
        log_attn = score.float().log_softmax(-1)
        return self.read(tokens, log_attn.exp()), log_attn

    def read(self, tokens: torch.Tensor, attn: torch.Tensor, where: torch.Tensor | None = None):
        """The pointer token of (B, T) attention over `tokens`; `where` (B, 2), the pointed
        (row, column) in unit coordinates, defaults to the attention's expected cell."""
        content = (attn.to(tokens.dtype)[..., None] * tokens).sum(1)
        where = attn.float() @ self.coords if where is None else where
        return self.out(torch.cat([content, where.to(content.dtype)], -1))
