"""The destination reading: which named region (if any) a held object goes to, from words.

A region ("on the left", or "where i like" with the knowledge "i like things put on the
left") has no pixels of its own, so the held pointer, which points at vision tokens, had to
tie words to a place on bare table; with 40 demonstrations per family it learned the
training scenes and hit no region of a new one (src/vlas_policy/EXPERIMENTS.md, *Held pointer*).
This head reads the region from the instruction and the knowledge instead: attention
pooling over the prefix's positions (each position its input embedding and the LLM's last
hidden state: the words and their context, so an instruction's region can win over the
knowledge's), then an MLP to one class per region, the tray (`TRAY`, last), or `none` (a
block, no place). While the jaws hold an object and a region is read, the place head's
release point is that region's place (`places`: the demonstrations' mean release point
there), not the pointer's; with the drop spot (drop_spot.py), its x, y is the point of the
region the view shows clear. The tray moves from scene to scene, so its one place says only
the release height: it is read as a destination only with the drop spot, which finds the
tray in the view (VLASModel.destination_reading). As the arm carried an object over the tray,
the held pointer read the release point up to 15 cm off it and up to 11 cm high, and the
object was let go beside the tray or never (src/vlas_policy/EXPERIMENTS.md, *Tray spot*).
Trained on the frozen LLM's states of re-rendered demo prompts (train/destination.py).

The goal query (`GoalQuery`) pools the same features into the query of what a held object
goes onto, for the target pointer's keys: the held query, from the prefix's last state
alone, pointed at the block named first, the one to pick up, even before the grasp (9 of 12
typed and 12 of 12 spoken validation stacks), so the stack never had a base to go to
(src/vlas_policy/EXPERIMENTS.md, *Goal query*). Trained on the first frames of sampled scenes
(train/goal_query.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn

TRAY = "tray"  # the destination class after the regions: a tray stage's


@dataclass
class DestinationReading:
    place: torch.Tensor  # (B, 3) m, base_link: the read region's release point
    region: torch.Tensor  # (B,) bool: a region was read (else the pointer's place stands)
    index: torch.Tensor | None = None  # (B,) the class read: a region's index, or n_regions
    goal: torch.Tensor | None = None  # (B, width) the goal query (GoalQuery), None without one
    goal_named: torch.Tensor | None = None  # (B,) bool: an object to put it on is named


def features(embeds: torch.Tensor, hidden: torch.Tensor) -> torch.Tensor:
    """(B, T, 2 width): each prefix position's input embedding beside its last hidden state."""
    return torch.cat([embeds, hidden], -1)


class PrefixPool(nn.Module):
    """Attention pooling over the prefix's positions: (B, T, 2 width) features and (B, T)
    mask -> (B, heads * dim), each head a softmax over the positions."""

    def __init__(self, width: int, heads: int = 4, dim: int = 64):
        super().__init__()
        self.norm = nn.LayerNorm(2 * width)
        self.score = nn.Linear(2 * width, heads)
        self.value = nn.Linear(2 * width, dim)

    def pooled(self, feats: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = self.norm(feats.float())
        attn = self.score(x).masked_fill(~mask[..., None], float("-inf")).softmax(1)
        return torch.einsum("bth,btd->bhd", attn, self.value(x)).flatten(1)


class DestinationHead(PrefixPool):
    """(B, T, 2 width) prefix features and (B, T) mask -> (B, n_regions + 1) logits, the
    last class `none`."""

    def __init__(self, width: int, n_regions: int, heads: int = 4, dim: int = 64,
                 hidden: int = 128):  # fmt: skip
        super().__init__(width, heads, dim)
        self.out = nn.Sequential(
            nn.Linear(heads * dim, hidden), nn.GELU(), nn.Linear(hidden, n_regions + 1)
        )
        # each region's release point (m), fitted to the demonstrations (train/destination.py)
        self.register_buffer("places", torch.zeros(n_regions, 3))

    def forward(self, feats: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.out(self.pooled(feats, mask))

    def reading(self, logits: torch.Tensor, margin: float = 0.0) -> DestinationReading:
        """The class read from (B, n_regions + 1) logits, a region's over `none` by `margin`
        (VLASConfig.destination_margin)."""
        logits = logits.clone()
        logits[..., -1] -= margin
        cls = logits.argmax(-1)
        region = cls < len(self.places)
        place = self.places[cls.clamp(max=len(self.places) - 1)]
        return DestinationReading(place, region, cls)


class GoalQuery(PrefixPool):
    """(B, T, 2 width) prefix features and (B, T) mask -> (B, width), added to the held
    query of the prefix's last state: the query of what a held object goes onto, and (B,)
    the logit that the instruction names an object to put it on (a block to stack on; not a
    tray, a region or nothing: a turn lifts its block too, and carried it off to whatever
    the query pointed at). The query's last layer starts at zero, so that it starts as the
    held query."""

    def __init__(self, width: int, heads: int = 4, dim: int = 64, hidden: int = 128):
        super().__init__(width, heads, dim)
        self.out = nn.Sequential(
            nn.Linear(heads * dim, hidden), nn.GELU(), nn.Linear(hidden, width)
        )
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)
        self.gate = nn.Linear(heads * dim, 1)

    def forward(self, feats: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        pooled = self.pooled(feats, mask)
        return self.out(pooled), self.gate(pooled)[:, 0]
