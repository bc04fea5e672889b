"""The peak statement: a tighter bound on every joint's error than the invariant ellipsoid's, for a
disturbance class the calibration measures (docs/certificate.md, "The peak statement").

Plain numpy and SciPy (``scipy.optimize.linprog``); no ``LeafSystem``.

On the certificate ellipsoid E the loop of a design whose feedback ``K1`` never reaches a torque
limit (:func:`linear_on_ellipsoid`) is linear, exactly (F = Uf w + e measured as the nominal
model's residual, docs/theory.md §6): with x = (xi, w~),

    x(k+1) = A x(k) + B_w w(k) + B_d delta(k) + B_e e(k) + B_r r(k),    e_i(k) = C_i x(k) = (Cz xi(k))_i
    A = [[Phi + Gamma K1, Gamma K2 Uf], [0, Wf + K3 Uf]],  B_w = [Gamma K2 Uf + Uf; 0],
    B_d = [0; -I],  B_e = [I; -K3],  B_r = [Pi; 0],  C = [Cz, 0]                       (eq. 55-60)

(e: the plant's unmatched part of F; r = Pi rho: the reference's, ``diagrams.results.certificate.reference_mismatch``,
in the complement of range(Gamma), Pi its orthonormal basis ``systems.lmi_bounds.unmatched_basis``).

The class (:class:`DisturbanceClass`), from the entry sample k0 on: per component j,
``|w_j(k)| <= wbar_j``; every window sum of delta, ``|delta_j(k) + ... + delta_j(k + L - 1)| <= D_j(L)``
for the window lengths ``L`` of :data:`WINDOWS` (L = 1 is the per-sample bound dbar_j; for Wf = I
the window sum is the change of w_j over L samples, which the smooth lumped disturbance keeps far
below L dbar_j), the windows that begin before k0 counted from k0 (the input is taken as 0 before
k0: :func:`window_sums`); ``|e(k)|_2 <= ebar``, ``|r(k)|_2 <= rbar``.

Its worst-case peak, for an input of the class (0 before k0), is per joint i

    p_i = sum_j LP_ij + sum_j wbar_j sum_m |C_i A^m B_w e_j| + ebar sum_m |C_i A^m B_e|_2
          + rbar sum_m |C_i A^m B_r|_2 + tail_i          (|rho| = |r| <= rbar)

with LP_ij the largest ``sum_{m<H} h_ij(m) d(m)`` of the impulse response ``h_ij(m) = C_i A^m B_d e_j``
over one channel's window constraints (a linear program over a horizon of H samples, solved by
SciPy's HiGHS; the value used is the upper bound of its dual solution, valid whatever the solver's
accuracy, :func:`_channel_peak`) and ``tail_i`` the certified bound of the responses after H samples:
with ``rho = ||A||_Pbar < 1`` (the loop's contraction in the certificate's norm, computed) and
``|C_i x| <= b_i ||x||_Pbar`` (``b_i = sqrt(Cz_i Q1 Cz_i')``), ``sum_{m>=H} |C_i A^m B u| <= b_i
||A^H B u||_Pbar / (1 - rho)``.

Statement (hypotheses checked on a run by ``diagrams.results.peak_check``): if the state is in E at
the entry sample k0, the ellipsoid statement's hypotheses hold (so x(k) stays in E, where the loop
is linear), and the disturbance stays in the class from k0 on, then for every m >= 0

    |e_i(k0 + m)| <= min(b_i, p_i + b_i rho^m)

(x(k0 + m) = A^m x(k0) + the response to the inputs from k0 on: the first is at most b_i rho^m since
||x(k0)||_Pbar <= 1, the second at most p_i). From the settle sample m_s (the first with
``b_i rho^m <= SETTLE_FRACTION p_i`` for every joint) the bound is ``tight_i = p_i + b_i rho^m_s``,
within :data:`SETTLE_FRACTION` of the peak.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from systems.lmi_bounds import reach as bound_reach, unmatched_basis

__all__ = ["WINDOWS", "SETTLE_FRACTION", "TAIL_FRACTION", "DisturbanceClass", "PeakStatement", "linear_loop",
           "linear_on_ellipsoid", "peak_statement", "window_sums", "measure_class"]

WINDOWS = (1, 2, 4, 8, 16, 32, 64)    # window lengths L [samples] of the class (L = 1: the per-sample bound)
SETTLE_FRACTION = 0.01                 # the transient term is at most this fraction of the peak from m_s on
TAIL_FRACTION = 1e-6                   # the horizon H: rho^H <= TAIL_FRACTION (at least MIN_HORIZON samples)
MIN_HORIZON, MAX_HORIZON = 100, 1000   # a slower loop keeps H = 1000 and a larger (certified) tail
# HiGHS's tolerances for the channel LPs (its defaults are 1e-7), on the program scaled to O(1): the
# reported value is the dual bound, valid at any accuracy; these keep it within ~1e-8 of the primal one
LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


@dataclass(frozen=True)
class DisturbanceClass:
    """The class of the peak statement (module docstring): ``wbar`` (r,) [w units], ``window_bounds``
    (r, len(windows)) bounds on the window sums of delta, ``ebar``, ``rbar`` bounds on |e|_2, |r|_2
    (state units)."""

    wbar: np.ndarray
    window_bounds: np.ndarray
    ebar: float
    windows: tuple = WINDOWS
    rbar: float = 0.0

    def to_json_dict(self) -> dict:
        return {"windows": list(self.windows), "wbar": np.asarray(self.wbar, float).tolist(),
                "window_bounds": np.asarray(self.window_bounds, float).tolist(), "ebar": float(self.ebar),
                "rbar": float(self.rbar)}


def window_sums(delta: np.ndarray, windows=WINDOWS) -> np.ndarray:
    """``max_k |delta_j(k) + ... + delta_j(k + L - 1)|`` per component j and window L ((r, len(windows)))
    over the rows of ``delta`` (K, r), the signal taken as 0 before its first row: the windows that
    begin before it are its first 1 .. L-1 samples' sums (the class of the module docstring)."""
    delta = np.asarray(delta, dtype=float)
    prefix = np.vstack([np.zeros((1, delta.shape[1])), np.cumsum(delta, axis=0)])
    out = np.zeros((delta.shape[1], len(windows)))
    for column, L in enumerate(windows):
        heads = np.abs(prefix[1:min(L, len(prefix))])                 # windows that begin before the first row
        full = np.abs(prefix[L:] - prefix[:-L]) if L < len(prefix) else np.zeros((0, delta.shape[1]))
        both = np.vstack([heads, full])
        out[:, column] = np.max(both, axis=0) if len(both) else 0.0
    return out


