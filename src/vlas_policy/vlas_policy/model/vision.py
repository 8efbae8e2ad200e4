"""Vision: the two camera views stacked into one image, a CLIP-ViT tower and an MLP projector.

As in the paper, each view is resized to half height (size/2 x size) and the static view is
put above the gripper view. The tiny tower is a `CLIPVisionModel` built from a config and
trained here; `VisionConfig.path` loads a pretrained one (e.g. CLIP ViT-L/14-336) instead.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from transformers import CLIPVisionConfig, CLIPVisionModel

from vlas_policy.model.config import VisionConfig

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


def stacked_image(static_rgb: np.ndarray, gripper_rgb: np.ndarray, size: int) -> np.ndarray:
    """Two (H, W, 3) uint8 views -> one (size, size, 3) uint8 image, static view on top.

    Kept as uint8 so training can store every demo step at the model's resolution; inference
    goes through the same function, so both see exactly the same pixels."""
    halves = []
    for name, view in (("static_rgb", static_rgb), ("gripper_rgb", gripper_rgb)):
        view = np.asarray(view)
        if view.ndim != 3 or view.shape[2] != 3 or view.dtype != np.uint8:
            raise ValueError(f"{name}: expected (H, W, 3) uint8, got {view.shape} {view.dtype}")
        if view.shape[:2] == (size // 2, size):
            halves.append(torch.from_numpy(np.ascontiguousarray(view)).permute(2, 0, 1).float())
            continue
        x = torch.from_numpy(np.ascontiguousarray(view)).permute(2, 0, 1)[None].float()
        x = F.interpolate(
            x, size=(size // 2, size), mode="bilinear", antialias=True, align_corners=False
        )
        halves.append(x[0])
    img = torch.cat(halves, dim=1).round().clamp(0, 255).to(torch.uint8)  # (3, size, size)
    return img.permute(1, 2, 0).numpy()


_MEAN = torch.tensor(CLIP_MEAN).view(3, 1, 1)
_STD = torch.tensor(CLIP_STD).view(3, 1, 1)


def normalize_image(image: np.ndarray) -> torch.Tensor:
    """(S, S, 3) uint8 -> (3, S, S) float32, CLIP-normalized."""
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float() / 255.0
    return (x - _MEAN) / _STD


def stack_views(static_rgb: np.ndarray, gripper_rgb: np.ndarray, size: int) -> torch.Tensor:
    """Two (H, W, 3) uint8 views -> (3, size, size) float32, CLIP-normalized, static on top."""
    return normalize_image(stacked_image(static_rgb, gripper_rgb, size))


class VisionTower(nn.Module):
    """(B, 3, S, S) pixels -> (B, n_tokens, llm_width) embeddings."""

    def __init__(self, cfg: VisionConfig, llm_width: int, pretrained: bool = True):
        super().__init__()
        if cfg.path:
            if pretrained:
                self.encoder = CLIPVisionModel.from_pretrained(cfg.path)
            else:
                self.encoder = CLIPVisionModel(CLIPVisionConfig.from_pretrained(cfg.path))
            vc = self.encoder.config
            cfg.image_size, cfg.patch_size, cfg.hidden_size = (
                vc.image_size,
                vc.patch_size,
                vc.hidden_size,
            )
            cfg.__post_init__()
        else:
            self.encoder = CLIPVisionModel(
                CLIPVisionConfig(
                    image_size=cfg.image_size,
                    patch_size=cfg.patch_size,
                    hidden_size=cfg.hidden_size,
                    num_hidden_layers=cfg.num_layers,
                    num_attention_heads=cfg.num_heads,
                    intermediate_size=cfg.intermediate_size,
                )
            )
        self.cfg = cfg
        self.projector = nn.Sequential(
            nn.Linear(cfg.hidden_size, llm_width), nn.GELU(), nn.Linear(llm_width, llm_width)
        )
        self.class_head = None
        if cfg.pixel_classes:
            self.add_class_head(cfg.pixel_classes)
        if cfg.instruction_gate:
            self.add_instruction_gate(llm_width)

    def add_class_head(self, names: list[str]) -> None:
        """A new linear head from each patch state to the `names` (VisionConfig.pixel_classes)."""
        self.cfg.pixel_classes = list(names)
        self.class_head = nn.Linear(self.cfg.hidden_size, len(names))

    def add_instruction_gate(self, width: int) -> None:
        self.cfg.instruction_gate = True
        self.gate_q, self.gate_k = nn.Linear(width, width), nn.Linear(width, width)
        self.gate_mark = nn.Parameter(torch.randn(width) / width**0.5)

    def patch_states(self, pixels: torch.Tensor) -> torch.Tensor:
        """(B, side*side, hidden) last-layer patch states, no CLS."""
        return self.encoder(pixel_values=pixels).last_hidden_state[:, 1:]

    def _pool(self, x: torch.Tensor) -> torch.Tensor:
        if self.cfg.token_pool == 1:
            return x
        b, _, c = x.shape
        side = self.cfg.image_size // self.cfg.patch_size
        grid = x.transpose(1, 2).reshape(b, c, side, side)
        return F.avg_pool2d(grid, self.cfg.token_pool).flatten(2).transpose(1, 2)

    def forward(self, pixels: torch.Tensor, class_words: torch.Tensor | None = None,
                query: torch.Tensor | None = None, shares: bool = False):  # fmt: skip
        """class_words: (n_classes, llm_width) the LLM's embedding of each pixel class name
        (needed when the tower has a class head); query: (B, llm_width) the instruction's
        mean embedding (needed with the instruction gate). `shares`: also return each token's
        (B, n_tokens, n_classes) share of each pixel class, as the class head reads it (needs
        one)."""
        h = self.patch_states(pixels)
        tokens = self.projector(self._pool(h))  # (B, n_tokens, llm_width)
        probs = None
        if self.class_head is not None:
            probs = self._pool(self.class_head(h).float().softmax(-1))
            tokens = tokens + (probs @ class_words.float()).to(tokens.dtype)
        if self.cfg.instruction_gate:
            score = (self.gate_k(tokens) * self.gate_q(query)[:, None]).sum(-1)
            gate = torch.sigmoid(score / tokens.shape[-1] ** 0.5)
            tokens = tokens + gate[..., None] * self.gate_mark
        return (tokens, probs) if shares else tokens
