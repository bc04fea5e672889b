"""Without the ``[robots]`` extra (``example-robot-data``) the test modules that use the Panda skip its
tests, saying why, and nothing errors: those modules run in a subprocess whose interpreter, and every
interpreter it starts, has the package hidden (``tests/robots_hidden/sitecustomize.py``: the package
lookup of ``systems.robot`` fails as on a machine without it).

Mutation check: before the shared marker (``tests/robots.py``), ``test_contact_medium``,
``test_force_estimate``, ``test_panda_contact_pipeline``, ``test_robot_contact_diagram`` and
``test_benchmark``'s ``--quick`` run errored or failed here (RobotLoadError) instead of skipping."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from tests.robots import REASON

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
# tests of those modules that never load an arm of the package and take most of the time (85 of 125 s
# measured): the two-link arm's pipeline runs and the contact learner on sampled data; and test_cli.py's
# input checks of the two-link CLI (its one mention of the Panda is an expected error line; ~100 of the
# remaining 172 s, measured under load: a subprocess each), all but its tests that name a robot
NOT_PANDA = "not two_link and not learner_with_an_offset_term and not (test_cli and not robot)"


def panda_modules() -> list[Path]:
    """Every test module that mentions the Panda (its loading, its scenario or its script option)."""
    return [path for path in sorted(TESTS.glob("test_*.py"))
            if path.name != Path(__file__).name and re.search("panda", path.read_text(encoding="utf-8"), re.I)]


def test_without_example_robot_data_the_panda_tests_skip_with_the_reason():
    modules = panda_modules()
    assert len(modules) >= 10, [path.name for path in modules]
    env = dict(os.environ, MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(TESTS / "robots_hidden"), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    process = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs", "-k", NOT_PANDA,
                              *map(str, modules)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    output = process.stdout + process.stderr
    failures = [line for line in output.splitlines() if line.startswith(("FAILED", "ERROR", "E "))]
    assert process.returncode == 0, "\n".join(failures[:40]) or output[-4000:]
    skipped = [line for line in output.splitlines() if line.startswith("SKIPPED")]
    count = sum(int(re.match(r"SKIPPED \[(\d+)\]", line).group(1)) for line in skipped)
    assert count >= 40, output[-4000:]                        # every Panda test of those modules
    assert all(line.endswith(REASON) for line in skipped), skipped
    summary = output.strip().splitlines()[-1]
    assert "error" not in summary and "failed" not in summary, summary
