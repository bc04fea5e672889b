"""Stated tolerances equal to the ones the code uses (issue 28): where a tolerance is a named constant,
the text that states it quotes the constant's value, and the tests that apply it use the name, not a
re-typed number. Each check fails when the text and the code drift apart.

- ``tests/test_lmi_continuity.py`` states the solver tolerance of the designs it measures:
  ``systems.lmi_solve.CLARABEL_TOL`` (what ``clarabel_options`` passes, tests/test_lmi_retries.py).
- ``tests/certificate_check.py`` states its ``BOUND_RTOL``, ``BOUND_ROUNDING`` and ``V1_RTOL`` and the
  library allowance its ``BOUND_RTOL`` mirrors (``systems.lmi_certificate.BOUND_RTOL``).
- docs/decisions.md item 52 states ``LOGGED_GAIN_RTOL`` (tests/scipy_oracles.py), and every test that
  compares a gain logged in a CSV with a SciPy oracle passes that name as ``rtol``.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import certificate_check
import systems.lmi_certificate as lmi_certificate
from scipy_oracles import LOGGED_GAIN_RTOL
from systems.lmi_solve import CLARABEL_TOL

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
LOGGED_GAIN_TESTS = ("test_contact_run.py", "test_robot_run.py", "test_panda_contact_pipeline.py")


def stated(value: float) -> str:
    """A tolerance as the texts write it: 1e-8, 1e-6, 2e-9."""
    mantissa, exponent = f"{value:.0e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def docstring(path: Path) -> str:
    return ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""


def test_stated_renders_like_the_texts():
    assert [stated(v) for v in (1e-8, 1e-6, 2e-9, 1e-10)] == ["1e-8", "1e-6", "2e-9", "1e-10"]


def test_continuity_test_states_the_designs_solver_tolerance():
    text = docstring(TESTS / "test_lmi_continuity.py")
    assert f"``systems.lmi_solve.CLARABEL_TOL`` = {stated(CLARABEL_TOL)}" in text
    # no other solver tolerance is claimed for the designs
    assert not re.search(r"tol(erance)?s? (at |of )?1e-\d+", text.replace(stated(CLARABEL_TOL), "")), text


def test_certificate_check_states_its_tolerances():
    text = " ".join(docstring(TESTS / "certificate_check.py").split())
    for name in ("BOUND_RTOL", "BOUND_ROUNDING", "V1_RTOL"):
        assert f"{name} = {stated(getattr(certificate_check, name))}" in text, name
    # the allowance it states as its origin is the library's
    assert "``systems.lmi_certificate.BOUND_RTOL``" in text
    assert certificate_check.BOUND_RTOL == lmi_certificate.BOUND_RTOL


def _decision(number: int) -> str:
    text = (ROOT / "docs" / "decisions.md").read_text(encoding="utf-8")
    match = re.search(rf"^{number}\. (.*?)(?=^\d+\. )", text, flags=re.S | re.M)
    assert match, f"decision {number} not found"
    return " ".join(match.group(1).split())


def test_decision_52_states_the_logged_gain_tolerance_the_tests_use():
    text = _decision(52)
    assert f"Logged LQR / contact-oracle gains against SciPy built in the test: {stated(LOGGED_GAIN_RTOL)}" in text
    assert "`LOGGED_GAIN_RTOL`" in text


def test_every_logged_gain_comparison_uses_the_named_tolerance():
    for name in LOGGED_GAIN_TESTS:
        tree = ast.parse((TESTS / name).read_text(encoding="utf-8"))
        calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
                 and isinstance(node.func, ast.Attribute) and node.func.attr == "assert_allclose"
                 and node.args and isinstance(node.args[0], ast.Name) and node.args[0].id == "logged"]
        assert calls, f"{name}: no assert_allclose(logged, ...) found"
        for call in calls:
            rtol = {keyword.arg: keyword.value for keyword in call.keywords}.get("rtol")
            assert isinstance(rtol, ast.Name) and rtol.id == "LOGGED_GAIN_RTOL", \
                f"{name}:{call.lineno}: rtol must be LOGGED_GAIN_RTOL, got {ast.unparse(rtol) if rtol else None}"
