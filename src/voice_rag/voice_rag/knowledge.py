"""Personal knowledge of one speaker and the exact text the policy sees for it.

The data generator renders training knowledge with `render_knowledge` too, so training and
run time agree to the character. The text is short (the policy has a small context), lower
case, first person and in a fixed order: ownership sorted by alias, preferences sorted by
key, then free-text notes in the order they were added.

    k = Knowledge(ownership=[Ownership("blue cup")], preferences=[Preference("place", "left")])
    render_knowledge(k)  # 'my cup is the blue cup. i like things put on the left.'

Plain-dict form (JSON export, data generation):
    {"ownership": [{"object": "blue cup", "alias": "cup"}],
     "preferences": [{"key": "place", "value": "left"}],
     "notes": ["i am left handed."]}
Object names are whatever the scene calls its objects ("blue cup", "red block"); the
renderer does not restrict them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

# How each preference key is said; any other key renders as "my <key> is <value>".
PREFERENCE_TEMPLATES = {
    "place": "i like things put on the {value}",
    "color": "my favorite color is {value}",
}
MAX_CHARS = 240  # whole sentences beyond this are dropped, the last first


class KnowledgeError(ValueError):
    """A knowledge entry that cannot be stored or rendered."""


def _clean(text: str, what: str) -> str:
    text = re.sub(r"\s+", " ", str(text)).strip().lower()
    if not text:
        raise KnowledgeError(f"{what} must not be empty")
    return text


@dataclass(frozen=True)
class Ownership:
    """The speaker owns `object` ("blue cup") and calls it `alias` ("cup", default: last word)."""

    object: str
    alias: str = ""

    def __post_init__(self):
        obj = _clean(self.object, "ownership object")
        object.__setattr__(self, "object", obj)
        alias = _clean(self.alias, "alias") if self.alias.strip() else obj.split()[-1]
        object.__setattr__(self, "alias", alias)

    def sentence(self) -> str:
        return f"my {self.alias} is the {self.object}."


@dataclass(frozen=True)
class Preference:
    """A preference such as key "place", value "left"."""

    key: str
    value: str

    def __post_init__(self):
        object.__setattr__(self, "key", _clean(self.key, "preference key"))
        object.__setattr__(self, "value", _clean(self.value, "preference value"))

    def sentence(self) -> str:
        template = PREFERENCE_TEMPLATES.get(self.key)
        text = template.format(value=self.value) if template else f"my {self.key} is {self.value}"
        return text + "."


@dataclass
class Knowledge:
    """Everything stored about one speaker that the policy may use."""

    ownership: list[Ownership] = field(default_factory=list)
    preferences: list[Preference] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "ownership": [{"object": o.object, "alias": o.alias} for o in self.ownership],
            "preferences": [{"key": p.key, "value": p.value} for p in self.preferences],
            "notes": list(self.notes),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Knowledge:
        unknown = set(data) - {"ownership", "preferences", "notes"}
        if unknown:
            raise KnowledgeError(f"unknown knowledge fields {sorted(unknown)}")
        try:
            return cls(
                ownership=[
                    Ownership(d["object"], d.get("alias", "")) for d in data.get("ownership", [])
                ],
                preferences=[Preference(d["key"], d["value"]) for d in data.get("preferences", [])],
                notes=[_clean(n, "note") for n in data.get("notes", [])],
            )
        except (KeyError, TypeError, AttributeError) as exc:
            raise KnowledgeError(f"malformed knowledge entry: {exc!r}") from exc


def _note_sentence(note: str) -> str:
    note = _clean(note, "note")
    return note if note[-1] in ".!?" else note + "."


def knowledge_sentences(knowledge: Knowledge | dict) -> list[str]:
    if isinstance(knowledge, dict):
        knowledge = Knowledge.from_dict(knowledge)
    owned = {o.alias: o for o in knowledge.ownership}  # a later entry for an alias wins
    prefs = {p.key: p for p in knowledge.preferences}
    return (
        [owned[a].sentence() for a in sorted(owned)]
        + [prefs[k].sentence() for k in sorted(prefs)]
        + [_note_sentence(n) for n in knowledge.notes]
    )


def render_knowledge(knowledge: Knowledge | dict | None, max_chars: int = MAX_CHARS) -> str:
    """The knowledge text exactly as the policy sees it; '' for no knowledge."""
    if knowledge is None:
        return ""
    sentences = knowledge_sentences(knowledge)
    while sentences and len(" ".join(sentences)) > max_chars:
        sentences.pop()
    return " ".join(sentences)
