"""The drop spot: where in a named region a carried object is let go, from the static view.

The destination reading (destination.py) tells which region an instruction names, and its
release point there was one point per region, the demonstrations' mean. The expert lets go
at the point of the region farthest from everything else (sim_bridge.tasks.drop_scores).
By the expert's test, the one point was clear in a third of held-out scenes, and in a
traced benchmark episode the carried block came down on another block standing there
(src/vlas_policy/EXPERIMENTS.md, *Drop spot*). This head reads the expert's point from the
pixels: a small convolutional net over the static half of the stacked image, with each
pixel's coordinates as two more channels (a region is a place in the image, not a look),
gives every pixel a feature, matched against the region's learned query; the heatmap's
expected pixel near its peak, through the fine place's pixel-to-table map (copied,
fine_place.FinePlace.calibrate), is the release point's x, y in base_link. The tray, the
destination reading's class after the regions, has a query too: its spot is the tray's
middle, wherever the scene put it. Trained on the fine place's frames with the rest of the
model frozen (train/drop_spot.py); read on an instruction's first frame, when the arm is
away and nothing has moved (fine_place.PlaceHold.drop_xy).
"""

from __future__ import annotations

import torch
from torch import nn

from vlas_policy.model.fine_place import peak_mean, static_grid
from vlas_policy.model.pointer import POLY_POWERS, poly

DILATIONS = (1, 2, 4, 8)  # the net's 3 x 3 layers: 31 pixels across, a region and its neighbours


class DropSpot(nn.Module):
    """(B, 3, S, S) stacked pixels (normalized), (B,) class indices -> (B, 2) x, y (m,
    base_link) and (B, S/2 * S) log heatmap over the static half."""

    def __init__(self, n_regions: int, image_size: int, channels: int = 16):
        super().__init__()
        layers, c_in = [], 5  # RGB and the pixel's (row, column)
        for d in DILATIONS:
            layers += [nn.Conv2d(c_in, channels, 3, padding=d, dilation=d), nn.GELU()]
            c_in = channels
        self.net = nn.Sequential(*layers, nn.Conv2d(channels, channels, 1))
        self.query = nn.Embedding(n_regions, channels)
        self.calib = nn.Linear(len(POLY_POWERS), 2)  # the fine place's map, copied (copy_map)
        self.half, self.size = image_size // 2, image_size
        coords, window = static_grid(image_size)
        self.register_buffer("coords", coords, persistent=False)
        self.register_buffer("window", window, persistent=False)

    @torch.no_grad()
    def copy_map(self, calib: nn.Linear) -> None:
        """Take the fine place's pixel-to-table map (`FinePlace.calib`) as this head's."""
        self.calib.load_state_dict(calib.state_dict())

    def table_xy(self) -> torch.Tensor:
        """(S/2 * S, 2) each static pixel's x, y (m) through the map."""
        with torch.autocast(self.coords.device.type, enabled=False):
            return self.calib(poly(self.coords))

    def heatmap(self, pixels: torch.Tensor, region: torch.Tensor) -> torch.Tensor:
        """(B, S/2 * S) log softmax over the static half's pixels."""
        with torch.autocast(pixels.device.type, enabled=False):
            static = pixels[:, :, : self.half].float()
            grid = self.coords.T.reshape(1, 2, self.half, self.size).expand(len(static), -1, -1, -1)
            feat = self.net(torch.cat([static, grid], 1))
            q = self.query(region)
            logits = torch.einsum("bchw,bc->bhw", feat, q) / q.shape[-1] ** 0.5
            return logits.flatten(1).log_softmax(-1)

    def forward(self, pixels, region) -> tuple[torch.Tensor, torch.Tensor]:
        log_heat = self.heatmap(pixels, region)
        with torch.autocast(pixels.device.type, enabled=False):
            return self.calib(poly(peak_mean(log_heat, self.coords, self.window))), log_heat
