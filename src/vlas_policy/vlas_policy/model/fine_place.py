"""The fine place: where the pointed object is, to the pixel of the static view.

The place head (pointer.py TargetPlace) reads the target's place from the pointer's
attention over vision tokens of 8 x 8 pixels of the stacked image each: about 5 cm off in
closed loop, where a grasp needs 2 (with the true x, y instead of the read ones, 6 of 10
unseen lift episodes succeed, against 0: src/vlas_policy/EXPERIMENTS.md, *Fine place*). This head
looks at the pixels themselves: a small convolutional net over the static half of the
stacked image gives every pixel a feature, matched against the pointed content (what the
pointer attends, so the words have already chosen the object), with the pointer's attention
as a prior; the heatmap's expected pixel near its peak, through a cubic map from the static
camera's image to the table fitted by least squares (a hand-eye calibration from data), plus
a correction from the pointed content (a cup is grasped at its centre, not at the centroid
of the part the camera sees), is the object's x, y in base_link. It is trained on the sim's
label maps with the rest of the model frozen (train/fine_place.py), on objects waiting to be
grasped, and it replaces the place head's x, y only while the jaws are open (above
RobotDescription.jaws_open_above, read from the proprio): after a grasp the pointed place is
a destination (a tray, a region of the table, a block to stack on), which this head was not
trained on.
"""

from __future__ import annotations

import torch
from torch import nn

from vlas_policy.model.pointer import POLY_POWERS, poly, ridge_fit, unit_coords

PRIOR_FLOOR = 1e-4  # the pointer's attention as a log prior, floored: a token it missed
# The reading's window around the heatmap's peak, in pixels of the static half (whose rows
# are two of the view's): 5 x 9, an object and its rim, not its neighbours.
PEAK_ROWS, PEAK_COLS = 2, 4
# Tokens each way of the grasp's peak that a lifted object's attention leaves out: 0, the peak
# alone (1, its 3 x 3 window, lost 5 tray episodes of 24 on validation: the tray is near).
OFF_GRASPED_TOKENS = 0
HOLD_M = 0.08  # m: a TCP nearer than this to the held place no longer refreshes it
# Its training's documents beside a checkpoint (train/fine_place.py writes them; a later stage
# that keeps the head carries them along, train/run.py)
FINE_PLACE_CONFIG, FINE_PLACE_LOSS = "fine_place_config.json", "fine_place_loss.png"