def measure_class(w: np.ndarray, delta: np.ndarray, e: np.ndarray, r: np.ndarray, margin: float,
                  windows=WINDOWS) -> DisturbanceClass:
    """``margin`` x the class measured on one run's w (K, r), delta (K-1, r), e and r (K, N) (from its entry on)."""
    return DisturbanceClass(wbar=margin * np.max(np.abs(w), axis=0), window_bounds=margin * window_sums(delta, windows),
                            ebar=margin * float(np.max(np.linalg.norm(e, axis=1))), windows=tuple(windows),
                            rbar=margin * float(np.max(np.linalg.norm(r, axis=1))))


def linear_loop(design) -> tuple[np.ndarray, ...]:
    """(A, B_w, B_d, B_e, C) of the unsaturated loop of ``design`` (module docstring; B_r = [I; 0] is
    B_e without its observer rows)."""
    Phi, Gamma, K1, K2, K3, Wf, Uf, Cz = (np.asarray(getattr(design, k), dtype=float)
                                          for k in ("Phi", "Gamma", "K1", "K2", "K3", "Wf", "Uf", "Cz"))
    N, r = Uf.shape
    Y2 = Gamma @ K2 @ Uf
    A = np.block([[Phi + Gamma @ K1, Y2], [np.zeros((r, N)), Wf + K3 @ Uf]])
    B_w = np.vstack([Y2 + Uf, np.zeros((r, r))])
    B_d = np.vstack([np.zeros((N, r)), -np.eye(r)])
    B_e = np.vstack([np.eye(N), -K3])
    C = np.hstack([Cz, np.zeros((Cz.shape[0], r))])
    return A, B_w, B_d, B_e, C


