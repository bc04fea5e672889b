"""docs/architecture.md names every module of ``systems/`` and ``diagrams/`` (each ``.py`` file but the
packages' ``__init__.py``) as its path in backquotes (a row of its "Modules" table), so the map stays true
when a module is added, moved or split."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("systems", "diagrams")


def modules_missing_from(root: Path, text: str) -> list[str]:
    """The module paths (relative to ``root``, ``/``-separated) under :data:`PACKAGES` that ``text`` does
    not name as a backquoted path."""
    named = set(re.findall(r"`([\w./]+\.py)`", text))
    paths = sorted(path.relative_to(root).as_posix() for package in PACKAGES
                   for path in (root / package).rglob("*.py") if path.name != "__init__.py")
    return [path for path in paths if path not in named]


def test_architecture_names_every_module():
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert modules_missing_from(ROOT, text) == []


def test_a_planted_module_is_reported(tmp_path):
    """The check itself: a module the document does not name is reported, by its path (also in a
    sub-package), and naming it (backquoted, anywhere in a row) clears it; a name without the
    backquotes or without its folder does not count."""
    for relative in ("systems/__init__.py", "systems/arm.py", "diagrams/run/__init__.py",
                     "diagrams/run/planted.py", "systems/qlearning/planted_block.py"):
        (tmp_path / relative).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / relative).write_text("")
    text = "| `systems/arm.py` | ... |\n| diagrams/run/planted.py | `planted_block.py` |\n"
    assert modules_missing_from(tmp_path, text) == ["diagrams/run/planted.py", "systems/qlearning/planted_block.py"]
    text += "| `diagrams/run/planted.py`, `systems/qlearning/planted_block.py` | ... |\n"
    assert modules_missing_from(tmp_path, text) == []
