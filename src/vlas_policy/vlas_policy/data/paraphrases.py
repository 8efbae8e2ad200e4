"""Instruction paraphrases per task family, split into training and held-out phrasings.

Each phrasing key (a task family of sim_bridge.tasks, or one stage of the two-stage family)
has several templates with named slots filled from the task. The first training template
is the task library's own canonical instruction, lower case. Held-out templates never appear
in generated training data, so an evaluation can probe phrasings the model has not seen.
Slots:
    {obj}    the object acted on, as the scene names it ("red block", "pink cup")
    {base}   the block to stack on ("green block")
    {where}  a region phrase from sim_bridge.tasks.REGION_PHRASES ("on the left")
    {dir}    left or right (push along +y / -y; rotate about +z / -z)
    {alias}  what the speaker calls an owned object ("cup", "mug"), said as "my {alias}"
    {other}  the second object of a two-stage task

    text, key = render("lift", {"obj": "red block"}, rng)     # key: "lift/3"
"""

from __future__ import annotations

import string

import numpy as np

SPLITS = ("train", "held_out")

# phrasing key -> (training templates, held-out templates)
TEMPLATES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "lift": (
        (
            "lift the {obj}",
            "pick up the {obj}",
            "grab the {obj} and lift it",
            "raise the {obj} off the table",
            "take the {obj} and hold it up",
            "please pick the {obj} up",
        ),
        ("could you lift up the {obj}", "get the {obj} into the air"),
    ),
    "place_tray": (
        (
            "place the {obj} on the tray",
            "put the {obj} on the tray",
            "move the {obj} onto the tray",
            "pick up the {obj} and put it on the tray",
            "set the {obj} down on the tray",
            "take the {obj} over to the tray",
        ),
        ("bring the {obj} to the tray", "drop the {obj} off on the tray"),
    ),
    "place_region": (
        (
            "place the {obj} {where}",
            "put the {obj} {where}",
            "move the {obj} so it is {where}",
            "pick up the {obj} and put it {where}",
            "set the {obj} down {where}",
            "take the {obj} and leave it {where}",
        ),
        ("bring the {obj} over so it sits {where}", "relocate the {obj} {where}"),
    ),
    "push": (
        (
            "push the {obj} to the {dir}",
            "slide the {obj} to the {dir}",
            "nudge the {obj} toward the {dir}",
            "push the {obj} {dir}",
            "shove the {obj} over to the {dir}",
            "move the {obj} to the {dir} by pushing it",
        ),
        ("give the {obj} a push to the {dir}", "sweep the {obj} over to the {dir}"),
    ),
    "stack": (
        (
            "stack the {obj} on the {base}",
            "put the {obj} on top of the {base}",
            "place the {obj} onto the {base}",
            "pile the {obj} on the {base}",
            "set the {obj} on top of the {base}",
            "pick up the {obj} and stack it on the {base}",
        ),
        ("build a tower with the {obj} on the {base}", "rest the {obj} on top of the {base}"),
    ),
    "rotate": (
        (
            "rotate the {obj} to the {dir}",
            "turn the {obj} to the {dir}",
            "twist the {obj} to the {dir}",
            "spin the {obj} to the {dir}",
            "rotate the {obj} a bit to the {dir}",
            "turn the {obj} around to the {dir}",
        ),
        ("give the {obj} a turn to the {dir}", "swivel the {obj} to the {dir}"),
    ),
    "ownership": (
        (
            "pick up my {alias}",
            "lift my {alias}",
            "grab my {alias}",
            "please pick up my {alias}",
            "can you lift my {alias}",
            "take my {alias} and hold it up",
        ),
        ("get my {alias} up for me", "raise my {alias} off the table"),
    ),
    "preference": (
        (
            "put the {obj} where i like",
            "place the {obj} where i like it",
            "move the {obj} to my favorite spot",
            "put the {obj} in my usual place",
            "set the {obj} down where i like things",
            "take the {obj} to where i like it",
        ),
        ("bring the {obj} to my preferred place", "leave the {obj} where i like it"),
    ),
    "compound": (
        (
            "put my {alias} where i like",
            "place my {alias} where i like it",
            "move my {alias} to my favorite spot",
            "put my {alias} in my usual place",
            "take my {alias} to where i like it",
            "pick up my {alias} and put it where i like",
        ),
        ("bring my {alias} to my preferred place", "leave my {alias} where i like it"),
    ),
    "two_stage/0": (
        (
            "put my {alias} on the tray",
            "place my {alias} on the tray",
            "move my {alias} onto the tray",
            "pick up my {alias} and put it on the tray",
            "set my {alias} down on the tray",
            "take my {alias} over to the tray",
        ),
        ("bring my {alias} to the tray", "drop my {alias} off on the tray"),
    ),
    "two_stage/1": (
        (
            "then put the {other} where i like",
            "now put the {other} where i like",
            "next place the {other} where i like it",
            "then move the {other} to my favorite spot",
            "after that put the {other} in my usual place",
            "and now take the {other} to where i like it",
        ),
        ("then bring the {other} to my preferred place", "next leave the {other} where i like it"),
    ),
}


def check_key(key: str) -> str:
    if key not in TEMPLATES:
        raise ValueError(f"phrasing key must be one of {tuple(TEMPLATES)}, got {key!r}")
    return key


def templates(key: str, split: str = "train") -> tuple[str, ...]:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return TEMPLATES[check_key(key)][SPLITS.index(split)]


def slots(template: str) -> set[str]:
    return {name for _, name, _, _ in string.Formatter().parse(template) if name}


def render(
    key: str, values: dict[str, str], rng: np.random.Generator, split: str = "train"
) -> tuple[str, str]:
    """A random `split` phrasing for `key` with `values` filled in, and its id 'key#i'.

    The index counts training templates first, then held-out ones, so an id names one
    template whichever split it came from.
    """
    choices = templates(key, split)
    i = int(rng.integers(len(choices)))
    missing = slots(choices[i]) - set(values)
    if missing:
        raise ValueError(f"{key} template {choices[i]!r} needs slots {sorted(missing)}")
    offset = 0 if split == "train" else len(templates(key, "train"))
    return choices[i].format(**values), f"{key}#{i + offset}"


def split_id(template_id: str) -> tuple[str, int]:
    """A template id from `render` as (phrasing key, template index); sorts in template order."""
    key, i = template_id.rsplit("#", 1)
    return key, int(i)


def is_held_out(template_id: str) -> bool:
    """Whether a template id from `render` names a held-out phrasing."""
    key, i = split_id(template_id)
    return i >= len(templates(key, "train"))


def template(template_id: str) -> str:
    """The template a template id from `render` names, its slots unfilled."""
    key, i = split_id(template_id)
    return (*templates(key, "train"), *templates(key, "held_out"))[i]