def linear_on_ellipsoid(design) -> np.ndarray:
    """Per joint, ``tau_max_i`` minus the largest ``|(K1 xi + K2 Uf (w + w~))_i|`` over E and the design's
    bound on w (N m): all > 0 means the feedback never saturates while the state is in E."""
    K1, K2, Uf = (np.asarray(getattr(design, k), dtype=float) for k in ("K1", "K2", "Uf"))
    Q1, P2_inv = np.linalg.inv(design.P1), np.linalg.inv(design.P2)
    c = K2 @ Uf
    on_E = np.sqrt(np.einsum("ij,jk,ik->i", K1, Q1, K1) + np.einsum("ij,jk,ik->i", c, P2_inv, c))
    return np.asarray(design.tau_max, dtype=float) - on_E - bound_reach(c, design.wbar)


def _pbar(design) -> np.ndarray:
    N = design.P1.shape[0]
    r = design.P2.shape[0]
    return np.block([[design.P1, np.zeros((N, r))], [np.zeros((r, N)), design.P2]])


def _p_norms(X: np.ndarray, Pbar: np.ndarray) -> np.ndarray:
    """``||x||_Pbar = sqrt(x' Pbar x)`` of every column of X."""
    return np.sqrt(np.maximum(0.0, np.einsum("ik,ij,jk->k", X, Pbar, X)))


def _operator_p_norm(X: np.ndarray, Pbar: np.ndarray) -> float:
    """``max ||X u||_Pbar`` over ``|u|_2 <= 1``."""
    return math.sqrt(max(0.0, float(np.linalg.eigvalsh(X.T @ Pbar @ X)[-1]))) if X.size else 0.0


def contraction(A: np.ndarray, Pbar: np.ndarray) -> float:
    """``||A||_Pbar = max ||A x||_Pbar / ||x||_Pbar`` (the loop's decay per sample in the certificate's norm)."""
    L = np.linalg.cholesky(Pbar)                      # Pbar = L L'
    return float(np.linalg.norm(L.T @ A @ np.linalg.inv(L.T), 2))


def horizon_for(rho: float) -> int:
    """The smallest H >= MIN_HORIZON with rho^H <= TAIL_FRACTION (at most MAX_HORIZON)."""
    if not 0.0 < rho < 1.0:
        return MAX_HORIZON
    return int(min(MAX_HORIZON, max(MIN_HORIZON, math.ceil(math.log(TAIL_FRACTION) / math.log(rho)))))


def _prefix_bounds(H: int, windows, bounds: np.ndarray) -> np.ndarray:
    """Bounds |c(m)| <= C_m of the prefix sums c(m) = d(0) + ... + d(m-1), m = 0..H, from the window
    bounds (m written greedily as a sum of window lengths)."""
    order = sorted(zip(windows, bounds), reverse=True)
    out = np.zeros(H + 1)
    for m in range(1, H + 1):
        rest, total = m, 0.0
        for L, bound in order:
            count, rest = divmod(rest, L)
            total += count * bound
        out[m] = total
    return out


