"""Status events on /vlas/status: the schema, with no rclpy, so cores can build events too.

Every event is one JSON object: {"stamp", "node", "level", "event", ...details}. Levels are
"info", "warn" and "error"; `event` is a short snake_case name a test or a person can grep.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from typing import Any

LEVELS = ("info", "warn", "error")


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return _jsonable(value.tolist())
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)


def make_event(node: str, event: str, level: str = "info", **details: Any) -> dict:
    if level not in LEVELS:
        raise ValueError(f"status level must be one of {LEVELS}, got {level!r}")
    return {"stamp": time.time(), "node": node, "level": level, "event": event, **details}


def encode_event(evt: dict) -> str:
    return json.dumps(_jsonable(evt), allow_nan=False)


def decode_event(text: str) -> dict:
    evt = json.loads(text)
    if not isinstance(evt, dict) or "event" not in evt:
        raise ValueError(f"not a status event: {text[:80]!r}")
    return evt


class EventCounter(Counter):
    """Counts events by name (rejected commands, bad clips...): reported in status events."""

    def bump(self, event: str) -> int:
        self[event] += 1
        return self[event]
