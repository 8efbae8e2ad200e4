"""The VLAS network: speech and vision projectors into a Llama decoder that emits action tokens.

Prompt order (one sequence; see processor.py for the exact text markers):

    <s> instruction: [speech tokens | instruction text] knowledge: [retrieved text]   <- prefix
    observation: [16 vision tokens] ([1 pointer token]) [1 proprio token] action:      <- suffix
    -> 7*r action tokens, then one status token (<go> continue, <stop> task done)

The per-instruction part comes first, so its KV cache is computed once per instruction and
reused for every chunk (`prefill` then `decode_chunk`, which only reads it); only the suffix
and the 7*r+1 generated tokens run per chunk.

Speech: frozen Whisper states (T, D) are regrouped 5 along time -> (T/5, 5D) and go through
a 2-layer GELU MLP. Vision: see vision.py. Proprioception: joint positions through a linear
layer into one token. The status token is the learned stop: it is trained to be <stop> on
the chunk in which the demonstration ends. With `goal_weight` > 0 a linear goal head on the
hidden state at "action:" is trained beside the tokens (see VLASConfig.goal_weight). With
`pointer_weight` > 0 the target pointer (pointer.py) adds its token after the vision tokens;
with `place_weight` > 0 it also reads where its object is (TargetPlace), and with
`place_servo` the TCP's offset to that place is a gated prior on the x, y, z action tokens;
with `held_pointer` it reads, while the jaws are closed, where the held object goes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import takewhile

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.rnn import pad_sequence
from transformers import DynamicCache, LlamaConfig, LlamaForCausalLM

from vlas_policy.action_tokens import action_token_range, decode
from vlas_policy.model.config import VLASConfig
from vlas_policy.model.destination import TRAY, DestinationHead, DestinationReading, GoalQuery
from vlas_policy.model.destination import features as destination_features
from vlas_policy.model.drop_spot import DropSpot
from vlas_policy.model.fine_place import FinePlace, PlaceHold
from vlas_policy.model.llama_step import LlamaStepper
from vlas_policy.model.pointer import (
    SERVO_DIMS,
    PlaceReading,
    TargetPlace,
    TargetPointer,
    put_place,
)
from vlas_policy.model.vision import VisionTower

IGNORE = -100
GOAL_SCALE = 0.1  # m: goal offsets are regressed in tenths of a metre
CLASS_NAME_TOKENS = 4  # text ids kept per pixel class name ("red block": 2 here)
DRAFT_TOKENS = 7  # guessed action tokens verified per decoding forward (one step)
GRIP_AXIS = 6  # the gripper's action dimension (> 0 open, <= 0 close: ee_action.gripper_open)
TOUCHDOWN_Z = 0.01  # m: a carried object's TCP this little above its release point is down
# m: and this far across from where the jaws took it; a lift or a turn, which read their
# release point near the pick, was let go there (src/vlas_policy/EXPERIMENTS.md)
TOUCHDOWN_AWAY_M = 0.05
# m: and this far below the highest the TCP was since: a lift carried across as it rose was
# let go on the way up (EXPERIMENTS.md); the demonstrations lower from 0.16 m to 0.07 or less
TOUCHDOWN_LOWERED_M = 0.03


class SpeechProjector(nn.Module):
    """(T, D) encoder states -> (T/k, width): regroup k frames, then Linear-GELU-Linear."""

    def __init__(self, in_dim: int, reduction: int, width: int):
        super().__init__()
        self.k = reduction
        self.mlp = nn.Sequential(
            nn.Linear(in_dim * reduction, width), nn.GELU(), nn.Linear(width, width)
        )

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        t = states.shape[0] - states.shape[0] % self.k
        x = states[:t].reshape(t // self.k, -1)  # (T/k, k*D)
        return self.mlp(x)


@dataclass
class Part:
    """One piece of a prompt: kind is 'text' (ids), 'speech' ((T, D) states), 'image' or
    'proprio' (an index into the batch's pixel / proprio tensors)."""

    kind: str
    value: object


@dataclass
class Batch:
    """Prompts and targets of B examples, with the stacked images and proprio they point to."""

    prompts: list[list[Part]]
    targets: list[list[int]]
    pixels: torch.Tensor | None  # (N_img, 3, S, S)
    proprio: torch.Tensor | None  # (N_prop, P)
    goal: torch.Tensor | None = None  # (B, 3) m: TCP -> next gripper event; NaN rows: none
    pointer: torch.Tensor | None = None  # (B, T) target object's share per vision token; 0: none
    place: torch.Tensor | None = None  # (B, 3) m: where the target is grasped; NaN rows: none


@dataclass
class TeacherForced:
    """VLASModel.teacher_forced's outputs for one batch."""

    logits: torch.Tensor  # (n_targets, V) the target tokens' logits, the servo prior added
    gold: torch.Tensor  # (n_targets,) the target ids
    hidden: torch.Tensor  # (B, n, width) the LLM's last hidden states, right-padded
    last: list[int]  # per prompt, its last position
    log_attn: torch.Tensor | None  # (B, T) the pointer's log attention, or None
    reading: PlaceReading | None  # the place head's reading, or None


def has_pointer(parts: list[Part]) -> bool:
    """Whether a prompt has the target pointer's token (the robot prompts of pointer models)."""
    return any(p.kind == "pointer" for p in parts)


# VLASConfig's inference settings that TargetPointer acts on, each an attribute of it too
POINTER_SETTINGS = ("held_peak", "held_not_grasped", "held_fine", "approach_lock")


class VLASModel(nn.Module):
    def __init__(self, cfg: VLASConfig, pretrained: bool = True):
        """`pretrained`: load the weights of parts that name a `path` (False when a VLAS
        checkpoint's own weights will be loaded next: only the architecture is read)."""
        super().__init__()
        self.cfg = cfg
        if cfg.llm.path:
            if pretrained:
                self.llm = LlamaForCausalLM.from_pretrained(cfg.llm.path)
            else:
                self.llm = LlamaForCausalLM(LlamaConfig.from_pretrained(cfg.llm.path))
            lc = self.llm.config
            cfg.vocab_size, cfg.llm.hidden_size = lc.vocab_size, lc.hidden_size
            cfg.llm.num_layers, cfg.llm.num_heads = lc.num_hidden_layers, lc.num_attention_heads
        else:
            self.llm = LlamaForCausalLM(
                LlamaConfig(
                    vocab_size=cfg.vocab_size,
                    hidden_size=cfg.llm.hidden_size,
                    num_hidden_layers=cfg.llm.num_layers,
                    num_attention_heads=cfg.llm.num_heads,
                    num_key_value_heads=cfg.llm.num_heads,
                    intermediate_size=cfg.llm.intermediate_size,
                    max_position_embeddings=cfg.llm.max_positions,
                    tie_word_embeddings=False,
                )
            )
        width = cfg.llm.hidden_size
        self.speech_projector = SpeechProjector(cfg.speech.hidden_size, cfg.speech.reduction, width)
        self.vision = VisionTower(cfg.vision, width, pretrained)
        self.proprio_projector = nn.Linear(cfg.proprio_dim, width)
        self.goal_head = nn.Linear(width, 3) if cfg.goal_weight > 0 else None
        self.pointer = None
        if cfg.pointer_weight > 0:
            self.enable_pointer(cfg.pointer_weight)
        self.action_lo, self.action_hi = action_token_range(cfg.vocab_size)
        ids = np.arange(self.action_lo, self.action_hi + 1)
        values = torch.as_tensor(decode(ids, cfg.vocab_size), dtype=torch.float32)
        self.register_buffer("action_values", values, persistent=False)  # per action id
        if cfg.place_weight > 0:  # the TCP statistics come with the weights
            self.enable_place(cfg.place_weight, [0.0] * 3, [1.0] * 3, cfg.place_servo)
        if cfg.fine_place:
            self.enable_fine_place()
        if cfg.grasp_height:
            self.enable_grasp_height()
        if cfg.held_pointer:
            self.enable_held_pointer()
        if cfg.held_place:
            self.enable_held_place()
        if cfg.held_with_object:
            self.enable_held_with_object()
        if cfg.carry_height:
            self.set_carry_height(cfg.carry_height)
        for name in POINTER_SETTINGS:
            if getattr(cfg, name):
                self._set_pointer_setting(name, getattr(cfg, name))
        self.destination = self.goal_query = self.drop_spot = None
        if cfg.destination_regions:
            self.enable_destination(cfg.destination_regions)
        if cfg.goal_query:
            self.enable_goal_query()
        if cfg.drop_spot:
            self.enable_drop_spot()
        n_cls = len(cfg.vision.pixel_classes or ())
        # the text ids of each pixel class name (-1: padding), set by set_pixel_classes;
        # saved only by grounded models (older checkpoints have none)
        ids = torch.full((n_cls, CLASS_NAME_TOKENS), -1)
        self.register_buffer("class_ids", ids, persistent=n_cls > 0)

    @property
    def device(self) -> torch.device:
        return self.proprio_projector.weight.device

    # ---- embedding -------------------------------------------------------------------
    def embed_parts(self, parts: list[Part], img: torch.Tensor | None, prop: torch.Tensor | None,
                    ptr: torch.Tensor | None = None):  # fmt: skip
        """Prompt parts -> (n, width); img/prop/ptr are this batch's projected tokens. The
        pointer token is also added to every later position (see TargetPointer)."""
        table = self.llm.get_input_embeddings()
        out, cond = [], None
        for p in parts:
            if p.kind == "text":
                out.append(table(torch.as_tensor(p.value, dtype=torch.long, device=self.device)))
            elif p.kind == "speech":
                states = torch.as_tensor(p.value, dtype=torch.float32, device=self.device)
                out.append(self.speech_projector(states))
            elif p.kind == "image":
                out.append(img[p.value])
            elif p.kind == "proprio":
                out.append(prop[p.value][None])
            elif p.kind == "pointer":
                out.append(ptr[p.value][None])
                cond = ptr[p.value]
                continue
            else:
                raise ValueError(f"unknown prompt part kind {p.kind!r}")
            if cond is not None:
                out[-1] = out[-1] + cond
        return torch.cat(out, dim=0)

    @staticmethod
    def _pointer_of(parts: list[Part], ptr: torch.Tensor | None) -> torch.Tensor | int:
        """The pointer token a prompt's targets (or generated tokens) get added, or 0."""
        at = next((p.value for p in parts if p.kind == "pointer"), None)
        return 0 if at is None or ptr is None else ptr[at]

    def set_pixel_classes(self, names: list[str], tok) -> None:
        """Ground the tower on `names` (VisionConfig.pixel_classes): a new class head, and
        the names' text ids for their word embeddings. The first class is the background:
        it adds no words."""
        ids = torch.full((len(names), CLASS_NAME_TOKENS), -1)
        for i, name in enumerate(names[1:], start=1):
            enc = tok.encode(name)[:CLASS_NAME_TOKENS]
            ids[i, : len(enc)] = torch.as_tensor(enc)
        self.vision.add_class_head(names)
        self.vision.class_head.to(self.device)
        self.register_buffer("class_ids", ids.to(self.device), persistent=True)

    def class_words(self) -> torch.Tensor | None:
        """(n_classes, width): the mean word embedding of each pixel class name."""
        if self.vision.class_head is None:
            return None
        valid = (self.class_ids >= 0).unsqueeze(-1)
        emb = self.llm.get_input_embeddings()(self.class_ids.clamp(min=0)) * valid
        return emb.sum(1) / valid.sum(1).clamp(min=1)

    def instruction_query(self, prompts: list[list[Part]]) -> torch.Tensor | None:
        """(B, width) per prompt the mean embedding of its parts before the image (the
        instruction gate's query), or None without the gate."""
        if not self.cfg.vision.instruction_gate:
            return None
        rows = []
        for parts in prompts:
            head = list(takewhile(lambda p: p.kind not in ("image", "proprio"), parts))
            rows.append(self.embed_parts(head, None, None).mean(0))
        return torch.stack(rows)

    def _modal_tokens(self, pixels, proprio, query=None):
        """The image tokens, the proprio token and, with held_fine or the goal query, each image
        token's share of objects less its share of the tray (object_shares; else None), from
        the one pass of the vision tower."""
        img = objects = None
        shares = self.cfg.held_fine or self.cfg.goal_query
        if pixels is not None:
            img = self.vision(pixels.to(self.device), self.class_words(), query, shares=shares)
            if shares:
                img, objects = img[0], self.object_shares(img[1])
        prop = self.proprio_projector(proprio.to(self.device)) if proprio is not None else None
        return img, prop, objects

    def enable_pointer(self, weight: float) -> None:
        """Add the target pointer (to a model trained without one) or reweight it; weight 0
        drops it. The processor's suffix follows the config."""
        self.cfg.pointer_weight = weight
        if weight <= 0:
            self.pointer = None
        elif self.pointer is None:
            side = self.cfg.vision.token_side
            self.pointer = TargetPointer(self.cfg.llm.hidden_size, side).to(self.device)

    def enable_place(self, weight: float, tcp_mean, tcp_std, servo: bool = False) -> bool:
        """Add the pointer's place head (TargetPlace; the TCP position's proprio mean and std,
        m, are used only by a new head) and its servo prior, reweight it, or drop it (weight
        0). A servo prior once added stays. True when a new head was made (to calibrate)."""
        self.cfg.place_weight = weight
        if weight <= 0:
            self.cfg.place_servo = False
            if self.pointer is not None:
                self.pointer.place = None
            return False
        self.cfg.place_servo = self.cfg.place_servo or servo
        self.cfg.__post_init__()  # the pointer and the TCP it needs
        width, fresh = self.cfg.llm.hidden_size, self.pointer.place is None
        if fresh:
            at = len(self.cfg.proprio_joints)
            self.pointer.place = TargetPlace(width, at, tcp_mean, tcp_std, self.cfg.place_servo)
        elif self.cfg.place_servo and self.pointer.place.gate is None:
            self.pointer.place.add_gate(width)
        self.pointer.place.to(self.device)
        return fresh

    def enable_fine_place(self, grip_at: int = 0, open_above: float = 0.0) -> bool:
        """Add the fine place (fine_place.py) to the place head, the jaws read from proprio
        entry `grip_at` (open above the normalized value `open_above`; a loaded checkpoint
        brings its own); True when a new one was made (to train and calibrate)."""
        self.cfg.fine_place = True
        self.cfg.__post_init__()  # the place head it refines
        if self.pointer.fine is not None:
            return False
        v = self.cfg.vision
        self.pointer.fine = FinePlace(self.cfg.llm.hidden_size, v.image_size, v.token_side,
                                      grip_at, open_above)  # fmt: skip
        self.pointer.fine.to(self.device)
        return True

    def enable_grasp_height(self) -> bool:
        """Add the fine place's grasp height (FinePlace.add_height); True when a new one was
        made (to calibrate)."""
        self.cfg.grasp_height = True
        self.cfg.__post_init__()
        if self.pointer.fine.height is not None:
            return False
        self.pointer.fine.add_height(self.cfg.llm.hidden_size)
        self.pointer.fine.height.to(self.device)
        return True

    def enable_held_pointer(self) -> bool:
        """Add the held pointer's query (TargetPointer.add_held_query; needs the fine place,
        which reads the jaws); True when a new one was made."""
        self.cfg.held_pointer = True
        self.cfg.__post_init__()
        if self.pointer.held_q is not None:
            return False
        self.pointer.add_held_query()
        return True

    def enable_held_place(self) -> bool:
        """Add the held place map (TargetPlace.add_held_place; needs the held pointer); True
        when a new one was made (to calibrate)."""
        self.cfg.held_place = True
        self.cfg.__post_init__()
        place = self.pointer.place
        if place.held_calib is not None:
            return False
        place.add_held_place(self.cfg.llm.hidden_size)
        place.held_calib.to(self.device)
        return True

    def enable_destination(self, regions: list[str]) -> None:
        """Add the destination reading (model/destination.py) for `regions`, untrained; a drop
        spot trained for other classes goes (its queries are the old classes')."""
        if self.drop_spot is not None and list(regions) != self.cfg.destination_regions:
            self.drop_spot, self.cfg.drop_spot = None, False
        self.cfg.destination_regions = list(regions)
        self.cfg.__post_init__()
        self.destination = DestinationHead(self.cfg.llm.hidden_size, len(regions)).to(self.device)

    def enable_goal_query(self) -> None:
        """Add the goal query (destination.GoalQuery), untrained: it starts as the held query.
        ValueError without the destination reading or the pixel classes."""
        self._switch_on("goal_query")
        self.goal_query = GoalQuery(self.cfg.llm.hidden_size).to(self.device)

    def _switch_on(self, name: str) -> None:
        """Set the config's flag `name` and check the config; a ValueError leaves it off."""
        setattr(self.cfg, name, True)
        try:
            self.cfg.__post_init__()
        except ValueError:
            setattr(self.cfg, name, False)
            raise

    def enable_drop_spot(self) -> bool:
        """Add the drop spot (model/drop_spot.py), untrained, with the fine place's pixel map;
        True when a new one was made. ValueError without the destination or the fine place."""
        self._switch_on("drop_spot")
        if self.drop_spot is not None:
            return False
        n, size = len(self.cfg.destination_regions), self.cfg.vision.image_size
        self.drop_spot = DropSpot(n, size).to(self.device)
        self.drop_spot.copy_map(self.pointer.fine.calib)
        return True

    @property
    def reads_tray(self) -> bool:
        """The tray is a destination: the reading has its class (destination.TRAY) and the
        drop spot finds it; its one place says the release height only."""
        return TRAY in self.cfg.destination_regions and self.drop_spot is not None

    def destination_reading(self, logits: torch.Tensor) -> DestinationReading:
        """The destination head's reading of (B, classes + 1) logits, with the margin; a tray
        read where the model does not read it (`reads_tray`) is none."""
        dest = self.destination.reading(logits, self.cfg.destination_margin)
        if TRAY in self.cfg.destination_regions and not self.reads_tray:
            dest.region &= dest.index != self.cfg.destination_regions.index(TRAY)
        return dest

    def spotted(self, destination: DestinationReading | None, pixels: torch.Tensor, hold=None):
        """`destination` with the drop spot's x, y over (B, 3, S, S) `pixels` on the rows that
        read a region (as it is without the head, such rows or a reading); `hold`
        (fine_place.PlaceHold) keeps the reading of its first frame."""
        if destination is None or self.drop_spot is None or not bool(destination.region.any()):
            return destination

        def read():
            index = destination.index.clamp(max=len(self.cfg.destination_regions) - 1)
            return self.drop_spot(pixels.to(self.device), index.to(self.device))[0]

        xy = read() if hold is None else hold.drop_xy(read)
        place = put_place(destination.place, xy, destination.region.to(xy.device))
        return replace(destination, place=place)

    def point(self, state, tokens, proprio, pixels, hold=None, destination=None, objects=None):
        """The target pointer's forward (TargetPointer.forward) with the destination's release
        point at the drop spot over `pixels` (`spotted`)."""
        destination = self.spotted(destination, pixels, hold)
        return self.pointer(state, tokens, proprio, pixels, hold, destination, objects)

    def goal_queries(self, feats: torch.Tensor, mask: torch.Tensor, last: torch.Tensor):
        """(B, width) the goal query of prefixes with (B, T, 2 width) features, (B, T) mask
        and (B, width) last hidden states, and (B,) the logit that they name an object to put
        the held one on."""
        delta, named = self.goal_query(feats, mask)
        return self.pointer.held_q(last) + delta, named

    def prefix_features(self, prefixes: list[list[Part]]) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T, 2 width) destination.features of each prefix position, and the (B, T) mask:
        what the destination head reads (batched, for its training)."""
        x, mask = self._padded([self.embed_parts(p, None, None) for p in prefixes])
        out = self.llm.model(inputs_embeds=x, attention_mask=mask)
        return destination_features(x, out.last_hidden_state), mask.bool()

    def enable_held_with_object(self, empty_below: float = 0.0) -> None:
        """Count only jaws stopped by an object as holding (VLASConfig.held_with_object):
        closed jaws above the normalized opening `empty_below` (a loaded checkpoint brings
        its own; train/fine_place.jaws_reading gives it)."""
        self.cfg.held_with_object = True
        self.cfg.__post_init__()
        self.pointer.fine.set_empty_below(empty_below)

    @torch.no_grad()
    def set_servo_gate_bias(self, bias: float) -> float:
        """Open (or shut) the servo prior by its gate's bias (the gate is softplus(w.h +
        bias)); returns the bias it had. ValueError without a servo prior."""
        gate = self.pointer.place.gate if self.cfg.place_servo else None
        if gate is None:
            raise ValueError("the checkpoint has no servo prior (place_servo)")
        before = float(gate.bias)
        gate.bias.fill_(bias)
        return before

    def _set_setting(self, name: str, value):
        """Set the config's inference setting `name` to `value` if the config still checks
        (else the ValueError, the setting left as it was); returns the value it had."""
        before = getattr(self.cfg, name)
        setattr(self.cfg, name, value)
        try:
            self.cfg.__post_init__()
        except ValueError:
            setattr(self.cfg, name, before)
            raise
        return before

    def set_carry_height(self, height: float) -> float:
        """The held rows' carry height for the servo (VLASConfig.carry_height; 0: none);
        returns the height it had. ValueError without the held pointer and servo prior."""
        before = self._set_setting("carry_height", float(height))
        self.pointer.place.carry_z = float(height)
        return before

    def set_approach_lock(self, width: float) -> float:
        """Keep the open jaws' pointer attention near the token it peaked on first, a
        Gaussian of `width` tokens (VLASConfig.approach_lock; 0: off); returns the width it
        had. ValueError without the fine place. Acts at inference, through
        fine_place.PlaceHold."""
        return self._set_pointer_setting("approach_lock", width)

    def _set_pointer_setting(self, name: str, value):
        """Set the inference setting `name` (one of POINTER_SETTINGS) in the config and on the
        pointer that acts on it, as the config's type (a switch or a width); returns the
        setting it had."""
        value = type(VLASConfig.__dataclass_fields__[name].default)(value)
        before = self._set_setting(name, value)
        setattr(self.pointer, name, value)
        return before

    def set_held_peak(self, on: bool) -> bool:
        """Read the held rows' place near the attention's peak (VLASConfig.held_peak); returns
        the setting it had. ValueError without the held pointer."""
        return self._set_pointer_setting("held_peak", on)

    def set_held_not_grasped(self, on: bool) -> bool:
        """Leave the grasp's tokens out of the attention of rows that hold an object lifted
        (VLASConfig.held_not_grasped); returns the setting it had. ValueError without the held
        pointer. Acts at inference, through fine_place.PlaceHold."""
        return self._set_pointer_setting("held_not_grasped", on)

    def set_held_fine(self, on: bool) -> bool:
        """Read the release x, y of rows that hold an object lifted to the pixel where they
        point at an object (VLASConfig.held_fine); returns the setting it had. ValueError
        without the held pointer or the pixel classes."""
        return self._set_pointer_setting("held_fine", on)

    def object_shares(self, shares: torch.Tensor) -> torch.Tensor:
        """(B, T, n_classes) each vision token's share of each pixel class, as the class head
        reads it -> (B, T) its share of objects (blocks, cups) less its share of the tray: what
        held_fine tells a block to stack on from the tray by."""
        names = self.cfg.vision.pixel_classes
        objects = [i for i, name in enumerate(names) if name not in ("other", "tray")]
        return shares[..., objects].sum(-1) - shares[..., names.index("tray")]

    def set_grasp_retry(self, on: bool) -> bool:
        """Open jaws that missed their grasp (VLASConfig.grasp_retry); returns the setting it
        had. ValueError without the TCP in the proprio. A policy's next instruction checks
        its grasps so (VLASPolicy.reset)."""
        return self._set_setting("grasp_retry", bool(on))

    def set_turn_release(self, limit: float) -> float:
        """Open jaws that turned their object `limit` rad (VLASConfig.turn_release; 0: never);
        returns the limit it had. ValueError without the TCP in the proprio. A policy's next
        instruction checks its turns so (VLASPolicy.reset)."""
        return self._set_setting("turn_release", float(limit))

    def set_stall_temperature(self, temperature: float) -> float:
        """Sample the chunks begun with the arm standing still at `temperature`
        (VLASConfig.stall_temperature; 0: never); returns the one it had. ValueError without
        the TCP in the proprio. A policy's next instruction watches for stalls so
        (VLASPolicy.reset)."""
        return self._set_setting("stall_temperature", float(temperature))

    def set_held_gate(self, boost: float) -> float:
        """Add `boost` to the servo gate's bias on rows that carry an object (VLASConfig.held_gate;
        0: none); returns the one it had. ValueError without the servo prior or the held
        pointer (whose rows say what is carried)."""
        return self._set_setting("held_gate", float(boost))

    def set_touchdown_release(self, tolerance: float) -> float:
        """Open jaws that carried an object once the TCP is within `tolerance` m of the release
        point across and down at its height (VLASConfig.touchdown_release; 0: never); returns
        the one it had. ValueError without the held pointer or the fine place."""
        return self._set_setting("touchdown_release", float(tolerance))

    def set_destination_margin(self, margin: float) -> float:
        """Read a region where its logit is within `margin` of `none`'s
        (VLASConfig.destination_margin; 0: the plain argmax); returns the one it had.
        ValueError without the destination reading."""
        return self._set_setting("destination_margin", float(margin))

    def set_release_below(self, limit: float) -> float:
        """Keep jaws that hold an object at or above `limit` m shut (VLASConfig.release_below;
        0: never); returns the limit it had. ValueError without the TCP in the proprio. A
        policy's next instruction checks its releases so (VLASPolicy.reset)."""
        return self._set_setting("release_below", float(limit))

    def _padded(self, seqs: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(n_i, width) sequences -> right-padded (B, n, width) and their attention mask."""
        lengths = torch.tensor([len(s) for s in seqs], device=self.device)
        mask = torch.arange(int(lengths.max()), device=self.device) < lengths[:, None]
        return pad_sequence(seqs, batch_first=True), mask.long()

    def last_states(self, prompts: list[list[Part]], img=None, prop=None, ptr=None,
                    all_layers: bool = False):  # fmt: skip
        """(B, width) the LLM's last hidden state of each prompt (for a prefix: the pointer's
        query); with `all_layers`, a tuple of them per layer, the input embeddings first."""
        x, mask = self._padded([self.embed_parts(p, img, prop, ptr) for p in prompts])
        out = self.llm.model(inputs_embeds=x, attention_mask=mask, output_hidden_states=all_layers)
        at = (torch.arange(len(prompts), device=self.device), mask.sum(1) - 1)
        if all_layers:
            return tuple(h[at] for h in out.hidden_states)
        return out.last_hidden_state[at]

    def _pointer_tokens(self, prompts: list[list[Part]], img: torch.Tensor | None,
                        proprio: torch.Tensor | None = None):  # fmt: skip
        """(B, width) pointer tokens, (B, T) log attention and the PlaceReading (or None) of
        the prompts (rows of prompts without a pointer part are unused), or Nones."""
        if self.pointer is None or img is None:
            return None, None, None
        heads, images, props = [], [], []
        for parts in prompts:
            at = next((i for i, p in enumerate(parts) if p.kind == "image"), None)
            if at is None or not has_pointer(parts):
                heads.append(parts[:1])  # no pointer here: a placeholder row
                images.append(0)
                props.append(0)
            else:
                heads.append(parts[: at - 1])  # the prefix: up to "observation:"
                images.append(parts[at].value)
                props.append(next((p.value for p in parts if p.kind == "proprio"), 0))
        prop = proprio[props].to(self.device) if proprio is not None else None
        return self.pointer(self.last_states(heads), img[images], prop)

    def enable_goal_head(self, weight: float) -> None:
        """Add the auxiliary goal head (to a model trained without one), reweight it, or drop
        it (weight 0), keeping the config and the weights in step."""
        self.cfg.goal_weight = weight
        if weight <= 0:
            self.goal_head = None
        elif self.goal_head is None:
            self.goal_head = nn.Linear(self.cfg.llm.hidden_size, 3).to(self.device)

    # ---- training --------------------------------------------------------------------
    def teacher_forced(self, batch: Batch) -> TeacherForced:
        """The batch's prompts and targets through the model, teacher-forced: the logits of
        every target token (with the servo prior), what the losses and a distillation read."""
        query = self.instruction_query(batch.prompts) if batch.pixels is not None else None
        img, prop, _ = self._modal_tokens(batch.pixels, batch.proprio, query)
        ptr, log_attn, reading = self._pointer_tokens(batch.prompts, img, batch.proprio)
        table = self.llm.get_input_embeddings()
        seqs, labels, last, servo = [], [], [], []
        servo_on = self._servo_on(reading)
        for b, (parts, tgt) in enumerate(zip(batch.prompts, batch.targets, strict=True)):
            if servo_on:
                servo.append(self._servo_left(parts, tgt, reading, b))
            prompt = self.embed_parts(parts, img, prop, ptr)
            last.append(len(prompt) - 1)
            t = torch.as_tensor(tgt, dtype=torch.long, device=self.device)
            seqs.append(torch.cat([prompt, table(t) + self._pointer_of(parts, ptr)], dim=0))
            labels.append(torch.cat([torch.full((len(prompt),), IGNORE, device=self.device), t]))
        emb, mask = self._padded(seqs)
        lab = pad_sequence(labels, batch_first=True, padding_value=IGNORE)
        # The LM head runs only where a target is predicted (a third of the positions).
        hidden = self.llm.model(inputs_embeds=emb, attention_mask=mask).last_hidden_state
        gold = lab[:, 1:]
        where = gold != IGNORE
        states = hidden[:, :-1][where]  # (n_targets, width): the states predicting targets
        logits = self.llm.lm_head(states)
        if servo_on:
            logits = self._with_servo(logits, states, torch.cat(servo))
        return TeacherForced(logits, gold[where], hidden, last, log_attn, reading)

    def forward(self, batch: Batch) -> dict:
        """Teacher-forced cross-entropy on the target tokens (plus the weighted goal loss when
        the batch has goals and the model a goal head); also action-token accuracy."""
        tf = self.teacher_forced(batch)
        logits, gold, hidden, last = tf.logits, tf.gold, tf.hidden, tf.last
        log_attn, reading = tf.log_attn, tf.reading
        loss = F.cross_entropy(logits.float(), gold)
        out = {}
        if self.goal_head is not None and batch.goal is not None:
            goal = batch.goal.to(self.device)
            rows = torch.isfinite(goal).all(dim=1).nonzero()[:, 0]  # NaN: no goal for this row
            if len(rows):
                at = torch.as_tensor(last, device=self.device)[rows]
                pred = self.goal_head(hidden[rows, at]).float()
                goal_loss = F.smooth_l1_loss(pred, goal[rows] / GOAL_SCALE)
                loss = loss + self.cfg.goal_weight * goal_loss
                out["goal_loss"] = goal_loss.detach()
        if log_attn is not None and batch.pointer is not None:
            target = batch.pointer.to(self.device)
            rows = (target.sum(1) > 0).nonzero()[:, 0]  # rows with a labeled target
            if len(rows):
                target, log_attn = target[rows], log_attn[rows]
                pointer_loss = -(target * log_attn).sum(1).mean()
                loss = loss + self.cfg.pointer_weight * pointer_loss
                out["pointer_loss"] = pointer_loss.detach()
                hit = target.gather(1, log_attn.argmax(1, keepdim=True)) > 0
                out["pointer_acc"] = hit.float().mean().detach()
            if reading is not None and batch.place is not None:
                place_out = self._place_loss(reading.place, batch.place, rows)
                loss = loss + self.cfg.place_weight * place_out["place_loss"]
                out.update({k: v.detach() for k, v in place_out.items()})
        with torch.no_grad():
            pred = logits.argmax(-1)
            is_act = (gold >= self.action_lo) & (gold <= self.action_hi)
            acc = (
                (pred[is_act] == gold[is_act]).float().mean()
                if is_act.any()
                else torch.tensor(float("nan"))
            )
        return {"loss": loss, "action_acc": acc, **out}

    def _place_loss(self, place: torch.Tensor, label: torch.Tensor, rows: torch.Tensor) -> dict:
        """Smooth L1 (in GOAL_SCALE units) of the place against where the target is grasped
        (Batch.place) on the pointer's labeled rows that have one; also the mean error (m)."""
        label = label.to(self.device)
        rows = rows[torch.isfinite(label[rows]).all(1)]
        if not len(rows):
            return {"place_loss": torch.zeros((), device=self.device)}
        err = place[rows] - label[rows]
        return {
            "place_loss": F.smooth_l1_loss(err / GOAL_SCALE, torch.zeros_like(err)),
            "place_err": err.detach().norm(dim=1).mean(),
        }

    def _servo_on(self, reading: PlaceReading | None) -> bool:
        return reading is not None and self.pointer.place.gate is not None

    def _servo_left(self, parts, targets, reading: PlaceReading | None, b: int) -> torch.Tensor:
        """(n_targets,) per target token of prompt `b` the offset left on its axis before it
        (action units: the place offset minus the chunk's earlier steps, teacher-forced),
        NaN where the servo prior does not apply (other axes, the status token, text)."""
        left = torch.full((len(targets),), float("nan"), device=self.device)
        if not has_pointer(parts):
            return left
        dim = self.cfg.action_dim
        n = min(len(targets) // dim, self.cfg.chunk_size) * dim
        ids = torch.as_tensor(targets[:n], device=self.device)
        if not ((ids >= self.action_lo) & (ids <= self.action_hi)).all():
            return left
        steps = self.action_values[ids - self.action_lo].reshape(-1, dim)[:, :SERVO_DIMS]
        before = torch.cumsum(steps, 0) - steps  # the chunk's steps before each one
        rest = reading.servo[b].detach()[None] - before  # (r, 3)
        per_token = torch.full((n // dim, dim), float("nan"), device=self.device)
        per_token[:, :SERVO_DIMS] = rest
        left[:n] = per_token.reshape(-1)
        return left

    def _with_servo(self, logits: torch.Tensor, hidden: torch.Tensor, left: torch.Tensor):
        """Add the servo prior (TargetPlace.prior) to the action logits where `left` is set."""
        rows = torch.isfinite(left)
        if not rows.any():
            return logits
        prior = self.pointer.place.prior(hidden[rows], left[rows], self.action_values)
        add = torch.zeros(logits.shape, device=self.device)
        add[rows, self.action_lo : self.action_hi + 1] = prior
        return logits.float() + add

    # ---- inference -------------------------------------------------------------------
    @torch.no_grad()
    def prefill(
        self, parts: list[Part]
    ) -> tuple[DynamicCache, int, torch.Tensor, DestinationReading | None]:
        """Run the per-instruction prefix once; returns its KV cache, its length, its last
        hidden state (the pointer's query) and the DestinationReading read from the same
        forward (None without the head)."""
        emb = self.embed_parts(parts, None, None)[None]
        cache = DynamicCache()
        out = self.llm.model(inputs_embeds=emb, past_key_values=cache, use_cache=True)
        dest = None
        if self.destination is not None:
            feats = destination_features(emb, out.last_hidden_state)
            mask = torch.ones(feats.shape[:2], dtype=torch.bool, device=feats.device)
            dest = self.destination_reading(self.destination(feats, mask))
            if self.goal_query is not None:
                dest.goal, named = self.goal_queries(feats, mask, out.last_hidden_state[:, -1])
                dest.goal_named = named > 0
        return cache, emb.shape[1], out.last_hidden_state[0, -1], dest

    @torch.no_grad()
    def decode_chunk(
        self,
        suffix: list[Part],
        pixels: torch.Tensor,
        proprio: torch.Tensor,
        steps: int,
        status_ids: tuple[int, int],
        cache: DynamicCache | None = None,
        prefix_len: int = 0,
        prefix: list[Part] | None = None,
        prefix_state: torch.Tensor | None = None,
        place_hold=None,
        draft: np.ndarray | None = None,
        draft_tokens: int = DRAFT_TOKENS,
        destination: DestinationReading | None = None,
        open_jaws: bool = False,
        shut_jaws: bool = False,
        sample: tuple[float, torch.Generator] | None = None,
    ) -> tuple[np.ndarray, bool]:
        """Greedy decode of steps*7 action tokens (constrained to the action range), then the
        status token (constrained to {continue, stop}). With `cache`, the prefix KV (its first
        `prefix_len` positions) is reused and left as it is; without, `prefix` is run again.
        The chunk's positions run through LlamaStepper (llama_step.py); `draft`, the 7 tokens
        of the step before this chunk, speeds the first step up; `draft_tokens` guesses are
        checked per forward (0: one token per forward; see _greedy). The pointer needs
        `prefix_state` (prefill's) with the cache; `place_hold` (fine_place.PlaceHold) holds a
        fine place's reading across the chunks of one instruction; `destination` (prefill's,
        read from the prefix when not given) sets a held object's release point to the region
        it names. `open_jaws`: every gripper token is the best open one (grasp_check.py),
        `shut_jaws` the best shut one (release_check.py). `sample`, (temperature, generator):
        the action tokens are drawn, not greedy (stall_check.py)."""
        if self.cfg.vision.instruction_gate and prefix is None:
            raise ValueError("the instruction gate needs the prefix parts")
        if self.pointer is not None and prefix_state is None:
            if prefix is None:
                raise ValueError("the target pointer needs the prefix state or parts")
            cache, prefix_len, prefix_state, destination = self.prefill(prefix)
        elif self.destination is not None and destination is None and prefix is not None:
            destination = self.prefill(prefix)[3]  # a prefix state given without it
        query = self.instruction_query([prefix]) if prefix is not None else None
        img, prop, objects = self._modal_tokens(pixels[None], proprio[None], query)
        ptr = reading = None
        if self.pointer is not None:
            ptr, _, reading = self.point(prefix_state[None], img, proprio[None].to(self.device),
                                         pixels[None].to(self.device), place_hold, destination,
                                         objects)  # fmt: skip
        emb = self.embed_parts(suffix, img, prop, ptr)
        cond = self._pointer_of(suffix, ptr)
        if cache is None:
            prefix_len = 0
            emb = torch.cat([self.embed_parts(prefix, None, None), emb], dim=0)
        n_tokens = steps * self.cfg.action_dim
        stepper = LlamaStepper(self.llm.model, cache, prefix_len, len(emb) + n_tokens)
        left = reading.servo[0].clone() if self._servo_on(reading) else None
        carried = reading is not None and reading.carried is not None and bool(reading.carried[0])
        boost = self.cfg.held_gate if carried else 0.0
        open_jaws = self._touched_down(reading, place_hold) or open_jaws
        tokens, done = self._greedy(stepper, emb, cond, n_tokens, left, status_ids, draft,
                                    draft_tokens, open_jaws, shut_jaws, sample, boost)  # fmt: skip
        return np.asarray(tokens, dtype=np.int64).reshape(steps, self.cfg.action_dim), done

    def _touched_down(self, reading: PlaceReading | None, hold: PlaceHold | None) -> bool:
        """Whether jaws that carried an object have lowered it onto the release point read
        (VLASConfig.touchdown_release): within that tolerance across, at most TOUCHDOWN_Z
        above it, TOUCHDOWN_AWAY_M or more from where the jaws took it and TOUCHDOWN_LOWERED_M
        or more below the highest they carried it since (the TCP as the pointer noted it)."""
        tolerance = self.cfg.touchdown_release
        if not tolerance or hold is None or reading is None or not hold.carried:
            return False
        tcp = hold.tcp.to(reading.place)
        off = reading.place[0] - tcp
        away = float((tcp[:2] - hold.picked).norm()) >= TOUCHDOWN_AWAY_M
        lowered = hold.top - float(tcp[2]) >= TOUCHDOWN_LOWERED_M
        near = float(off[:2].norm()) <= tolerance and float(off[2]) >= -TOUCHDOWN_Z
        return away and lowered and near

    def _greedy(self, stepper: LlamaStepper, emb, cond, n_tokens: int, left, status_ids, draft,
                draft_tokens: int, open_jaws: bool = False, shut_jaws: bool = False,
                sample=None, boost: float = 0.0):  # fmt: skip
        """Greedy action tokens after the suffix `emb`, then the status, with drafts verified
        in one forward (speculative decoding: the greedy tokens up to float rounding, since a
        forward of several positions sums in another order): the guess for each token is the
        same axis's token one step before (`draft`, the step before the chunk, for the first
        step), which a smooth motion repeats. Each forward feeds the last token and up to
        `draft_tokens` guesses; the guesses up to the first wrong one stand, and the model's
        own pick replaces that one. `left`: the servo prior's offsets (modified); `open_jaws`:
        the gripper's tokens are the best open ones, `shut_jaws` the best shut ones; `sample`
        (temperature, generator): each action token is drawn from its softmax at that
        temperature (the verification holds as it is: a guess stands where the draw equals
        it)."""
        dim, lo, table = self.cfg.action_dim, self.action_lo, self.llm.get_input_embeddings()
        go, stop = status_ids

        def pick(hidden, logits) -> int:
            k = len(tokens)
            act = logits[lo : self.action_hi + 1].float()
            axis = k % dim
            servo = left is not None and axis < SERVO_DIMS
            if servo:
                act = act + self.pointer.place.prior(hidden[None], left[axis : axis + 1],
                                                     self.action_values, boost)[0]  # fmt: skip
            if open_jaws and axis == GRIP_AXIS:
                act = act.masked_fill(self.action_values <= 0, -torch.inf)
            elif shut_jaws and axis == GRIP_AXIS:
                act = act.masked_fill(self.action_values > 0, -torch.inf)
            if sample is None:
                tok = int(act.argmax()) + lo
            else:
                probs = torch.softmax(act / sample[0], -1)
                tok = int(torch.multinomial(probs, 1, generator=sample[1])) + lo
            if servo:  # the offset this step leaves for the next ones on the axis
                left[axis] -= self.action_values[tok - lo]
            return tok

        tokens: list[int] = []
        x, guesses = emb, []
        while True:
            at = stepper.length
            hidden = stepper(x)[-1 - len(guesses) :]  # row i: after x's first part, guesses[:i]
            logits = self.llm.lm_head(hidden)
            for i in range(len(hidden)):
                if len(tokens) == n_tokens:
                    return tokens, bool(logits[i, stop] > logits[i, go])
                tokens.append(pick(hidden[i], logits[i]))
                if i == len(guesses) or tokens[-1] != guesses[i]:
                    break
            stepper.length = at + len(x) - len(guesses) + i  # the fed positions that stand
            guesses = []
            for k in range(len(tokens), min(n_tokens, len(tokens) + draft_tokens)):
                before = (tokens + guesses)[k - dim] if k >= dim else None
                if before is None and draft is not None:
                    before = int(draft[k])
                if before is None:
                    break
                guesses.append(before)
            ids = torch.tensor([tokens[-1], *guesses], device=self.device)
            x = table(ids) + cond