class _ChannelLP:
    """The linear program of one input channel: ``max sum_m h(m) d(m)`` over the sequences d of H
    samples with ``|d(m) + ... + d(m+L-1)| <= bounds[L]`` for every window. Written in the prefix sums
    c(m) = d(0) + ... + d(m-1) (c(0) = 0, d(m) = c(m+1) - c(m)): each window one row
    ``|c(m+L) - c(m)| <= D(L)`` with two nonzeros; the rows do not depend on h, the objective does."""

    def __init__(self, H: int, windows, bounds: np.ndarray):
        from scipy import sparse

        self.H, self.windows, self.bounds = H, tuple(windows), np.asarray(bounds, dtype=float)
        rows, cols, vals, rhs = [], [], [], []
        for L, bound in zip(self.windows, self.bounds):
            start = np.arange(0, H - L + 1)
            for sign in (1.0, -1.0):
                index = len(rhs) + np.arange(len(start))
                rows += [index, index]
                cols += [start + L, start]
                vals += [np.full(len(start), sign), np.full(len(start), -sign)]
                rhs += [float(bound)] * len(start)
        self.A_ub = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                      shape=(len(rhs), H + 1))
        self.scale = float(np.max(self.bounds)) if np.any(self.bounds) else 1.0   # the program in O(1) units
        self.b_ub = np.asarray(rhs) / self.scale
        self.prefix = _prefix_bounds(H, self.windows, self.bounds) / self.scale

    def peak(self, h: np.ndarray) -> tuple[float, float]:
        """(upper, lower) bounds of the maximum for the impulse response ``h`` (H,): ``lower`` is HiGHS's
        primal value; ``upper`` the weak-duality bound ``b'y + sum_m |g - A'y|_m C_m`` at its dual
        ``y >= 0`` (clipped), valid for any y (``C_m`` bounds |c(m)|, :func:`_prefix_bounds`)."""
        from scipy.optimize import linprog

        h_scale = float(np.max(np.abs(h)))
        if h_scale == 0.0 or not np.any(self.bounds):
            return 0.0, 0.0
        g = np.zeros(self.H + 1)                      # objective in c: sum_m h(m) (c(m+1) - c(m)), h in O(1) units
        g[1:] += h / h_scale
        g[:-1] -= h / h_scale
        result = linprog(-g, A_ub=self.A_ub, b_ub=self.b_ub, bounds=[(0.0, 0.0)] + [(None, None)] * self.H,
                         method="highs", options=LP_OPTIONS)
        if result.status != 0:
            raise ValueError(f"peak statement: the channel LP failed ({result.message})")
        y = np.maximum(0.0, -np.asarray(result.ineqlin.marginals, dtype=float))
        residual = g - self.A_ub.T @ y
        residual[0] = 0.0                             # c(0) = 0 is fixed
        units = h_scale * self.scale
        return units * float(self.b_ub @ y + np.abs(residual) @ self.prefix), units * float(-result.fun)


@dataclass(frozen=True)
class PeakStatement:
    """The numbers of the peak statement of a design over a class (module docstring), per joint i:
    ``peak`` p_i, ``tight`` the bound from the settle sample on, ``ellipsoid`` b_i, and how they
    were obtained (``lp_upper`` / ``lp_lower`` (p, r) per channel, ``w_part``, ``e_part``, ``r_part``, ``tail``),
    ``rho``, ``horizon`` H, ``settle_samples`` m_s, ``linear_margins`` (N m, :func:`linear_on_ellipsoid`)."""

    peak: np.ndarray
    tight: np.ndarray
    ellipsoid: np.ndarray
    lp_upper: np.ndarray
    lp_lower: np.ndarray
    w_part: np.ndarray
    e_part: np.ndarray
    r_part: np.ndarray
    tail: np.ndarray
    rho: float
    horizon: int
    settle_samples: int
    linear_margins: np.ndarray
    disturbance_class: DisturbanceClass

    @property
    def linear(self) -> bool:
        return bool(np.all(self.linear_margins > 0.0))

    def bound_at(self, m: np.ndarray) -> np.ndarray:
        """The bound on |e_i(k0 + m)| for samples m >= 0 after entry ((len(m), p)): the smaller of the
        ellipsoid's b_i and p_i + b_i rho^m."""
        m = np.asarray(m, dtype=float)[:, None]
        return np.minimum(self.ellipsoid[None, :], self.peak[None, :] + self.ellipsoid[None, :] * self.rho ** m)

    def to_json_dict(self) -> dict:
        def lst(a):
            return np.asarray(a, dtype=float).tolist()

        return {"class": self.disturbance_class.to_json_dict(), "peak_per_joint": lst(self.peak),
                "tight_per_joint": lst(self.tight), "ellipsoid_per_joint": lst(self.ellipsoid),
                "lp_upper": lst(self.lp_upper), "lp_lower": lst(self.lp_lower), "w_part": lst(self.w_part),
                "e_part": lst(self.e_part), "r_part": lst(self.r_part), "tail": lst(self.tail), "rho": float(self.rho),
                "horizon": int(self.horizon), "settle_samples": int(self.settle_samples),
                "linear_margins_Nm": lst(self.linear_margins), "settle_fraction": SETTLE_FRACTION,
                "statement": "|e_i(k0 + m)| <= min(b_i, p_i + b_i rho^m); from m = settle_samples on <= tight_i "
                             "(docs/certificate.md)"}


