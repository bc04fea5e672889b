"""Affine matrix functions of a packed decision vector as Drake LMI constraints (docs/theory.md §7, §11).

Shared by the vertex-form design (``systems.lmi``) and the sector-form design (``systems.lmi_sector``).
An LMI is written once, as a Python function ``assemble(vars) -> [M_1, M_2, ...]`` of named matrices
(:class:`Layout`), affine in them. Its Drake form ``M_j(x) = F0 + sum_i x_i F_i`` is recovered by
probing at ``x = 0`` and at every unit vector ``e_i`` -- all probes in one call: ``vars`` then holds
stacks ``(1 + size, rows, cols)``, so ``assemble`` is written with broadcasting operations (``@``,
:func:`block`, :func:`block_diag`, :func:`transpose`) and the same function evaluates one point
(2-D matrices) for the numpy checks. Each probe's arithmetic is the one a single evaluation does
(elementwise, or one ``matmul`` per matrix of the stack), so the coefficients do not depend on how
many probes share the call.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

__all__ = ["Layout", "affine_lmis", "lmi_program", "block", "block_diag", "sym", "transpose", "parabola_vertex",
           "refined_lam", "selection_weights"]


def transpose(matrix: np.ndarray) -> np.ndarray:
    """Transpose of a matrix or of each matrix of a stack ``(..., rows, cols)``."""
    return np.swapaxes(matrix, -1, -2)


def sym(matrix: np.ndarray) -> np.ndarray:
    """Symmetric part ``(M + M') / 2`` of a matrix or of each matrix of a stack."""
    return 0.5 * (matrix + transpose(matrix))


def block(rows: list[list[np.ndarray]]) -> np.ndarray:
    """``np.block`` of matrices and stacks of matrices: 2-D blocks are repeated along the stack."""
    blocks = [np.asarray(entry, dtype=float) for row in rows for entry in row]
    lead = np.broadcast_shapes(*[entry.shape[:-2] for entry in blocks])
    return np.block([[entry if np.shape(entry)[:-2] == lead else np.broadcast_to(entry, lead + np.shape(entry)[-2:])
                      for entry in row] for row in rows])


def block_diag(*blocks: np.ndarray) -> np.ndarray:
    """Block-diagonal matrix (or stack of them, see :func:`block`) of square or rectangular blocks."""
    blocks = [np.asarray(entry, dtype=float) for entry in blocks]
    lead = np.broadcast_shapes(*[entry.shape[:-2] for entry in blocks])
    out = np.zeros(lead + (sum(entry.shape[-2] for entry in blocks), sum(entry.shape[-1] for entry in blocks)))
    row = col = 0
    for entry in blocks:
        out[..., row:row + entry.shape[-2], col:col + entry.shape[-1]] = entry
        row, col = row + entry.shape[-2], col + entry.shape[-1]
    return out


class Layout:
    """Decision vector layout: named symmetric matrices (upper triangle, row by row), diagonal
    matrices (the diagonal), full matrices (row-major) and scalars, in the order they are added."""

    def __init__(self):
        self.size = 0
        self.entries: dict[str, tuple] = {}

    def add_sym(self, name: str, n: int):
        iu = np.triu_indices(n)
        self.entries[name] = ("sym", n, self.size, iu)
        self.size += len(iu[0])

    def add_diag(self, name: str, n: int):
        self.entries[name] = ("diag", n, self.size)
        self.size += n

    def add_full(self, name: str, rows: int, cols: int):
        self.entries[name] = ("full", (rows, cols), self.size)
        self.size += rows * cols

    def add_scalar(self, name: str):
        self.entries[name] = ("scalar", self.size)
        self.size += 1

    def index(self, name: str) -> int:
        """Position of the first entry of ``name`` in the decision vector."""
        return self.entries[name][2] if self.entries[name][0] != "scalar" else self.entries[name][1]

    def probes(self) -> np.ndarray:
        """The probe points ``[0; e_1; ...; e_size]``, shape ``(1 + size, size)``."""
        return np.vstack([np.zeros((1, self.size)), np.eye(self.size)])

    def unpack(self, x: np.ndarray) -> dict:
        """The named matrices and scalars of ``x`` (size,); of a stack ``x`` (k, size): stacks
        ``(k, rows, cols)`` of matrices and ``(k, 1, 1)`` of scalars (they broadcast like a scalar)."""
        if np.ndim(x) == 1:
            return {name: float(value[0, 0, 0]) if self.entries[name][0] == "scalar" else value[0]
                    for name, value in self.unpack(np.asarray(x)[None, :]).items()}
        k = x.shape[0]
        out = {}
        for name, entry in self.entries.items():
            if entry[0] == "sym":
                _, n, start, iu = entry
                M = np.zeros((k, n, n))
                M[:, iu[0], iu[1]] = x[:, start:start + len(iu[0])]
                out[name] = M + transpose(np.triu(M, 1))
            elif entry[0] == "diag":
                _, n, start = entry
                M = np.zeros((k, n, n))
                M[:, np.arange(n), np.arange(n)] = x[:, start:start + n]
                out[name] = M
            elif entry[0] == "full":
                _, shape, start = entry
                out[name] = x[:, start:start + shape[0] * shape[1]].reshape((k,) + shape)
            else:
                out[name] = x[:, entry[1]].reshape(k, 1, 1)
        return out


def affine_lmis(layout: Layout, assemble: Callable[[dict], list[np.ndarray]]) -> list[tuple[list[np.ndarray], np.ndarray]]:
    """Turn an affine matrix-valued function of the decision vector into Drake ``F`` lists.

    ``assemble(vars) -> [M_1(x), ...]`` must be affine in ``x``; each ``M_j = F0 + sum x_i F_i`` is
    recovered by probing with the zero vector and the unit vectors, all in one call on the stacks of
    :meth:`Layout.probes` (module docstring). ``F0 = M_j(0)``, ``F_i = M_j(e_i) - M_j(0)``, both
    symmetrised; only the ``i`` with ``F_i != 0`` are kept. Returns, per matrix, ``(F list, indices of x used)``.
    """
    probes = layout.probes()
    out = []
    for M in assemble(layout.unpack(probes)):
        M = np.broadcast_to(M, (len(probes),) + M.shape[-2:])
        delta = M[1:] - M[0]
        used = np.flatnonzero(np.any(delta != 0.0, axis=(1, 2)))
        F = sym(np.concatenate([M[:1], delta[used]]))
        out.append((list(F), used))
    return out


def lmi_program(layout: Layout, assemble: Callable[[dict], list[np.ndarray]], keep_constant: bool = False):
    """A ``MathematicalProgram`` over the packed variables of ``layout`` (returns ``(prog, x)``) with one
    LMI ``M_j(x) >= 0`` per matrix of ``assemble`` (see :func:`affine_lmis`), in that order. A matrix
    that uses no variable is dropped, or with ``keep_constant`` kept visible to the solver (it is
    then feasible only if already PSD)."""
    from pydrake.solvers import MathematicalProgram

    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(layout.size, "x")
    for F, used in affine_lmis(layout, assemble):
        if len(used):
            prog.AddLinearMatrixInequalityConstraint(F, x[used])
        elif keep_constant:
            prog.AddLinearMatrixInequalityConstraint([F[0], np.zeros_like(F[0])], x[:1])
    return prog, x


# ----------------------------------------------------------------------------------------------
# the decay-rate rule both designs share (docs/theory.md §7, "selection rule")
# ----------------------------------------------------------------------------------------------
def parabola_vertex(points: Sequence[float], values: Sequence[float]) -> float | None:
    """Abscissa of the vertex of the parabola through three points ``(points[k], values[k])``.

    ``None`` when a value is not finite or the parabola is not convex (no interior minimum). The
    result is a smooth function of the six numbers where it is defined; the caller clips it.
    """
    (a, b, c), (fa, fb, fc) = points, values
    if not all(math.isfinite(v) for v in (fa, fb, fc)):
        return None
    # divided differences: f = fa + d1 (x - a) + d2 (x - a)(x - b)
    d1 = (fb - fa) / (b - a)
    d2 = ((fc - fb) / (c - b) - d1) / (c - a)
    if not d2 > 0.0:
        return None
    return 0.5 * (a + b) - 0.5 * d1 / d2


def _grid_vertex(grid: list[float], values: list[float], i: int) -> float:
    """Vertex of the parabola through three neighbouring finite grid points around the argmin ``i``
    (centred if possible, else the three on the finite side), clipped to their span; ``grid[i]``
    when no such parabola is convex."""
    for lo in (i - 1, i - 2, i):
        if lo < 0 or lo + 3 > len(grid):
            continue
        vertex = parabola_vertex(grid[lo:lo + 3], values[lo:lo + 3])
        if vertex is not None:
            return min(max(vertex, grid[lo]), grid[lo + 2])
    return grid[i]


def _stencil_vertex(value_of: Callable[[float], float], centre: float, half_width: float) -> float:
    """Vertex of the parabola through ``centre - h, centre, centre + h`` (h inside (0, 1)), clipped to
    that interval; the best finite point of the three when the parabola is not convex or a point is infeasible."""
    h = min(float(half_width), 0.5 * centre, 0.5 * (1.0 - centre))
    stencil = [centre - h, centre, centre + h]
    local = [value_of(v) for v in stencil]
    vertex = parabola_vertex(stencil, local)
    if vertex is not None:
        return min(max(vertex, stencil[0]), stencil[2])
    finite = [(f, v) for f, v in zip(local, stencil) if math.isfinite(f)]
    return min(finite)[1] if finite else centre


def refined_lam(value_of: Callable[[float], float], grid: Sequence[float], half_width: float) -> float | None:
    """The decay rate ``lam`` of a design: a deterministic parabolic rule with a fixed number of
    steps, so that the result moves continuously with the data (docs/theory.md §7).

    1. ``value_of`` on the fixed ``grid`` (sorted); ``i`` its argmin (``None`` if nothing is finite).
    2. ``lam1``: vertex of the parabola through three neighbouring finite grid points around ``i``.
    3. ``lam2``, ``lam3``: vertex of the parabola through ``c - h, c, c + h`` around ``c = lam1``
       (``h = half_width``), then around ``lam2`` with ``h / 2``, each clipped to its stencil.

    A flip of the coarse argmin (two grid values equal) moves ``lam1`` between the vertices of two
    nearby parabolas; steps 3 land near the same minimiser either way. ``value_of`` returns ``inf``
    for an infeasible ``lam``.
    """
    grid = sorted(float(v) for v in grid)
    values = [value_of(v) for v in grid]
    finite = [k for k, v in enumerate(values) if math.isfinite(v)]
    if not finite:
        return None
    i = int(np.argmin(values))
    lam = _grid_vertex(grid, values, i)
    for h in (half_width, 0.5 * half_width):
        lam = _stencil_vertex(value_of, lam, h)
    return lam


def selection_weights(layout: Layout, row_scales: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """Diagonal of the strictly convex selection cost ``sum_k weight_k x_k^2`` (docs/theory.md §7).

    Each named matrix contributes its squared Frobenius norm (off-diagonal entries of a symmetric
    matrix count twice); ``row_scales[name]`` (rows,) divides row ``i`` of a full matrix by
    ``row_scales[name][i]`` (e.g. torque rows by their linear-region margin) so that every block
    is of order one in the program's scaled coordinates. Shape ``(layout.size,)``.
    """
    row_scales = row_scales or {}
    weights = np.ones(layout.size)
    for name, entry in layout.entries.items():
        if entry[0] == "sym":
            _, n, start, iu = entry
            weights[start:start + len(iu[0])] = np.where(iu[0] == iu[1], 1.0, 2.0)
        elif entry[0] == "full" and name in row_scales:
            (rows, cols), start = entry[1], entry[2]
            scale = np.asarray(row_scales[name], dtype=float).reshape(rows, 1)
            weights[start:start + rows * cols] = np.broadcast_to(1.0 / scale**2, (rows, cols)).ravel()
    return weights
