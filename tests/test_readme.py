"""The README's topic and parameter tables match the code that defines them."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tables_module():
    spec = importlib.util.spec_from_file_location(
        "readme_tables", ROOT / "scripts/readme_tables.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_readme_tables_are_up_to_date():
    mod = _tables_module()
    text = (ROOT / "README.md").read_text()
    assert mod.replace_in(text) == text, "run: python scripts/readme_tables.py --write"