def _responses(A: np.ndarray, B: np.ndarray, C: np.ndarray, H: int) -> tuple[np.ndarray, np.ndarray]:
    """(C A^m B for m < H as (H, p, cols), A^H B)."""
    out = np.empty((H, C.shape[0], B.shape[1]))
    X = B.copy()
    for m in range(H):
        out[m] = C @ X
        X = A @ X
    return out, X


def peak_statement(design, disturbance_class: DisturbanceClass, horizon: int | None = None) -> PeakStatement:
    """The peak statement of ``design`` (any certificate form: P1, P2, Q1, the gains) over
    ``disturbance_class`` (module docstring). ``horizon``: H (default :func:`horizon_for` of rho).
    Raises ``ValueError`` when the loop does not contract in the certificate's norm (rho >= 1)."""
    A, B_w, B_d, B_e, C = linear_loop(design)
    Pbar = _pbar(design)
    rho = contraction(A, Pbar)
    if not rho < 1.0:
        raise ValueError(f"peak statement: the loop does not contract in the certificate's norm (rho = {rho:.6f})")
    H = horizon_for(rho) if horizon is None else int(horizon)
    cls = disturbance_class
    if 1 not in cls.windows:
        raise ValueError(f"disturbance_class.windows must contain 1 (the per-sample bound), got {cls.windows}")
    b = np.sqrt(np.einsum("ij,jk,ik->i", design.Cz, np.linalg.inv(design.P1), design.Cz))
    h_d, end_d = _responses(A, B_d, C, H)
    h_w, end_w = _responses(A, B_w, C, H)
    h_e, end_e = _responses(A, B_e, C, H)
    Pi = unmatched_basis(design.Gamma)
    B_r = np.vstack([Pi, np.zeros((A.shape[0] - Pi.shape[0], Pi.shape[1]))])
    h_r, end_r = _responses(A, B_r, C, H)
    p, r = h_d.shape[1], h_d.shape[2]
    dbar = cls.window_bounds[:, list(cls.windows).index(1)]
    upper, lower = np.zeros((p, r)), np.zeros((p, r))
    for j in range(r):
        channel = _ChannelLP(H, cls.windows, cls.window_bounds[j])
        for i in range(p):
            upper[i, j], lower[i, j] = channel.peak(h_d[:, i, j])
    w_part = np.abs(h_w).sum(axis=0) @ cls.wbar
    e_part = cls.ebar * np.linalg.norm(h_e, axis=2).sum(axis=0)
    r_part = cls.rbar * np.linalg.norm(h_r, axis=2).sum(axis=0)
    tail_size = (_p_norms(end_w, Pbar) @ cls.wbar + _p_norms(end_d, Pbar) @ dbar
                 + cls.ebar * _operator_p_norm(end_e, Pbar) + cls.rbar * _operator_p_norm(end_r, Pbar))
    tail = b * tail_size / (1.0 - rho)
    peak = upper.sum(axis=1) + w_part + e_part + r_part + tail
    ratio = b / np.maximum(peak, 1e-300)
    settle = int(max(0, math.ceil(math.log(SETTLE_FRACTION / float(np.max(ratio))) / math.log(rho))))
    tight = np.minimum(b, peak + b * rho ** settle)
    return PeakStatement(peak=peak, tight=tight, ellipsoid=b, lp_upper=upper, lp_lower=lower, w_part=w_part,
                         e_part=e_part, r_part=r_part, tail=tail, rho=rho, horizon=H, settle_samples=settle,
                         linear_margins=linear_on_ellipsoid(design), disturbance_class=cls)
