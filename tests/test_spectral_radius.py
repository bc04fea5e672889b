"""One spectral radius (issue 28): ``systems.linalg.spectral_radius`` against closed forms, and a
source scan of ``systems/``, ``diagrams/``, ``scripts/`` that refuses any other ``max |eig|``.

The scan parses every module and reports an eigenvalue call (``eigvals``, ``eig``, ``eigvalsh``)
whose result reaches a magnitude (``abs``, ``np.abs``, ``np.absolute``: the ``|eig|`` of a spectral
radius, whatever takes the max after it) in the same expression, through a name it was assigned to
in the same function, or through a comprehension drawing from either (``max(abs(e) for e in eigs)``).
A ``for`` loop over the eigenvalues is a per-mode test, not a radius, and ``max`` alone is none
either (``max(0, lambda_max)`` is a clamp). The one home, ``systems/linalg.py``, is exempt.

On the tree before the one home (main at 4b0f6fd) the scan reports exactly the copies it was written
for: ``systems/lmi.py`` (the old home), ``systems/lmi_sector.py`` (2), ``systems/fixed_impedance.py``,
``diagrams/wiring/robot.py``, ``diagrams/wiring/full.py`` (2), ``scripts/solve_lmi.py``;
:func:`test_the_scan_sees_every_form_of_an_inline_copy` keeps it from going blind.
"""
from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np

import systems.lmi as lmi
from systems.linalg import spectral_radius

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("systems", "diagrams", "scripts")
HOME = Path("systems") / "linalg.py"
EIGEN_CALLS = {"eigvals", "eig", "eigvalsh"}
MAGNITUDE_CALLS = {"abs", "absolute"}


def _called_name(node: ast.Call) -> str | None:
    function = node.func
    if isinstance(function, ast.Name):
        return function.id
    if isinstance(function, ast.Attribute):
        return function.attr
    return None


def _eigen_calls(node: ast.AST) -> list[ast.Call]:
    return [sub for sub in ast.walk(node) if isinstance(sub, ast.Call) and _called_name(sub) in EIGEN_CALLS]


def _names(node: ast.AST) -> set[str]:
    return {sub.id for sub in ast.walk(node) if isinstance(sub, ast.Name) and isinstance(sub.ctx, ast.Load)}


def _scopes(tree: ast.Module) -> list[ast.AST]:
    return [tree] + [node for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                                          ast.Lambda))]


def inline_spectral_radii(source: str) -> list[int]:
    """Line numbers where an eigenvalue call's result reaches a magnitude (module docstring)."""
    tree = ast.parse(source)
    lines: set[int] = set()
    for scope in _scopes(tree):
        eigen_names = set()            # names assigned an eigenvalue call (eigs = np.linalg.eigvals(A))
        for node in ast.walk(scope):
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call) and _eigen_calls(node.value):
                eigen_names |= {target.id for target in node.targets if isinstance(target, ast.Name)}
        for node in ast.walk(scope):   # ... and the names a comprehension draws from them (e for e in eigs)
            if isinstance(node, ast.comprehension) and (_eigen_calls(node.iter) or _names(node.iter) & eigen_names):
                eigen_names |= {sub.id for sub in ast.walk(node.target) if isinstance(sub, ast.Name)}
        for node in ast.walk(scope):
            if not (isinstance(node, ast.Call) and _called_name(node) in MAGNITUDE_CALLS):
                continue
            if _eigen_calls(node) or (_names(node) & eigen_names):
                lines.add(node.lineno)
    return sorted(lines)


def scan(root: Path) -> dict[str, list[int]]:
    """Every module under ``root``'s scanned folders with an inline spectral radius, and its lines."""
    found = {}
    for folder in SCANNED:
        for path in sorted((root / folder).rglob("*.py")):
            relative = path.relative_to(root)
            if relative == HOME:
                continue
            lines = inline_spectral_radii(path.read_text(encoding="utf-8"))
            if lines:
                found[str(relative)] = lines
    return found


def test_no_inline_spectral_radius_outside_its_home():
    assert scan(ROOT) == {}, "use systems.linalg.spectral_radius (one home) instead of max |eig| at these lines"


def test_the_scan_sees_every_form_of_an_inline_copy():
    """Planted copies in every form the scan is meant to see are found; eigenvalue uses that are no
    spectral radius (recorded eigenvalues, a per-mode test in a loop) are not."""
    copies = {
        "float(np.max(np.abs(np.linalg.eigvals(A))))": 1,
        "max(abs(np.linalg.eigvals(A)))": 1,
        "np.abs(np.linalg.eigvals(A)).max()": 1,
        "np.max(np.abs(np.linalg.eigvals(stack)), axis=1)": 1,
        "np.amax(np.absolute(np.linalg.eig(A)[0]))": 1,
        "def f(A):\n    eigs = np.linalg.eigvals(A)\n    return max(abs(e) for e in eigs)": 3,
        "rho = max(abs(e) for e in np.linalg.eigvals(A))": 1,
        "from numpy.linalg import eigvals\nrho = max(abs(eigvals(A)))": 2,
    }
    for source, line in copies.items():
        assert inline_spectral_radii(source) == [line], source
    harmless = [
        "record = {'eigenvalues': np.linalg.eigvals(A).tolist()}",
        "for value in np.linalg.eigvals(A):\n    if abs(value) < 1.0:\n        continue",
        "lam_max = float(np.linalg.eigvalsh(S)[-1])",
        "bound = math.sqrt(max(0.0, float(np.linalg.eigvalsh(S)[-1])))",
        "worst = max(float(np.linalg.eigvalsh(-M)[-1]) for M in mats)",
        "radius = spectral_radius(A)",
    ]
    for source in harmless:
        assert inline_spectral_radii(source) == [], source


def test_spectral_radius_against_closed_forms():
    # r R(theta): eigenvalues r exp(+-i theta), radius r
    r, theta = 0.7, 0.9
    rotation = r * np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    assert abs(spectral_radius(rotation) - r) <= 4 * np.finfo(float).eps
    # a triangular matrix: its diagonal; a Jordan block keeps the radius of its eigenvalue
    assert spectral_radius([[0.5, 3.0], [0.0, -1.25]]) == 1.25
    assert spectral_radius([[-2.0, 1.0], [0.0, -2.0]]) == 2.0
    assert isinstance(spectral_radius(rotation), float)
    assert spectral_radius(np.zeros((0, 0))) == 0.0
    # a stack (k, n, n): one radius per matrix, the same as one at a time
    stack = np.stack([rotation, np.diag([0.25, -0.75]), 2.0 * np.eye(2)])
    np.testing.assert_allclose(spectral_radius(stack), [r, 0.75, 2.0], rtol=4 * np.finfo(float).eps)
    assert spectral_radius(stack).shape == (3,)
    assert spectral_radius(np.zeros((4, 0, 0))).shape == (4,)


def test_spectral_radius_is_importable_from_systems_lmi_as_documented():
    assert lmi.spectral_radius is spectral_radius
