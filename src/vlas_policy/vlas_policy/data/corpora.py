"""The speech corpora of training stages I and II, spoken by random training voices.

Stage I (ASR): instruction-like sentences (every family's training phrasings filled with
the scene's vocabulary, and scene questions) with their transcripts.
Stage II (SQA-like): a random sim scene rendered from both cameras, a spoken question about
it and the text answer. Categories:
    color      "what color is the leftmost cup"                -> "pink"
    position   "is the red block left or right of the blue cup" -> "left"
    count      "how many blocks are on the left side"           -> "two"
    ownership  "what color is my mug" + knowledge               -> "pink"
Left and right are the robot's (base frame +y is left), as in the task library; "near" and
"far" are distances from the robot base. Ownership questions can only be answered with the
asker's knowledge, which is drawn at random per sample and stored as the policy sees it.
"""

from __future__ import annotations

import numpy as np
from voice_rag.knowledge import render_knowledge

from vlas_policy.data import paraphrases
from vlas_policy.data.config import GenConfig
from vlas_policy.data.format import Record, wav_array
from vlas_policy.data.speakers import ALIASES, draw_voice, random_knowledge, speak, speaker_name

CATEGORIES = ("color", "position", "count", "ownership")
NUMBER_WORDS = ("zero", "one", "two", "three", "four", "five", "six", "seven")
MIN_GAP_M = 0.04  # objects compared left/right or near/far differ at least this much
QUESTION_SHARE_ASR = 0.25  # of ASR sentences that are scene questions, not instructions


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(2**31 - 1))


# --- ASR -----------------------------------------------------------------------------------
def _vocabulary() -> tuple[list[str], list[str]]:
    """Every object name the scenes can hold, and the blocks among them."""
    from sim_bridge.scene import BLOCK_COLORS, CUP_COLORS

    blocks = [f"{c} block" for c in BLOCK_COLORS]
    return blocks + [f"{c} cup" for c in CUP_COLORS], blocks


def random_instruction(rng: np.random.Generator) -> str:
    """A training phrasing of a random family or stage, filled with random scene words."""
    from sim_bridge.tasks import DIRECTIONS, REGION_PHRASES

    objects, blocks = _vocabulary()
    obj, other = (str(o) for o in rng.choice(objects, 2, replace=False))
    values = {
        "obj": obj,
        "other": other,
        "base": str(rng.choice([b for b in blocks if b != obj])),
        "where": str(rng.choice(list(REGION_PHRASES.values()))),
        "dir": str(rng.choice(DIRECTIONS)),
        "alias": str(rng.choice(ALIASES[obj.split()[-1]])),
    }
    text, _ = paraphrases.render(str(rng.choice(list(paraphrases.TEMPLATES))), values, rng)
    return text


class AsrMaker:
    """Stage I records: one spoken sentence with its transcript."""

    def make(self, cfg: GenConfig, g: int) -> list[Record]:
        rng = cfg.rng(g)
        voice = draw_voice(rng)
        if rng.random() < QUESTION_SHARE_ASR:
            text = random_question_text(rng, _vocabulary()[0])
        else:
            text = random_instruction(rng)
        meta = {"text": text, "voice": voice.key, "speaker": speaker_name(voice), "record": g}
        return [Record(meta, {"speech_wav": wav_array(speak(text, voice))})]


def random_question_text(rng: np.random.Generator, objects: list[str]) -> str:
    a, b = rng.choice(objects, 2, replace=False)
    kind = str(rng.choice(["block", "cup"]))
    return str(
        rng.choice(
            [
                f"what color is the leftmost {kind}",
                f"is the {a} left or right of the {b}",
                f"how many {kind}s are on the {rng.choice(['left', 'right'])} side",
                f"what color is my {rng.choice(ALIASES[kind])}",
                f"is the {a} nearer to the robot than the {b}",
            ]
        )
    )


# --- SQA -----------------------------------------------------------------------------------
def side_of(y: float) -> str:
    return "left" if y > 0 else "right"