class FinePlace(nn.Module):
    """(B, 3, S, S) stacked pixels (normalized), (B, T) pointer attention, (B, width) pointed
    content -> (B, 2) x, y (m, base_link) and (B, S/2 * S) log heatmap over the static half.

    `grip_at` is the gripper's index in the proprio and `open_above` the normalized proprio
    value above which its jaws are open (`jaws_open`); both are saved with the weights, as is
    the empty reading where there is one (`holds`)."""

    def __init__(self, width: int, image_size: int, token_side: int, grip_at: int = 0,
                 open_above: float = 0.0, channels: int = 16):  # fmt: skip
        super().__init__()
        c = channels
        self.net = nn.Sequential(
            nn.Conv2d(3, c, 3, padding=1), nn.GELU(),
            nn.Conv2d(c, c, 3, padding=1), nn.GELU(),
            nn.Conv2d(c, c, 3, padding=2, dilation=2), nn.GELU(),
            nn.Conv2d(c, c, 1),
        )  # fmt: skip
        self.query = nn.Linear(width, c)
        self.prior_scale = nn.Parameter(torch.tensor(1.0))
        self.calib = nn.Linear(len(POLY_POWERS), 2)
        self.correct = nn.Linear(width, 2)  # from the pointed content: its kind, its height
        nn.init.zeros_(self.correct.weight)
        nn.init.zeros_(self.correct.bias)
        self.height: nn.Linear | None = None  # the grasp height (add_height)
        self.half, self.side, self.token_px = image_size // 2, token_side, image_size // token_side
        coords, window = static_grid(image_size)
        self.register_buffer("coords", coords, persistent=False)
        self.register_buffer("window", window, persistent=False)
        self.register_buffer("grip_at", torch.tensor(int(grip_at)))
        self.register_buffer("open_above", torch.tensor(float(open_above)))
        # normalized opening at or below which closed jaws hold nothing (set_empty_below)
        self.register_buffer("empty_below", None)

    def add_height(self, width: int) -> None:
        """The grasp height from the pointed content (`grasp_z`), fitted by ridge least
        squares (`calibrate_height`). The place head's z, read through the LLM, was 5 cm
        above a block at the grasp in closed loop, where the jaws then closed on nothing."""
        self.height = nn.Linear(width, 1)
        nn.init.zeros_(self.height.weight)
        nn.init.zeros_(self.height.bias)

    def grasp_z(self, content: torch.Tensor) -> torch.Tensor:
        """(B, width) pointed content -> (B, 1) the TCP height (m) to grasp the object at."""
        with torch.autocast(content.device.type, enabled=False):
            return self.height(content.float())

    @torch.no_grad()
    def calibrate_height(self, content: torch.Tensor, z: torch.Tensor, ridge: float = 1e-2):
        """Ridge least squares of the grasp height on (N, width) contents and their (N,)
        grasp heights (m); returns the fit's mean absolute error (m)."""
        fit = ridge_fit(self.height, content, z[:, None], ridge)
        return float((fit - z.double()[:, None]).abs().mean())

    def jaws_open(self, proprio: torch.Tensor) -> torch.Tensor:
        """(B,) bool: whether the (B, P) normalized proprio has the jaws open."""
        return proprio[:, int(self.grip_at)].float() > self.open_above

    def set_empty_below(self, value: float) -> None:
        """Closed jaws then hold something only above the normalized opening `value`."""
        self.empty_below = torch.tensor(float(value), device=self.open_above.device)

    def holds(self, proprio: torch.Tensor, jaws_open: torch.Tensor | None = None):
        """(B,) bool: the jaws closed (`jaws_open` if read already) and, with an empty
        reading (set_empty_below), stopped by an object rather than closed on nothing."""
        closed = ~(self.jaws_open(proprio) if jaws_open is None else jaws_open)
        if self.empty_below is None:
            return closed
        return closed & (proprio[:, int(self.grip_at)].float() > self.empty_below)

    def heatmap(self, pixels: torch.Tensor, attn: torch.Tensor, content: torch.Tensor):
        """(B, S/2 * S) log softmax over the static half's pixels."""
        with torch.autocast(pixels.device.type, enabled=False):
            feat = self.net(pixels[:, :, : self.half].float())
            q = self.query(content.float())
            logits = torch.einsum("bchw,bc->bhw", feat, q) / q.shape[-1] ** 0.5
            n_static = self.side // 2 * self.side
            prior = attn[:, :n_static].float().reshape(-1, self.side // 2, self.side)
            prior = prior.repeat_interleave(self.token_px, 1).repeat_interleave(self.token_px, 2)
            logits = logits + self.prior_scale * torch.log(prior + PRIOR_FLOOR)
            return logits.flatten(1).log_softmax(-1)

    def where(self, log_heat: torch.Tensor) -> torch.Tensor:
        """(B, 2) the heatmap's expected pixel (row, column) in [-1, 1], within a window
        around its peak: where the pointer is unsure between two objects of one kind, the
        heat has two modes, and their mean would be neither object."""
        return peak_mean(log_heat, self.coords, self.window)

    def forward(self, pixels, attn, content) -> tuple[torch.Tensor, torch.Tensor]:
        log_heat = self.heatmap(pixels, attn, content)
        with torch.autocast(pixels.device.type, enabled=False):
            xy = self.calib(poly(self.where(log_heat))) + self.correct(content.float())
            return xy, log_heat

    @torch.no_grad()
    def calibrate(self, where: torch.Tensor, xy: torch.Tensor) -> float:
        """Least-squares fit of the cubic map to (N, 2) pixels ([-1, 1]) and their (N, 2)
        x, y (m); returns the fit's mean distance error (m)."""
        feats = torch.cat([poly(where.float()), torch.ones(len(where), 1)], 1).double()
        w = torch.linalg.lstsq(feats, xy.double()).solution
        self.calib.weight.copy_(w[:-1].T.float())
        self.calib.bias.copy_(w[-1].float())
        return float((feats @ w - xy.double()).norm(dim=1).mean())


def static_grid(image_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(half * size, 2) every pixel (row, column) of the stacked image's static half in
    [-1, 1], row-major, and (2,) the peak window's half extents (PEAK_ROWS, PEAK_COLS) in
    those units."""
    half = image_size // 2
    rows, cols = torch.meshgrid(torch.arange(half), torch.arange(image_size), indexing="ij")
    pix = torch.stack([rows, cols], -1).reshape(-1, 2).float()
    coords = torch.stack([unit_coords(pix[:, 0], half), unit_coords(pix[:, 1], image_size)], -1)
    window = torch.tensor([PEAK_ROWS * 2 / (half - 1), PEAK_COLS * 2 / (image_size - 1)])
    return coords, window + 1e-6


def peak_mean(log_heat: torch.Tensor, coords: torch.Tensor, window: torch.Tensor):
    """(B, N) log heat over N pixels at (N, 2) `coords` -> (B, 2) its expected pixel within
    `window` of its peak."""
    heat = log_heat.exp()
    peak = coords[heat.argmax(1)]  # (B, 2)
    local = heat * ((coords[None] - peak[:, None]).abs() <= window).all(-1)
    return (local / local.sum(1, keepdim=True)) @ coords


class PlaceHold:
    """One instruction's place readings, each held while the arm is near it.

    The static camera sees the object past the arm until the gripper is over it; from then
    the part that shows, and the reading with it, moves with the arm, so the arm chased its
    own shadow and hovered 1 to 2 cm off, never descending (src/vlas_policy/EXPERIMENTS.md, *Fine
    place*). The objects stay put until the gripper acts on them, so the reading taken while
    the TCP was HOLD_M or more away is held while it is nearer; closing the jaws (a grasp, or
    a miss that may have moved the object) lets it go. The release point of a held object
    (the tray, the block below) is held the same way while the jaws stay closed: lowered
    over a tray whose near part the arm now hides, the reading moved 10 cm off, past the carry
    waypoint's NEAR_XY_M, which sent the object back up to read it again, up and down until
    the step cap (src/vlas_policy/EXPERIMENTS.md, *Held peak and release hold*). It also keeps
    the token the grasp attention peaked on last while the jaws were open, for the held
    attention to leave out (`off_grasped`), the first fine reading of where a lifted
    object goes (`held_xy`), and the goal query's and the drop spot's readings of the
    instruction's first frame (`goal_xy`, `drop_xy`). Inference only, batch of one."""

    def __init__(self):
        self.xy: torch.Tensor | None = None
        self.release: torch.Tensor | None = None
        self.grasped: int | None = None  # the static view's token the grasp attention peaked on
        self.held_fine: torch.Tensor | None = None  # the held rows' first fine x, y (held_xy)
        self.first: int | None = None  # the token the open jaws' attention peaked on first
        self.goal: tuple[torch.Tensor, torch.Tensor] | None = None  # goal_xy's first reading
        self.drop: torch.Tensor | None = None  # drop_xy's first reading
        # Since the jaws last closed on something (note_held): whether they have held it
        # lifted, the TCP's (2,) x, y on the first chunk they held, its highest z (m) since;
        # and the (3,) TCP of the chunk noted last.
        self.carried = False
        self.picked: torch.Tensor | None = None
        self.top = 0.0
        self.tcp: torch.Tensor | None = None

    def held_xy(self, xy: torch.Tensor, held: torch.Tensor, use: torch.Tensor) -> torch.Tensor:
        """(1, 2) the fine place's x, y over the held attention, (1,) bool the jaws hold, (1,)
        bool it stands -> the first that stood since they closed, kept while they hold: as the arm
        carries the object across, what the view shows of the destination and of the held
        object changes, and later readings strayed (EXPERIMENTS.md, *Held pointer off the
        grasped object*)."""
        if not bool(held[0]):
            self.held_fine = None
        if not bool(use[0]):
            return xy
        if self.held_fine is None:
            self.held_fine = xy.detach().clone()
        return self.held_fine

    def goal_xy(self, read):
        """`read()` -> the goal query's (1, 2) x, y and (1,) bool whether an object to put the
        held one on is named and attended (pointer.TargetPointer.goal_reading), called on the
        instruction's first frame only: the arm is away and nothing has moved yet, as on the
        frames it was trained on -> that x, y and where to use it: from the lift until the
        jaws open (`carried`), so that the release, lower than the lift, still goes there."""
        if self.goal is None:
            self.goal = tuple(t.detach().clone() for t in read())
        xy, on = self.goal
        return xy, on & self.carried

    def drop_xy(self, read) -> torch.Tensor:
        """`read()` -> the drop spot's (1, 2) x, y (VLASModel.spotted), called on the
        instruction's first frame only, as goal_xy: later frames show the arm, and the
        object it carries, over the table."""
        if self.drop is None:
            self.drop = read().detach().clone()
        return self.drop

    def note_held(self, held: torch.Tensor, lifted: torch.Tensor, tcp: torch.Tensor) -> None:
        """Once per chunk, before the readings that use it: (1,) bool the jaws hold, (1,) bool
        they hold it lifted, (1, 3) the TCP (m) -> `carried`, `picked`, `top` and `tcp`."""
        self.tcp = tcp[0]
        if not bool(held[0]):
            self.carried, self.picked = False, None
            return
        z = float(tcp[0, 2])
        self.carried = self.carried or bool(lifted[0])
        if self.picked is None:
            self.picked, self.top = tcp[0, :2].detach().clone(), z
        self.top = max(self.top, z)

    def off_grasped(self, log_attn: torch.Tensor, held: torch.Tensor, lifted: torch.Tensor,
                    side: int):  # fmt: skip
        """(1, side * side) log attention, (1,) bool the jaws hold, (1,) bool they hold it
        lifted (pointer.LIFTED_Z) -> the attention to use: while a held object is lifted,
        renormalized without the tokens within OFF_GRASPED_TOKENS of the one the attention
        peaked on last (in the static view) before the jaws closed, where the lifted object
        still shows (in the stack family the held pointer read the picked block's own place
        first, EXPERIMENTS.md); a turn, which raises it only a little, goes on where it is.
        While the jaws are open, as it is, its peak kept."""
        if not bool(held[0]):
            self.grasped = _static_peak(log_attn, side)
            return log_attn
        if self.grasped is None or not bool(lifted[0]):
            return log_attn
        rows, cols = _token_offsets(self.grasped, side, log_attn.device)
        near = (rows.abs() <= OFF_GRASPED_TOKENS) & (cols.abs() <= OFF_GRASPED_TOKENS)
        near &= rows + self.grasped // side < side // 2  # in the static view
        return log_attn.masked_fill(near[None], float("-inf")).log_softmax(-1)

    def near_first(self, log_attn: torch.Tensor, jaws_open: torch.Tensor, side: int,
                   width: float):  # fmt: skip
        """(1, side * side) log attention, (1,) bool the jaws are open, the lock's width in
        tokens -> the attention to use: while the jaws stay open, as it is where it peaks on
        the static view's token it peaked on first since they opened, else weighted by a
        Gaussian of `width` tokens about that token. The objects stay put until the gripper
        acts on them, yet as the arm comes into the static view the peak moved to a
        neighbouring object or to none, and the arm went for what it read last
        (EXPERIMENTS.md, *Approach lock*). Closing the jaws lets it go."""
        if not bool(jaws_open[0]):
            self.first = None
            return log_attn
        peak = _static_peak(log_attn, side)
        if self.first is None:
            self.first = peak
        if peak == self.first:
            return log_attn
        rows, cols = _token_offsets(self.first, side, log_attn.device)
        prior = -(rows.float() ** 2 + cols.float() ** 2) / (2 * width**2)
        return (log_attn + prior[None]).log_softmax(-1)

    def __call__(self, xy: torch.Tensor, tcp: torch.Tensor, jaws_open: torch.Tensor):
        """(1, 2) the fine reading (x, y; with the grasp height (1, 3)), (1, >= 2) the TCP
        (m), (1,) bool -> the reading to use."""
        if not bool(jaws_open[0]):
            self.xy = None
        else:
            self.xy = _held(self.xy, xy, tcp)
        return xy if self.xy is None else self.xy

    def release_point(self, place: torch.Tensor, tcp: torch.Tensor, held: torch.Tensor):
        """(1, 3) the release point read (m), (1, >= 2) the TCP, (1,) bool the jaws hold the
        object -> the release point to use; opening the jaws lets it go."""
        self.release = _held(self.release, place, tcp) if bool(held[0]) else None
        return place if self.release is None else self.release


def _static_peak(log_attn: torch.Tensor, side: int) -> int:
    """The most attended token of (1, side * side) attention within the static view (the top
    side // 2 token rows)."""
    return int(log_attn[0, : (side // 2) * side].argmax())


def _token_offsets(token: int, side: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """(side * side,) each vision token's row and column offsets from `token` (row-major)."""
    at = torch.arange(side * side, device=device)
    return at // side - token // side, at % side - token % side


def _held(kept: torch.Tensor | None, reading: torch.Tensor, tcp: torch.Tensor) -> torch.Tensor:
    """`kept` while the TCP is within HOLD_M of it (x, y), else the new `reading`."""
    if kept is None or float((tcp[0, :2] - kept[0, :2]).norm()) >= HOLD_M:
        return reading.detach().clone()
    return kept
