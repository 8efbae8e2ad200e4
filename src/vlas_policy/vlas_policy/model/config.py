"""Model configuration: dataclasses validated on construction, saved beside each checkpoint.

The tiny defaults fit training on 2 CPU cores; setting a `path` on a part loads a local
Hugging Face checkpoint of the same class instead (Whisper encoder, CLIP vision tower,
Llama/Vicuna LLM), so the same code runs at the paper's scale.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

SPEECH_BACKENDS = ("ct2", "hf")


def _check(cond: bool, name: str, value, why: str) -> None:
    if not cond:
        raise ValueError(f"{name}={value!r}: {why}")


# The inference settings that read the raw proprio's gripper and FK TCP each chunk
# (VLASPolicy's checks: grasp_check.py, turn_check.py, stall_check.py, release_check.py); each
# is off at 0.
PROPRIO_CHECKS = ("grasp_retry", "turn_release", "stall_temperature", "release_below")


@dataclass
class SpeechConfig:
    """Frozen Whisper encoder + time reshape (reduction) + trainable 2-layer GELU MLP.

    backend "ct2": CTranslate2 Whisper (path None = the packaged Whisper-base weights);
    backend "hf": a local transformers Whisper checkpoint (e.g. large-v2), full 30 s window.
    trim_to_utterance keeps only the encoder states that cover the clip (plus padding to a
    multiple of `reduction`) instead of all 1500.
    """

    backend: str = "ct2"
    path: str | None = None
    hidden_size: int = 512  # Whisper-base d_model; large-v2 is 1280
    n_mels: int = 80
    reduction: int = 5
    trim_to_utterance: bool = True
    window_margin_s: float = 1.0  # silence after the clip in the encoder window (ct2, trimmed)
    max_seconds: float = 30.0

    def __post_init__(self):
        _check(
            self.backend in SPEECH_BACKENDS,
            "speech.backend",
            self.backend,
            f"one of {SPEECH_BACKENDS}",
        )
        _check(self.hidden_size > 0, "speech.hidden_size", self.hidden_size, "must be positive")
        _check(
            self.n_mels == 80, "speech.n_mels", self.n_mels, "the frontend's log-mel has 80 bins"
        )
        _check(self.reduction >= 1, "speech.reduction", self.reduction, "must be >= 1")
        _check(0 < self.max_seconds <= 30.0, "speech.max_seconds", self.max_seconds, "in (0, 30]")
        _check(
            0 <= self.window_margin_s <= 30.0,
            "speech.window_margin_s",
            self.window_margin_s,
            "in [0, 30]",
        )


@dataclass
class VisionConfig:
    """CLIP-ViT tower on the two views stacked into one square image, then an MLP projector.

    Each view is resized to (image_size/2, image_size) and the static view is put above the
    gripper view, as in the paper. Patch tokens (no CLS) are average-pooled by `token_pool`
    per side before the projector: 64 px / patch 8 = 8x8 patches, pool 2 -> 16 tokens.
    """

    path: str | None = None
    image_size: int = 64
    patch_size: int = 8
    hidden_size: int = 128
    num_layers: int = 4
    num_heads: int = 4
    intermediate_size: int = 256
    token_pool: int = 2
    # What the tower was grounded to see per patch (train/grounding.py: sim_bridge's
    # PIXEL_CLASSES). With them a class head reads every patch and each vision token also gets
    # the LLM's own word embedding of the classes it shows, weighted by their probability: the
    # image-text alignment a pretrained CLIP tower brings, which a tower trained here lacks.
    pixel_classes: list[str] | None = None
    # Condition the vision tokens on the instruction (as RT-1's FiLM does): each token gets a
    # learned mark, gated by how well it matches the mean embedding of the prompt's prefix.
    instruction_gate: bool = False

    def __post_init__(self):
        _check(self.image_size % 2 == 0, "vision.image_size", self.image_size, "must be even")
        _check(
            self.image_size % self.patch_size == 0,
            "vision.patch_size",
            self.patch_size,
            f"must divide image_size {self.image_size}",
        )
        side = self.image_size // self.patch_size
        _check(
            side % self.token_pool == 0, "vision.token_pool", self.token_pool, f"must divide {side}"
        )
        _check(
            self.hidden_size % self.num_heads == 0,
            "vision.num_heads",
            self.num_heads,
            "must divide hidden_size",
        )

    @property
    def token_side(self) -> int:
        """Vision tokens per side of the (square, row-major) token grid."""
        return self.image_size // self.patch_size // self.token_pool

    @property
    def n_tokens(self) -> int:
        return self.token_side**2


@dataclass
class LLMConfig:
    """Llama decoder. With `path`, a local LlamaForCausalLM checkpoint (its vocabulary wins)."""

    path: str | None = None
    hidden_size: int = 256
    num_layers: int = 4
    num_heads: int = 4
    intermediate_size: int = 688
    max_positions: int = 512

    def __post_init__(self):
        _check(
            self.hidden_size % self.num_heads == 0,
            "llm.num_heads",
            self.num_heads,
            "must divide hidden_size",
        )
        _check(self.num_layers >= 1, "llm.num_layers", self.num_layers, "must be >= 1")
        _check(self.max_positions >= 64, "llm.max_positions", self.max_positions, "must be >= 64")


@dataclass
class VLASConfig:
    """The whole policy: parts, vocabulary, action chunk and proprioception layout."""

    speech: SpeechConfig = field(default_factory=SpeechConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)
    llm: LLMConfig = field(default_factory=LLMConfig)
    vocab_size: int = 0  # text vocabulary + 256 action tokens; set from the tokenizer
    chunk_size: int = 5  # r: steps of 7 action tokens per inference
    action_dim: int = 7
    robot: str = "ur5"  # vlas_description robot the proprio layout (and FK) belongs to
    proprio_joints: list[str] = field(default_factory=list)  # /joint_states names, in order
    proprio_tcp: bool = True  # append the FK TCP pose [x, y, z, roll, pitch, yaw] (base_link)
    # The proprio entries the network sees (joint names, "tcp" for the pose); the others are
    # zeroed after normalization (their training mean). None: all. A scripted expert moves in
    # straight lines from one home pose, so the arm's pose alone tells where it is heading
    # and a policy trained on it copies its own first move instead of looking (the copycat
    # problem); ["gripper_finger_joint"] leaves the arm's position to the cameras.
    proprio_keep: list[str] | None = None
    status_tokens: list[str] = field(default_factory=lambda: ["<go>", "<stop>"])
    max_knowledge_tokens: int = 48
    max_text_tokens: int = 32
    # Weight of the auxiliary goal loss (0: no goal head). The head reads the hidden state
    # at "action:" and predicts the offset from the TCP to where the demonstration's gripper
    # next opens or closes (the grasp or release point): dense supervision of *where* the
    # named object is, which the action tokens alone give only through their sign. Unused
    # at inference.
    goal_weight: float = 0.0
    # Weight of the target pointer's loss (0: no pointer; model/pointer.py): an attention
    # from the instruction prefix over the vision tokens, supervised with where the target
    # object is, whose result is one more prompt token after the vision tokens.
    pointer_weight: float = 0.0
    # Weight of the pointer's place loss (0: none; model/pointer.py TargetPlace): where the
    # pointed object is in base_link, whose offset from the TCP joins the pointer's
    # conditioning. Needs the pointer and the TCP among the proprio the network sees.
    place_weight: float = 0.0
    # The place offset as a gated prior on the x, y, z action tokens (TargetPlace.prior).
    place_servo: bool = False
    # The fine place (model/fine_place.py): the place's x, y from the static view's pixels,
    # trained after the rest (train/fine_place.py). Needs the place head.
    fine_place: bool = False
    # The fine place's grasp height (FinePlace.add_height): while the jaws are open the place's
    # z is read from the pointed content (a cup is grasped higher than a block), fitted after
    # the fine place (train/fine_place.py height). Needs the fine place.
    grasp_height: bool = False
    # The held pointer (model/pointer.py): while the jaws are closed (the fine place's
    # reading of them) the pointer has its own query, trained to point at where the held
    # object goes (the tray, the region, the block below), and the place head reads that
    # destination. Needs the fine place.
    held_pointer: bool = False
    # The held place map (TargetPlace.add_held_place): the held rows' place from the pointed
    # cell and content, fitted to the release points (train/held_place.py).
    # Needs the held pointer.
    held_place: bool = False
    # With the held pointer: only jaws stopped by an object (the gripper's opening above
    # RobotDescription.jaws_empty_below) count as holding, not jaws closed on nothing (a
    # push's), for the held query, the held place map and the carry. Set after training
    # (train/held_place.py --with-object); the normalized reading comes with the weights.
    held_with_object: bool = False
    # With the held pointer and the servo prior: the TCP height (m, base_link) a held object
    # is carried at (TargetPlace.carry_z, pointer.carry_waypoint): while the jaws are closed
    # the servo steps up to it, across to over the release point, then down onto it. 0: the
    # servo steps straight at the release point. Set after training (train/servo_gate.py).
    carry_height: float = 0.0
    # With the held pointer: the held rows' place is read from the attention's expected cell
    # near its most attended token (TargetPointer.peak_cell) rather than over every token.
    # An inference setting, chosen in closed loop (src/vlas_policy/EXPERIMENTS.md,
    # *Held peak and release hold*).
    held_peak: bool = False
    # Jaws that came shut near the table on nothing and were lifted are opened, and the
    # policy approaches again (grasp_check.py). Needs the TCP in the proprio. An inference
    # setting, chosen in closed loop (src/vlas_policy/EXPERIMENTS.md, *Why episodes fail, the
    # grasp jump and the grasp retry*).
    grasp_retry: bool = False
    # rad: jaws shut on an object near the table whose tool has turned this far since are
    # opened (turn_check.py); the demonstrations' turn, sim_bridge.expert.ROTATE_BY. 0: off.
    # Needs the TCP in the proprio. An inference setting, chosen in closed loop
    # (src/vlas_policy/EXPERIMENTS.md, *Turn release*).
    turn_release: float = 0.0
    # A chunk begun with the arm standing still (the TCP, its yaw and the jaws) for
    # stall_check.STILL_CHUNKS chunks in a row has its action tokens drawn at this
    # temperature, not greedy (stall_check.py). 0: off. Needs the TCP in the proprio. An
    # inference setting, chosen in closed loop (src/vlas_policy/EXPERIMENTS.md, *Stall escape*).
    stall_temperature: float = 0.0
    # m, TCP height: jaws that hold an object this high or higher are kept shut
    # (release_check.py); the demonstrations let go at most 0.07 m up. 0: off. Needs the TCP in
    # the proprio. An inference setting, chosen in closed loop (src/vlas_policy/EXPERIMENTS.md,
    # *Release height and the carry's gate*).
    release_below: float = 0.0
    # Added to the servo gate's bias on rows that carry an object (the jaws hold it and the TCP
    # is at pointer.LIFTED_Z or higher: TargetPlace.prior), so the carry follows the release
    # point read; a turn, low, keeps the one gate. 0: off. Needs the servo prior and the held
    # pointer (PlaceReading.carried). An inference setting, chosen in closed loop
    # (src/vlas_policy/EXPERIMENTS.md, *Release height and the carry's gate*).
    held_gate: float = 0.0
    # m: jaws that have carried an object (held it lifted to pointer.LIFTED_Z since they
    # closed) open once the TCP, lowered from the carry and away from where they took it, is
    # this near the release point read across and down at its height (modeling.TOUCHDOWN_*),
    # as the demonstrations release there: lowered onto its support, the LLM often lifted the
    # object again instead, up and down until the step cap (src/vlas_policy/EXPERIMENTS.md,
    # *Touchdown release*). 0: off. Needs the held pointer and the fine place. An inference
    # setting, chosen in closed loop.
    touchdown_release: float = 0.0
    # Vision tokens: while the jaws are open, the pointer's attention is weighted by a Gaussian
    # of this width about the static view's token it peaked on first since they opened
    # (fine_place.PlaceHold.near_first), so that the reading stays on the object it first
    # read as the arm comes into view. 0: off. Needs the fine place, which reads the jaws. An
    # inference setting, chosen in closed loop (src/vlas_policy/EXPERIMENTS.md, *Approach
    # lock*).
    approach_lock: float = 0.0
    # With the held pointer: while the jaws hold an object lifted to pointer.LIFTED_Z, the held
    # rows' attention leaves out the token the pointer's grasp attention peaked on last before
    # they closed (fine_place.PlaceHold.off_grasped): what is carried is not where it goes.
    # An inference option, measured in closed loop and off in the default
    # (src/vlas_policy/EXPERIMENTS.md, *Held pointer off the grasped object*).
    held_not_grasped: bool = False
    # With the held pointer and the class head: where the attention of rows that hold an
    # object lifted to pointer.LIFTED_Z lies on objects (a block to stack on) more than on
    # the tray, the release point's x, y is the fine place's over that attention, the first
    # read since the jaws closed (fine_place.PlaceHold.held_xy). An inference option, as above.
    held_fine: bool = False
    # The destination reading (model/destination.py): the regions a held object can be told
    # to go to, and last the tray (destination.TRAY, read only with the drop spot), read from
    # the instruction and the knowledge; while the jaws hold and one is read, the release
    # point is its. Empty: none. Needs the held pointer. Set after training
    # (train/destination.py).
    destination_regions: list[str] = field(default_factory=list)
    # Logit units taken off the destination reading's `none` class before its argmax: spoken
    # "where i like" instructions, with the place named in the knowledge, were read `none`
    # (src/vlas_policy/EXPERIMENTS.md, *Destination margin*). 0: the plain argmax. An inference
    # setting, chosen on validation episodes.
    destination_margin: float = 0.0
    # The goal query (destination.GoalQuery): the pointer's query of what a held object goes
    # onto, read over the instruction's first frame; once the jaws hold an object lifted to
    # pointer.LIFTED_Z and no region was read, where its logit says the instruction names an
    # object to put it on and that attention lies on an object (a block to stack on, not the
    # tray), the release point's x, y is the fine place's there, until
    # the jaws open (fine_place.PlaceHold.goal_xy). Needs the destination reading and the
    # pixel classes. Set after training (train/goal_query.py).
    goal_query: bool = False
    # The drop spot (model/drop_spot.py): while the jaws hold an object and a region is read,
    # the release point's x, y is the point of that region the static view shows clear,
    # read on the instruction's first frame (fine_place.PlaceHold.drop_xy), not the region's
    # one place. Needs the destination reading and the fine place (whose map it copies).
    # Set after training (train/drop_spot.py).
    drop_spot: bool = False

    def __post_init__(self):
        for name, cls in (("speech", SpeechConfig), ("vision", VisionConfig), ("llm", LLMConfig)):
            if isinstance(getattr(self, name), dict):
                setattr(self, name, cls(**getattr(self, name)))
        _check(self.vocab_size >= 0, "vocab_size", self.vocab_size, "must be >= 0")
        _check(1 <= self.chunk_size <= 64, "chunk_size", self.chunk_size, "in 1..64")
        _check(
            self.action_dim == 7, "action_dim", self.action_dim, "the action token scheme is 7-D"
        )
        _check(
            len(self.proprio_joints) > 0, "proprio_joints", self.proprio_joints, "name the joints"
        )
        _check(
            len(self.status_tokens) == 2, "status_tokens", self.status_tokens, "[continue, stop]"
        )
        _check(
            self.max_knowledge_tokens >= 0,
            "max_knowledge_tokens",
            self.max_knowledge_tokens,
            ">= 0",
        )
        _check(self.max_text_tokens >= 1, "max_text_tokens", self.max_text_tokens, ">= 1")
        _check(self.goal_weight >= 0, "goal_weight", self.goal_weight, ">= 0")
        _check(self.pointer_weight >= 0, "pointer_weight", self.pointer_weight, ">= 0")
        _check(self.place_weight >= 0, "place_weight", self.place_weight, ">= 0")
        _check(
            not self.place_weight or (self.pointer_weight > 0 and self.tcp_seen),
            "place_weight",
            self.place_weight,
            "needs the pointer (pointer_weight > 0) and the TCP in proprio_keep",
        )
        _check(not self.place_servo or self.place_weight > 0, "place_servo", self.place_servo,
               "needs the place head (place_weight > 0)")  # fmt: skip
        _check(not self.fine_place or self.place_weight > 0, "fine_place", self.fine_place,
               "needs the place head (place_weight > 0)")  # fmt: skip
        _check(not self.grasp_height or self.fine_place, "grasp_height", self.grasp_height,
               "needs the fine place (fine_place)")  # fmt: skip
        _check(not self.held_pointer or self.fine_place, "held_pointer", self.held_pointer,
               "needs the fine place (fine_place), which reads the jaws")  # fmt: skip
        _check(not self.held_place or self.held_pointer, "held_place", self.held_place,
               "needs the held pointer (held_pointer)")  # fmt: skip
        _check(not self.held_with_object or self.held_pointer, "held_with_object",
               self.held_with_object, "needs the held pointer (held_pointer)")  # fmt: skip
        _check(self.carry_height >= 0, "carry_height", self.carry_height, ">= 0 m")
        _check(not self.carry_height or (self.held_pointer and self.place_servo), "carry_height",
               self.carry_height, "needs the held pointer and the servo prior")  # fmt: skip
        _check(not self.held_peak or self.held_pointer, "held_peak", self.held_peak,
               "needs the held pointer (held_pointer)")  # fmt: skip
        _check(not self.held_not_grasped or self.held_pointer, "held_not_grasped",
               self.held_not_grasped, "needs the held pointer (held_pointer)")  # fmt: skip
        classes = self.vision.pixel_classes or ()
        _check(not self.held_fine or (self.held_pointer and "tray" in classes), "held_fine",
               self.held_fine, "needs the held pointer (held_pointer) and the pixel classes")  # fmt: skip
        for name in PROPRIO_CHECKS:
            value = getattr(self, name)
            _check(value >= 0 and (not value or self.proprio_tcp), name, value,
                   "must be >= 0 and needs the TCP in the proprio (proprio_tcp)")  # fmt: skip
        _check(self.approach_lock >= 0 and (not self.approach_lock or self.fine_place),
               "approach_lock", self.approach_lock,
               "must be >= 0 and needs the fine place (fine_place)")  # fmt: skip
        _check(not self.held_gate or (self.place_servo and self.held_pointer), "held_gate",
               self.held_gate, "needs the servo prior and the held pointer")  # fmt: skip
        _check(self.touchdown_release >= 0 and (not self.touchdown_release or (
            self.held_pointer and self.fine_place)), "touchdown_release", self.touchdown_release,
            "must be >= 0 and needs the held pointer and the fine place")  # fmt: skip
        _check(not self.destination_regions or self.held_pointer, "destination_regions",
               self.destination_regions, "needs the held pointer (held_pointer)")  # fmt: skip
        _check(self.destination_margin >= 0 and (not self.destination_margin
                                                 or self.destination_regions),
               "destination_margin", self.destination_margin,
               "must be >= 0 and needs the destination reading (destination_regions)")  # fmt: skip
        _check(not self.drop_spot or (self.destination_regions and self.fine_place),
               "drop_spot", self.drop_spot,
               "needs the destination reading (destination_regions) and the fine place")  # fmt: skip
        _check(not self.goal_query or (self.destination_regions and "tray" in classes),
               "goal_query", self.goal_query,
               "needs the destination reading (destination_regions) and the pixel classes")  # fmt: skip
        known = [*self.proprio_joints, "tcp"]
        _check(
            self.proprio_keep is None or set(self.proprio_keep) <= set(known),
            "proprio_keep",
            self.proprio_keep,
            f"names among {known}",
        )

    @property
    def proprio_dim(self) -> int:
        """Joint positions, then the TCP pose: the data loader's Episode.proprio(t) layout."""
        return len(self.proprio_joints) + (6 if self.proprio_tcp else 0)

    @property
    def tcp_seen(self) -> bool:
        """Whether the network sees the TCP pose (proprio_tcp, and kept)."""
        return self.proprio_tcp and (self.proprio_keep is None or "tcp" in self.proprio_keep)

    def to_dict(self) -> dict:
        return asdict(self)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> VLASConfig:
        data = json.loads(Path(path).read_text())
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"{path}: unknown config fields {sorted(unknown)}")
        return cls(**data)
