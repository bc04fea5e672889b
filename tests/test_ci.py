"""``.ci/run``'s two machine states, checked without running it (it apt-installs): the PATH of its first run
hides Graphviz and Chromium (and only them), and the skip reasons it looks for are the tests' own."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CI = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
FUNCTION = re.search(r"^path_without_optional\(\) \{\n.*?^\}\n", CI, re.S | re.M).group(0)
OPTIONAL = re.search(r"^OPTIONAL_PROGRAMS=\(([^)]*)\)", CI, re.M).group(1)


@pytest.mark.skipif(shutil.which("bash") is None, reason="bash not installed")
def test_the_first_run_finds_every_program_but_graphviz_and_chromium(tmp_path):
    fake = tmp_path / "fake"
    fake.mkdir()
    for name in ("dot", "chromium", "chromium-browser", "kept-tool"):
        (fake / name).write_text(f"#!/bin/sh\necho {name} \"$@\"\n")
        (fake / name).chmod(0o755)
    script = (f"set -euo pipefail\nOPTIONAL_PROGRAMS=({OPTIONAL})\n{FUNCTION}\n"
              f'export PATH="{fake}:$PATH"\npath_without_optional "{tmp_path}/bin"\nexport PATH="{tmp_path}/bin"\n'
              'for p in dot chromium chromium-browser; do if command -v "$p"; then echo "found $p"; fi; done\n'
              'kept-tool "a b" c\npython3 -c "import shutil, sys; print(sys.executable, shutil.which(\'dot\'))"\n')
    done = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert not [line for line in lines if line.startswith("found")], lines      # hidden from PATH
    assert lines[0] == "kept-tool a b c"                                         # the rest runs, arguments intact
    executable, dot = lines[1].split()
    assert dot == "None" and not executable.startswith(str(tmp_path))   # python3 runs as itself (a venv keeps working)


def test_the_skip_reasons_ci_checks_are_the_tests_own():
    tests = (ROOT / "tests" / "test_visualization.py").read_text(encoding="utf-8")
    reasons = set(re.findall(r'reason="([^"]+)"', tests))
    for variable in ("SKIP_GRAPHVIZ", "SKIP_CHROMIUM"):
        pattern = re.search(rf"^{variable}='SKIPPED \.\*([^']+)'", CI, re.M).group(1)
        assert pattern in reasons, (variable, pattern, reasons)
    first_run = re.search(r'^\(export PATH="\$WORK/bin"; eval "\$TEST_COMMAND"\)', CI, re.M)
    assert first_run, "the first run is the README's test command on the PATH without the optional programs"
