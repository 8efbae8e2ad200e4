#!/usr/bin/env python3
"""The README's topic and parameter tables, generated from the code that defines them.

    python scripts/readme_tables.py            # print the tables
    python scripts/readme_tables.py --write    # replace them in README.md

The topic contract (vlas_common.topics) and each node's parameter schema (a frozen dataclass
of `vlas_common.params.param` fields) are the one source of truth; tests/test_readme.py
fails when README.md is out of date with them.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"
BEGIN, END = "<!-- tables:begin (scripts/readme_tables.py) -->", "<!-- tables:end -->"

# (package, executable, module, parameter schema)
NODES = (
    ("sim_bridge", "sim_node", "sim_bridge.sim_node", "SimParams"),
    ("ur5_driver_stub", "ur5_driver_stub", "ur5_driver_stub.driver", "DriverParams"),
    ("vlas_policy", "detokenizer_node", "vlas_policy.detokenizer", "DetokenizerParams"),
    ("vlas_policy", "policy_node", "vlas_policy.policy_node", "PolicyParams"),
    ("voice_rag", "voice_rag_node", "voice_rag.voice_rag_node", "VoiceRagParams"),
    ("vlas_speech", "audio_capture", "vlas_speech.audio_capture_node", "CaptureParams"),
)


def _default(f: dataclasses.Field) -> str:
    value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if isinstance(value, float) and math.isnan(value):
        return "NaN"
    return f"`{value!r}`" if value != "" else "`''`"


def topic_table() -> str:
    from vlas_common import topics

    rows = ["| topic | type | meaning |", "|---|---|---|"]
    rows += [f"| `{t.name}` | {t.type_name} | {t.meaning} |" for t in topics.ALL_TOPICS]
    return "\n".join(rows)


def param_tables() -> str:
    out = []
    for package, exe, module, schema in NODES:
        cls = getattr(importlib.import_module(module), schema)
        out += [
            f"**{package} / {exe}** (`{module}.{schema}`)",
            "",
            "| parameter | default | meaning |",
            "|---|---|---|",
        ]
        for f in dataclasses.fields(cls):
            desc = f.metadata.get("description", "").replace("|", "\\|")
            out.append(f"| `{f.name}` | {_default(f)} | {desc} |")
        out.append("")
    return "\n".join(out).rstrip()


def tables() -> str:
    return f"{BEGIN}\n### Topics\n\n{topic_table()}\n\n### Parameters\n\n{param_tables()}\n{END}"


def replace_in(text: str) -> str:
    start, end = text.index(BEGIN), text.index(END) + len(END)
    return text[:start] + tables() + text[end:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", action="store_true", help="rewrite the tables in README.md")
    args = ap.parse_args(argv)
    if args.write:
        README.write_text(replace_in(README.read_text()))
    else:
        print(tables())
    return 0


if __name__ == "__main__":
    sys.exit(main())
