"""The target pointer: which vision tokens show what the instruction is about.

Trained through the action loss alone, the 4-layer LLM did not learn to bind the words of an
instruction to the vision tokens of the named object (src/vlas_policy/EXPERIMENTS.md, *Vision
grounding and class words*). The pointer makes that binding one explicit, supervised step,
as referring-expression heads do: the LLM's last hidden state of the per-instruction prefix
(speech or text, then the knowledge) is the query, each vision token a key; the softmax over
the tokens is trained to match the share of the target object's pixels in each token (the
sim's label maps, train/pointer_labels.py), and what it points at (the attended content and
its expected grid row and column) enters the prompt as one token after the vision tokens,
and is also added to the input of every later position (proprio, "action:" and each action
token), as a conditioning signal: read through attention alone, a 4-layer LLM carried only
part of where the target is to the action tokens (src/vlas_policy/EXPERIMENTS.md). The query is
computed once per instruction, with the prefix KV cache; the attention per chunk.

With `TargetPlace` (VLASConfig.place_weight) the pointer also says where the object is in
base_link, regressed onto the TCP where the demonstration's gripper first closes (or opens)
on it, and the TCP's offset to that place, in action units, joins the conditioning signal:
the approach then reads a difference that is already made instead of computing it from a
pixel position and the proprio inside the LLM (src/vlas_policy/EXPERIMENTS.md).

With the held pointer (VLASConfig.held_pointer) the query is another one while the jaws are
closed: once the object is in them, what to read is where it goes, not where it was; one
query per instruction served both, and the policy, holding the object over where it had
picked it up, lowered it there as if over the tray (src/vlas_policy/EXPERIMENTS.md). With
VLASConfig.held_with_object only jaws an object stops count as holding: a push closes them
on nothing and goes on reading the object it pushes.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from vlas_description.ee_action import POS_SCALE_M

FAR_M = 0.1  # m: the place offset's second, unsaturated scale (clipped at 3 of them)
SERVO_GATE_INIT = -4.0  # softplus(-4) = 0.018: the servo prior starts almost off
SERVO_DIMS = 3  # x, y, z: the action dimensions the servo prior shapes
OVER_XY_M = 0.02  # m: a held object this near its release point (xy) is lowered onto it
RISEN_M = 0.02  # m: a held object this near the carry height goes across
NEAR_XY_M = 0.08  # m: a held object below the carry height this near it goes straight at it
LIFTED_Z = 0.08  # m, TCP: a held object this high is carried somewhere (a turn raises it 1.5 cm)
PEAK_TOKENS = 1  # tokens each way of the most attended one: the held peak's window (3 x 3)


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
        # the static view's cells (the top half of the stacked image): the place's range
        static = unit_coords(torch.tensor([[0.0, 0.0], [side // 2 - 1, side - 1]]), side)
        self.register_buffer("static_cells", static, persistent=False)

        self.place: TargetPlace | None = None
        self.fine = None  # fine_place.FinePlace: the place's x, y to the pixel (with a place)
        self.held_q: nn.Linear | None = None  # the query while the jaws are closed
        self.held_peak = False  # the held rows' cell: near the peak (peak_cell), not the mean
        self.held_not_grasped = False  # lifted rows' attention off the grasp's token (PlaceHold)
        self.held_fine = False  # lifted rows' x, y from the fine place, on an object
        self.approach_lock = 0.0  # tokens: open jaws' attention near its first peak (PlaceHold)

    def add_held_query(self) -> None:
        """The held pointer's query, a copy of the query: nothing changes until trained."""
        self.held_q = copy.deepcopy(self.q)

    def held(self, proprio: torch.Tensor) -> torch.Tensor:
        """(B,) bool: the rows whose jaws hold the object (the fine place's reading)."""
        return self.fine.holds(proprio)

    def query(self, state: torch.Tensor, proprio: torch.Tensor | None) -> torch.Tensor:
        """(B, width): the held query on rows whose jaws are closed, the query elsewhere."""
        q = self.q(state)
        if self.held_q is None or proprio is None:
            return q
        return torch.where(self.held(proprio)[:, None], self.held_q(state), q)

    def forward(self, state: torch.Tensor, tokens: torch.Tensor, proprio=None, pixels=None,
                hold=None, destination=None, objects=None):  # fmt: skip
        """Also the PlaceReading, or None without a place head (or proprio). `objects` (B, T),
        each token's share of objects less its share of the tray (VLASModel.object_shares),
        lets lifted rows that point at an object read its x, y to the pixel (held_fine)."""
        log_attn = self.attend(state, tokens, proprio)
        side = int(round(self.coords.shape[0] ** 0.5))
        if hold is not None and self.approach_lock > 0:
            log_attn = hold.near_first(log_attn, self.fine.jaws_open(proprio), side,
                                       self.approach_lock)  # fmt: skip
        if hold is not None and self.held_not_grasped and self.held_q is not None:
            held = self.held(proprio)
            lifted = carrying(held, self.place.tcp(proprio))
            log_attn = hold.off_grasped(log_attn, held, lifted, side)
        token, place = self.read(tokens, log_attn.exp(), proprio=proprio, pixels=pixels, hold=hold,
                                 destination=destination, objects=objects)  # fmt: skip
        return token, log_attn, place

    def attend(self, state: torch.Tensor, tokens: torch.Tensor, proprio=None) -> torch.Tensor:
        """(B, T) log attention of the prefix states over the vision tokens."""
        return key_scores(self.k(tokens), self.query(state, proprio)).float().log_softmax(-1)

    def look(self, tokens: torch.Tensor, attn: torch.Tensor, where: torch.Tensor | None = None):
        """What (B, T) attention over `tokens` points at: the (B, width) content, the (B, 2)
        cell (`where`, default the attention's expected cell) and that cell kept within the
        static view, as the place head reads it."""
        content = (attn.to(tokens.dtype)[..., None] * tokens).sum(1)
        where = (attn.float() @ self.coords if where is None else where).to(content.dtype)
        # attention leaking onto the gripper view (the arm hides the object) would make the
        # polynomial extrapolate: the place stays within the static view it was fitted on
        return content, where, where.float().clamp(self.static_cells[0], self.static_cells[1])

    def peak_cell(self, attn: torch.Tensor) -> torch.Tensor:
        """(B, T) attention -> (B, 2) its expected cell within PEAK_TOKENS of its most attended
        token of the static view. A destination (a tray) spans many tokens, and while the arm
        carries an object over it the part that shows shifts; attention over every token then
        put the read release point 11 cm (median) off the tray's centre in closed loop, the
        peak's window 5 cm (src/vlas_policy/EXPERIMENTS.md, *Held peak and release hold*)."""
        side = int(round(self.coords.shape[0] ** 0.5))
        static = attn.float().view(-1, side, side)[:, : side // 2]  # the static view's rows
        top = static.flatten(1).argmax(1)
        rows = torch.arange(side // 2, device=attn.device)[None, :, None]
        cols = torch.arange(side, device=attn.device)[None, None, :]
        near = ((rows - (top // side)[:, None, None]).abs() <= PEAK_TOKENS) & (
            (cols - (top % side)[:, None, None]).abs() <= PEAK_TOKENS
        )
        w = (static * near).flatten(1)
        w = w / w.sum(1, keepdim=True).clamp_min(1e-12)
        return w @ self.coords[: (side // 2) * side]

    def read(self, tokens: torch.Tensor, attn: torch.Tensor, where: torch.Tensor | None = None,
             proprio: torch.Tensor | None = None, pixels: torch.Tensor | None = None,
             hold=None, destination=None, objects=None):  # fmt: skip
        """The pointer token of (B, T) attention over `tokens` and the PlaceReading (or None);
        `where` (B, 2), the pointed (row, column) in unit coordinates, defaults to the
        attention's expected cell; `proprio` (B, P), normalized, gives the TCP; `pixels`
        (B, 3, S, S), the stacked image, lets a fine place refine the place's x, y, through
        `hold` (fine_place.PlaceHold) if given; `destination` (destination.DestinationReading)
        gives held rows the release point of the region it read; `objects` as in forward."""
        content, where, inside = self.look(tokens, attn, where)
        token = self.out(torch.cat([content, where], -1))
        if self.place is None or proprio is None:
            return token, None
        jaws_open = self.fine.jaws_open(proprio) if self.fine is not None else None
        tcp = self.place.tcp(proprio)
        fine = None
        if jaws_open is not None and pixels is not None:
            xy = self.fine(pixels, attn, content)[0]
            if self.fine.height is not None:
                xy = torch.cat([xy, self.fine.grasp_z(content)], 1)
            if hold is not None:
                xy = hold(xy, tcp, jaws_open)
            fine = xy, jaws_open
        held = self.fine.holds(proprio, jaws_open) if self.held_q is not None else None
        if held is not None and hold is not None:
            hold.note_held(held, carrying(held, tcp), tcp)
        if held is not None and self.held_peak:
            inside = torch.where(held[:, None], self.peak_cell(attn).to(inside), inside)
        held_fine = goal = None
        if fine is not None and held is not None and self.held_fine and objects is not None:
            use = carrying(held, tcp) & on_object(attn, objects)
            xy = fine[0][:, :2]
            held_fine = (xy if hold is None else hold.held_xy(xy, held, use)), use
        if (fine is not None and held is not None and hold is not None and objects is not None
                and destination is not None and destination.goal is not None):  # fmt: skip
            goal = hold.goal_xy(lambda: self.goal_reading(destination, tokens, pixels, objects))
        embedding, reading = self.place(content, inside, proprio, fine, held, destination, hold,
                                        held_fine, goal)  # fmt: skip
        return token + embedding, reading

    def goal_reading(self, destination, tokens: torch.Tensor, pixels: torch.Tensor,
                     objects: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
        """A DestinationReading's goal queries (destination.GoalQuery) over (B, T, width)
        vision tokens -> the fine place's (B, 2) x, y over their attention and (B,) bool
        whether the instruction names an object to put the held one on and the attention
        lies on objects more than on the tray (`objects`, as in forward)."""
        attn = key_scores(self.k(tokens), destination.goal.to(tokens.dtype)).float().softmax(-1)
        named = destination.goal_named.to(attn.device)
        xy = self.fine(pixels, attn, self.look(tokens, attn)[0])[0][:, :2]
        return xy, named & on_object(attn, objects)


@dataclass
class PlaceReading:
    place: torch.Tensor  # (B, 3) m, base_link: where the pointed object is grasped
    offset: torch.Tensor  # (B, 3) the TCP's offset to it in action units (m / POS_SCALE_M)
    servo: torch.Tensor  # (B, 3) the offset the servo prior steps along (action units)
    carried: torch.Tensor | None = None  # (B,) bool: held and lifted (None: no held rows read)


def key_scores(keys: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """(B, T, width) keys and (B, width) queries -> (B, T) scaled dot-product scores."""
    return (keys * query[:, None]).sum(-1) / keys.shape[-1] ** 0.5


def put_place(place: torch.Tensor, xy: torch.Tensor, use: torch.Tensor) -> torch.Tensor:
    """(B, 3) `place` with its first k columns (x, y; or x, y, z) set to (B, k) `xy` on the
    (B,) `use` rows."""
    k = xy.shape[1]
    return torch.cat([torch.where(use[:, None], xy.float(), place[:, :k]), place[:, k:]], 1)


def off_region(xy_use: tuple[torch.Tensor, torch.Tensor], destination):
    """(xy, use) with `use` off where the destination reading (or None) read a region."""
    xy, use = xy_use
    return xy, use if destination is None else use & ~destination.region.to(use.device)


def on_object(attn: torch.Tensor, objects: torch.Tensor) -> torch.Tensor:
    """(B,) bool: (B, T) attention lies on objects more than on the tray (`objects`, each
    token's share of objects less its share of the tray)."""
    return (attn.float() * objects.float()).sum(-1) > 0


def carrying(held: torch.Tensor, tcp: torch.Tensor) -> torch.Tensor:
    """(B,) bool: the `held` rows whose (B, 3) TCP (m) is up at LIFTED_Z or more."""
    return held & (tcp[:, 2] >= LIFTED_Z)


def carry_waypoint(place: torch.Tensor, tcp: torch.Tensor, carry_z: float) -> torch.Tensor:
    """(B, 3) where a held object's TCP goes next on its way to the release point `place`:
    straight up to `carry_z` while far from it (xy), then across at that height, then down
    onto it, as a carry clears the other objects (the expert's lift, carry and lower). Below
    the carry height and within NEAR_XY_M it goes straight at it: the reading moves as the
    arm comes down (the view changes), and must not send a lowered object back up."""
    d_xy = (place[:, :2] - tcp[:, :2]).norm(dim=1)
    low = tcp[:, 2] < carry_z - RISEN_M
    straight = (d_xy <= OVER_XY_M) | (low & (d_xy <= NEAR_XY_M))
    z = torch.full_like(tcp[:, 2], carry_z)
    up = torch.stack([tcp[:, 0], tcp[:, 1], z], 1)
    across = torch.stack([place[:, 0], place[:, 1], z], 1)
    way = torch.where(low[:, None], up, across)
    return torch.where(straight[:, None], place, way)


class TargetPlace(nn.Module):
    """(B, width) pointed content, (B, 2) pointed cell, (B, P) normalized proprio -> (B, width)
    embedding of the TCP's offset to the target and (B, 3) the target's place (m, base_link).

    The place is a cubic polynomial of the pointed cell (the static camera's fixed map from
    image to table, `calibrate`d by least squares on the demonstrations before training:
    a hand-eye calibration from data) plus a correction from the pointed content (the
    object's height, say) that starts at zero; both are then trained. The TCP is read back
    from the normalized proprio (its mean and std are buffers saved with the weights); the
    offset enters as [clip(d / 0.02 m, +-1), clip(d / 0.1 m, +-3)]: the first is the
    expert's saturated step toward the place (ee_action.POS_SCALE_M), the second tells how
    far. The embedding starts at zero, so a trained policy is unchanged until it learns to
    read it.

    With `servo` the offset is also a prior on the x, y, z action tokens (`prior`): the
    expert steps toward its waypoint by clip(d / 0.02 m, +-1) per step, so a bin far from the
    offset that is left (after the chunk's earlier steps) is penalized by its squared
    distance to it, times a gate the LLM's state at that token sets (softplus, starting near
    zero): where the servo is the expert's move (the approach, the descent, holding still
    over the object) the gate learns to open, where it is not (carrying to a tray) to stay
    shut. Read through the added embedding alone, the policy drove past the place it had
    read (src/vlas_policy/EXPERIMENTS.md)."""

    def __init__(self, width: int, tcp_at: int, tcp_mean, tcp_std, servo: bool = False):
        super().__init__()
        self.gate = None
        self.carry_z = 0.0  # m: the held rows' carry height (0: servo straight at the place)
        self.held_calib: nn.Linear | None = None  # the held rows' place (add_held_place)
        if servo:
            self.add_gate(width)
        self.calib = nn.Linear(len(POLY_POWERS), 3)
        self.correct = nn.Linear(width, 3)
        self.embed = nn.Linear(6, width)
        for layer in (self.correct, self.embed):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)
        self.register_buffer("tcp_at", torch.tensor(int(tcp_at)))
        self.register_buffer("tcp_mean", torch.as_tensor(tcp_mean, dtype=torch.float32))
        self.register_buffer("tcp_std", torch.as_tensor(tcp_std, dtype=torch.float32))

    def add_gate(self, width: int) -> None:
        """The servo prior's gate, nearly shut (SERVO_GATE_INIT)."""
        self.gate = nn.Linear(width, 1)
        nn.init.zeros_(self.gate.weight)
        nn.init.constant_(self.gate.bias, SERVO_GATE_INIT)

    def add_held_place(self, width: int) -> None:
        """The held rows' own place map, from the pointed cell's monomials and the pointed
        content (`held_features`), fitted by least squares (`calibrate_held`). The release
        point is the TCP over the destination, up to 0.14 m above the table: read through
        the map fitted to grasps at table height, it was 0.17 m off on held-out held steps
        even with the label itself as the attention (train/held_place.py)."""
        self.held_calib = nn.Linear(len(POLY_POWERS) + width, 3)
        nn.init.zeros_(self.held_calib.weight)
        nn.init.zeros_(self.held_calib.bias)

    @staticmethod
    def held_features(content: torch.Tensor, where: torch.Tensor) -> torch.Tensor:
        """(B, 9 + width): what the held place map reads."""
        return torch.cat([poly(where.float()), content.float()], 1)

    @torch.no_grad()
    def calibrate_held(self, content: torch.Tensor, where: torch.Tensor, place: torch.Tensor,
                       ridge: float = 1e-2) -> float:  # fmt: skip
        """Ridge least squares of the held place map on (N, width) contents, (N, 2) cells and
        their (N, 3) release points (m); returns the fit's mean distance error (m)."""
        fit = ridge_fit(self.held_calib, self.held_features(content, where), place, ridge)
        return float((fit - place.double()).norm(dim=1).mean())

    def tcp(self, proprio: torch.Tensor) -> torch.Tensor:
        """(B, 3) the TCP position (m) in the normalized proprio."""
        at = int(self.tcp_at)
        return proprio[:, at : at + 3].float() * self.tcp_std + self.tcp_mean

    @torch.no_grad()
    def calibrate(self, where: torch.Tensor, place: torch.Tensor) -> float:
        """Least-squares fit of the polynomial to (N, 2) cells and their (N, 3) places (m);
        returns the fit's mean distance error (m)."""
        feats = poly(where.float())
        ones = torch.cat([feats, torch.ones(len(feats), 1)], 1)
        w = torch.linalg.lstsq(ones.double(), place.double()).solution.float()
        self.calib.weight.copy_(w[:-1].T)
        self.calib.bias.copy_(w[-1])
        return float((ones @ w - place).norm(dim=1).mean())

    def grasp_map(self, content: torch.Tensor, where: torch.Tensor) -> torch.Tensor:
        """(B, 3) the place (m) of (B, width) pointed contents at (B, 2) cells, through the map
        fitted to grasps at table height: what every row reads before the fine place, the held
        place map or a destination replaces it."""
        return self.calib(poly(where.float())) + self.correct(content.float())

    def forward(self, content: torch.Tensor, where: torch.Tensor, proprio: torch.Tensor,
                fine: tuple[torch.Tensor, torch.Tensor] | None = None,
                held: torch.Tensor | None = None, destination=None, hold=None,
                held_fine=None, goal=None):  # fmt: skip
        """`fine`, a fine place's (B, 2) x, y (fine_place.py; (B, 3) with its grasp height)
        and (B,) where to use it, replaces the place's x, y (and z) there; `held` (B,) bool,
        the rows whose jaws are closed, read the held place map (with one) and servo along
        `carry_waypoint` (with carry_z); on those, a `destination` that read a region puts
        the place at that region's, `held_fine`, the fine place's (B, 2) x, y over the held
        attention and (B,) where it points at an object, puts the place's x, y there where no
        region was read, and `hold` (fine_place.PlaceHold) holds the release point near it;
        `goal`, the goal query's (B, 2) x, y and (B,) where to use it (PlaceHold.goal_xy),
        then puts the place's x, y there where no region was read."""
        with torch.autocast(where.device.type, enabled=False):  # millimetres matter here
            place = self.grasp_map(content, where)
            if held is not None and self.held_calib is not None:
                mapped = self.held_calib(self.held_features(content, where))
                place = torch.where(held[:, None], mapped, place)
            if held is not None and destination is not None:
                to_region = held & destination.region.to(held.device)
                place = torch.where(to_region[:, None], destination.place.to(place), place)
            if held_fine is not None:
                place = put_place(place, *off_region(held_fine, destination))
            if fine is not None:
                place = put_place(place, *fine)
            tcp = self.tcp(proprio.to(place.device))
            if held is not None and hold is not None:
                place = hold.release_point(place, tcp, held)
            if goal is not None:
                place = put_place(place, *off_region(goal, destination))
            d = place - tcp
            servo = d
            if held is not None and self.carry_z > 0:  # the jaws closed: carry, then lower
                way = carry_waypoint(place, tcp, self.carry_z)
                servo = torch.where(held[:, None], way - tcp, d)
        feat = torch.cat([(d / POS_SCALE_M).clamp(-1, 1), (d / FAR_M).clamp(-3, 3)], -1)
        carried = None if held is None else carrying(held, tcp)
        reading = PlaceReading(place, d / POS_SCALE_M, servo / POS_SCALE_M, carried)
        return self.embed(feat.to(content.dtype)), reading

    def prior(self, hidden: torch.Tensor, left: torch.Tensor, values: torch.Tensor,
              boost: float = 0.0):  # fmt: skip
        """(N, width) LLM states predicting x/y/z action tokens, (N,) the offset left on that
        axis (action units), (V,) the action ids' values -> (N, V) logit prior; `boost` is
        added to the gate's bias (VLASConfig.held_gate, on rows that carry an object)."""
        gate = F.softplus(self.gate(hidden).float() + boost)
        return -gate * (values[None] - left.clamp(-1, 1)[:, None]) ** 2


@torch.no_grad()
def ridge_fit(layer: nn.Linear, x: torch.Tensor, y: torch.Tensor, ridge: float) -> torch.Tensor:
    """Set `layer` to the ridge least squares of (N, out) `y` on (N, in) `x`, `ridge` per row
    (the intercept not shrunk); returns the fit's (N, out) values, float64."""
    x = torch.cat([x.double(), torch.ones(len(x), 1, dtype=torch.float64)], 1)
    reg = ridge * len(x) * torch.eye(x.shape[1], dtype=x.dtype)
    reg[-1, -1] = 0.0
    w = torch.linalg.solve(x.T @ x + reg, x.T @ y.double())
    layer.weight.copy_(w[:-1].T.float())
    layer.bias.copy_(w[-1].float())
    return x @ w


POLY_POWERS = [(i, j) for i in range(4) for j in range(4 - i) if i + j > 0]  # cubic, no constant


def poly(where: torch.Tensor) -> torch.Tensor:
    """(B, 2) (row, column) -> (B, 9) their monomials up to degree 3."""
    return torch.stack([where[:, 0] ** i * where[:, 1] ** j for i, j in POLY_POWERS], -1)