def ask(category: str, objects: dict, rng: np.random.Generator, aliases: dict[str, str],
        owned: dict[str, str]) -> tuple[str, str]:  # fmt: skip
    """(question, answer) of `category` about `objects` {name: {kind, color, pos}}."""
    names = sorted(objects)
    xy = {n: np.asarray(objects[n]["pos"][:2]) for n in names}
    left = {n: float(xy[n][1]) for n in names}  # +y is the robot's left
    reach = {n: float(np.linalg.norm(xy[n])) for n in names}  # distance from the robot base
    kind = str(rng.choice(["block", "cup"]))
    of_kind = [n for n in names if objects[n]["kind"] == kind]
    if category == "color":
        mode = int(rng.integers(4))
        if mode == 0:
            return f"what color is the leftmost {kind}", _color(max(of_kind, key=left.get))
        if mode == 1:
            return f"what color is the rightmost {kind}", _color(min(of_kind, key=left.get))
        if mode == 2:
            return f"what color is the {kind} nearest the robot", _color(
                min(of_kind, key=reach.get)
            )
        return f"what color is the {kind} farthest from the robot", _color(
            max(of_kind, key=reach.get)
        )
    if category == "position":
        measure = left if rng.random() < 0.5 else reach
        pairs = [(a, b) for a in names for b in names
                 if a != b and abs(measure[a] - measure[b]) >= MIN_GAP_M]  # fmt: skip
        a, b = pairs[int(rng.integers(len(pairs)))]
        if measure is left:
            return f"is the {a} left or right of the {b}", side_of(left[a] - left[b])
        answer = "nearer" if reach[a] < reach[b] else "farther"
        return f"is the {a} nearer to or farther from the robot than the {b}", answer
    if category == "count":
        side = str(rng.choice(["left", "right"]))
        things = str(rng.choice([kind + "s", "objects"]))
        pool = names if things == "objects" else of_kind
        n = sum(side_of(left[o]) == side for o in pool)
        return f"how many {things} are on the {side} side", NUMBER_WORDS[n]
    if category == "ownership":
        kind = str(rng.choice(sorted(owned)))
        mine, alias = owned[kind], aliases[kind]
        # Left/right only when the object is clearly on one side.
        mode = int(rng.integers(3 if abs(left[mine]) >= MIN_GAP_M else 2))
        if mode == 0:
            return f"what color is my {alias}", objects[mine]["color"]
        if mode == 1:
            return f"which {kind} is mine", f"the {mine}"
        return f"is my {alias} on the left or the right side", side_of(left[mine])
    raise ValueError(f"category must be one of {CATEGORIES}, got {category!r}")


def _color(name: str) -> str:
    return name.split()[0]


class SqaMaker:
    """Stage II records: both camera views of a random scene, a spoken question, the answer.

    Each sample gets a fresh world, so it never depends on the samples made before it.
    """

    def __init__(self):
        self._world = None

    def _fresh_scene(self, robot: str, size: int):
        from sim_bridge.scene import Scene
        from sim_bridge.world import World

        from vlas_policy.data.record import quiet_native_output

        if self._world is not None:
            self._world.close()
        with quiet_native_output():
            self._world = World(robot, camera_size=(size, size))
        return self._world, Scene(self._world)

    def make(self, cfg: GenConfig, g: int) -> list[Record]:
        rng = cfg.rng(g)
        robot = str(rng.choice(cfg.robots))
        world, scene = self._fresh_scene(robot, cfg.image_size)
        scene_seed = _seed(rng)
        scene.reset(scene_seed)
        objects = scene.state()["objects"]
        category = CATEGORIES[g % len(CATEGORIES)]
        owned = None
        if category == "ownership":
            kind = str(rng.choice(["block", "cup"]))
            owned = {kind: str(rng.choice(scene.object_names(kind)))}
        knowledge, aliases = random_knowledge(rng, scene.object_names(), owned=owned)
        owned_all = {o.object.split()[-1]: o.object for o in knowledge.ownership}
        question, answer = ask(category, objects, rng, aliases, owned_all)
        voice = draw_voice(rng)
        meta = {
            "question": question, "answer": answer, "category": category,
            "knowledge": render_knowledge(knowledge), "knowledge_data": knowledge.to_dict(),
            "voice": voice.key,
            "speaker": speaker_name(voice), "robot": robot, "scene_seed": scene_seed,
            "record": g, "objects": objects,
        }  # fmt: skip
        arrays = {
            "static_rgb": world.render("static"),
            "gripper_rgb": world.render("gripper"),
            "speech_wav": wav_array(speak(question, voice)),
        }
        return [Record(meta, arrays)]
