"""The data of one vertex-form design (``systems.lmi.design_dob_gains``): the disturbance model
(docs/theory.md §6), every input validated by name (:func:`_problem` -> :class:`_Problem`, original
units) and the program's scaled coordinates (:func:`_state_scale`, :func:`_scaled` ->
:class:`_Scaled`: ``xi = S xi_s``, ``w = diag(wbar) w_s``, ``w~ = ws w~_s`` (``ws`` = wbar, or the
largest per-joint bound), ``delta = diag(dbar) delta_s``, ``gamma_z = gamma_ref gamma_s``; a scalar
bound is the same number on every component). Plain numpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from systems.linalg import spectral_radius
from systems.lmi_bounds import as_bound, reach as bound_reach, scale_of, unmatched_basis
from systems.lmi_certificate import LmiInfeasibleError, saturation_vertices
from systems.validation import (
    require_choice,
    require_finite,
    require_in_interval,
    require_nonnegative,
    require_positive,
    require_square,
)

__all__ = ["default_disturbance_model", "observer_gain_for_pole"]


def _as_vector(name: str, value: object, size: int) -> np.ndarray:
    array = require_finite(name, value)
    if array.shape == ():
        return np.full(size, float(array))
    if array.shape != (size,):
        raise ValueError(f"{name} must be a scalar or have shape ({size},), got shape {array.shape}")
    return array.astype(float)


def _matrix(name: str, value: object, rows: int | None = None, cols: int | None = None, why: str = "") -> np.ndarray:
    array = require_finite(name, value)
    if array.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {array.shape}")
    expected = (rows if rows is not None else array.shape[0], cols if cols is not None else array.shape[1])
    if array.shape != expected:
        raise ValueError(f"{name} must have shape {expected}{' (' + why + ')' if why else ''}, got shape {array.shape}")
    return array.astype(float)


def observer_gain_for_pole(Wf: np.ndarray, Uf: np.ndarray, observer_pole: float = 0.5) -> np.ndarray:
    """``K3`` with ``Wf + K3 Uf = observer_pole I`` (pole placement of the observer error, eq. 57).

    ``K3 = (observer_pole I - Wf) pinv(Uf)``; exact when ``Uf`` has full column rank (e.g.
    ``Uf = Gamma_hat`` or ``Uf = I``). Raises ``ValueError`` naming ``Uf`` otherwise.
    """
    Wf = require_square("Wf", Wf)
    Uf = _matrix("Uf", Uf, cols=Wf.shape[0])
    pole = require_in_interval("observer_pole", observer_pole, 0.0, 1.0, low_open=False, high_open=True)
    K3 = (pole * np.eye(Wf.shape[0]) - Wf) @ np.linalg.pinv(Uf)
    achieved = Wf + K3 @ Uf
    if not np.allclose(achieved, pole * np.eye(Wf.shape[0]), atol=1e-9 * max(1.0, np.abs(Wf).max())):
        raise ValueError(
            f"Uf must have full column rank to place the observer pole at {pole:g} "
            f"(rank {np.linalg.matrix_rank(Uf)} < {Uf.shape[1]}); pass K3 explicitly or K3='joint'"
        )
    return K3


def default_disturbance_model(Gamma: np.ndarray, observer_pole: float = 0.5):
    """The project's disturbance exosystem (docs/theory.md §6), replacing the paper's unstable ``Wf`` (E8).

    ``w`` in R^n in torque units (a slowly varying matched disturbance): ``Wf = I_n``,
    ``Uf = Gamma_hat``, ``K2 = V2 = -pinv(Gamma_hat)`` (so ``K2 F_hat = -w_hat`` cancels it) and
    ``K3 = -(1 - observer_pole) pinv(Gamma_hat)`` so that ``Wf + K3 Uf = observer_pole I``
    (``K3 = -0.5 pinv(Gamma_hat)`` for the default pole 0.5).

    Returns ``(Wf, Uf, K2, V2, K3)``.
    """
    Gamma = require_finite("Gamma", Gamma)
    if Gamma.ndim != 2 or Gamma.shape[0] < Gamma.shape[1]:
        raise ValueError(f"Gamma must be a tall (2n, n) matrix, got shape {Gamma.shape}")
    if np.linalg.matrix_rank(Gamma) < Gamma.shape[1]:
        raise ValueError(f"Gamma must have full column rank, got rank {np.linalg.matrix_rank(Gamma)}")
    n = Gamma.shape[1]
    Wf = np.eye(n)
    Uf = Gamma.copy()
    K2 = -np.linalg.pinv(Gamma)
    V2 = K2.copy()
    K3 = observer_gain_for_pole(Wf, Uf, observer_pole)
    return Wf, Uf, K2, V2, K3


@dataclass
class _Scaled:
    Phi: np.ndarray
    Gamma: np.ndarray
    Uf: np.ndarray
    Wf: np.ndarray
    Cz: np.ndarray
    Y2: list
    Y3: list
    vertices: list
    c_rows: np.ndarray       # (V2 Uf) ws, row i -> joint i (the w~ part of the region)
    s: np.ndarray            # linear-region margins tau_max_i - max |(V2 Uf w)_i| over the bound's set
    ratio_d: float | np.ndarray  # dbar / ws (a number, or per component (r,)): w~_s(k+1) -= diag(ratio_d) delta_s
    K3_obs: np.ndarray | None  # fixed Wf + K3 Uf, or None if joint
    initial: np.ndarray      # scaled initial errors (k, N + r)
    E: np.ndarray | None = None      # ebar S^-1: the unmatched input e = ebar e_s in xi_s(k+1); None if ebar = 0
    R: np.ndarray | None = None      # rbar S^-1 Pi: the reference's unmatched part r = rbar Pi r_s in xi_s(k+1); None if 0
    K3_s: np.ndarray | None = None   # fixed K3 in scaled coordinates, K3 S / wbar (None if joint)
    gamma_ref: float = 1.0           # gamma_z = gamma_ref gamma_s (the program's performance variable is O(1))
    per_joint: bool = False          # per-joint bounds: one multiplier mu_w,i, mu_d,i per component
    K1_s: np.ndarray | None = None   # a given feedback in scaled coordinates, K1 S (None: designed)


def _state_scale(Gamma: np.ndarray, state_scale) -> np.ndarray:
    N, n = Gamma.shape
    if state_scale is None or (isinstance(state_scale, str) and state_scale == "auto"):
        if N != 2 * n:
            return np.ones(N)
        pos = np.linalg.norm(Gamma[:n])
        vel = np.linalg.norm(Gamma[n:])
        ratio = vel / pos if pos > 0 and vel > 0 else 1.0
        return np.concatenate([np.ones(n), np.full(n, ratio)])
    scale = _as_vector("state_scale", state_scale, N)
    require_positive("state_scale", scale)
    return scale


def _model_matrices(Phi, Gamma, Wf, Uf, K2, V2) -> tuple[np.ndarray, ...]:
    """Validated (Phi (N, N), Gamma (N, n), Wf (r, r), Uf (N, r), K2 (n, N), V2 (n, N))."""
    Phi = require_square("Phi", Phi)
    N = Phi.shape[0]
    Gamma = _matrix("Gamma", Gamma, rows=N, why=f"{N} rows like Phi")
    n = Gamma.shape[1]
    Wf = require_square("Wf", Wf)
    Uf = _matrix("Uf", Uf, rows=N, cols=Wf.shape[0], why="rows like Phi, columns like Wf")
    K2 = _matrix("K2", K2, rows=n, cols=N, why="n x 2n: Gamma columns x Phi size")
    V2 = _matrix("V2", V2, rows=n, cols=N, why="n x 2n: Gamma columns x Phi size")
    return Phi, Gamma, Wf, Uf, K2, V2


@dataclass(frozen=True)
class _Problem:
    """Validated data of one design, in original units (see :func:`design_dob_gains`)."""

    Phi: np.ndarray
    Gamma: np.ndarray
    Wf: np.ndarray
    Uf: np.ndarray
    K2: np.ndarray
    V2: np.ndarray
    tau_max: np.ndarray
    wbar: float | np.ndarray      # a number (|w|_2 <= wbar) or one bound per component (systems.lmi_bounds)
    dbar: float | np.ndarray
    Cz: np.ndarray
    k3_mode: str                  # "pole" | "fixed" | "joint"
    K3_fixed: np.ndarray | None
    initial: np.ndarray           # rows [xi_e(0), w~(0)], (k, N + r)
    ebar: float                   # bound on |e|, the unmatched part of F (0: not modelled)
    margins: np.ndarray           # s_i = tau_max_i - max |(V2 Uf w)_i| over the bound's set: room left for V1 xi (N m)
    K1_fixed: np.ndarray | None = None   # given gains (the certificate of K1 alone, :func:`design_dob_gains` ``K1``)
    rbar: float = 0.0             # bound on |r|, the reference's part outside range(Gamma) (0: not modelled)

    @property
    def w_scale(self) -> float:
        """The scale ws of the observer error w~ in the program's coordinates."""
        return scale_of(self.wbar)


def _bounds(Wf: np.ndarray, wbar, dbar) -> tuple:
    """Validated (wbar > 0, dbar >= 0), each a number (2-norm) or one per component of w, both in the
    same form (``systems.lmi_bounds``); ``dbar=None`` only for a Schur exosystem (then 0)."""
    r = Wf.shape[0]
    wbar = as_bound("wbar", wbar, r)
    if dbar is None:
        # An exosystem that is not Schur (e.g. the default Wf = I) only models a real disturbance
        # up to a mismatch delta(k); its bound has to be stated, not assumed zero.
        if spectral_radius(Wf) >= 1.0:
            raise ValueError(
                f"dbar: the disturbance exosystem Wf is not Schur (spectral radius {spectral_radius(Wf):.4g} >= 1), "
                "so an explicit bound dbar >= 0 on the exosystem mismatch |w(k+1) - Wf w(k)| is required")
        dbar = np.zeros(r) if np.ndim(wbar) else 0.0
    dbar = as_bound("dbar", dbar, r, positive=False)
    if np.ndim(dbar) != np.ndim(wbar):
        raise ValueError(f"dbar must have the form of wbar (a number each, or one bound per component of w each), "
                         f"got wbar {np.ndim(wbar)}-D and dbar {np.ndim(dbar)}-D")
    if np.ndim(dbar) and np.any(dbar > 0) and not np.all(dbar > 0):
        raise ValueError(f"dbar: per-joint bounds must be all > 0 or all 0, got {np.round(dbar, 6).tolist()}")
    return wbar, dbar


def _observer_gain(K3, Wf, Uf, observer_pole, r: int, N: int) -> tuple[str, np.ndarray | None]:
    """(mode, fixed K3 or None): ``"joint"`` (designed), ``"pole"`` (pole placement) or ``"fixed"``."""
    if isinstance(K3, str):
        require_choice("K3", K3, ["joint"])
        return "joint", None
    if K3 is None:
        mode, K3_fixed = "pole", observer_gain_for_pole(Wf, Uf, observer_pole)
    else:
        mode, K3_fixed = "fixed", _matrix("K3", K3, rows=r, cols=N, why="rows like Wf, columns like Phi")
    radius = spectral_radius(Wf + K3_fixed @ Uf)
    if radius >= 1.0:
        raise LmiInfeasibleError(
            f"K3: the observer error dynamics Wf + K3 Uf have spectral radius {radius:.4f} >= 1 (eq. 57), "
            "no certificate can exist")
    return mode, K3_fixed


def _initial_rows(initial_errors, N: int, r: int) -> np.ndarray:
    """``initial_errors`` as rows [xi_e(0), w~(0)] of width N + r (w~(0) = 0 when only xi_e(0) is given)."""
    if initial_errors is None:
        return np.zeros((0, N + r))
    initial = np.atleast_2d(require_finite("initial_errors", initial_errors))
    if initial.ndim != 2 or initial.shape[1] not in (N, N + r):
        raise ValueError(f"initial_errors must have rows of width {N} or {N + r}, got shape {initial.shape}")
    if initial.shape[1] == N:
        initial = np.hstack([initial, np.zeros((initial.shape[0], r))])
    return initial


def _problem(Phi, Gamma, Wf, Uf, K2, V2, tau_max, wbar, dbar, Cz, K3, observer_pole, initial_errors,
             ebar: float = 0.0) -> _Problem:
    """Validate every input of :func:`design_dob_gains` (``ValueError`` naming the parameter)."""
    Phi, Gamma, Wf, Uf, K2, V2 = _model_matrices(Phi, Gamma, Wf, Uf, K2, V2)
    N, n = Gamma.shape
    r = Wf.shape[0]
    tau_max = _as_vector("tau_max", tau_max, n)
    if not np.all(tau_max > 0):
        raise ValueError(f"tau_max must be > 0 (N m, per joint), got {tau_max}")
    wbar, dbar = _bounds(Wf, wbar, dbar)
    if Cz is None:
        if N != 2 * n:
            raise ValueError(f"Cz must be given when the state dimension {N} is not 2 n = {2 * n}")
        Cz = np.hstack([np.eye(n), np.zeros((n, N - n))])
    Cz = _matrix("Cz", Cz, cols=N, why=f"{N} columns like Phi")
    if np.linalg.matrix_rank(Gamma) < n:
        raise ValueError(f"Gamma must have full column rank {n}, got rank {np.linalg.matrix_rank(Gamma)}")
    k3_mode, K3_fixed = _observer_gain(K3, Wf, Uf, observer_pole, r, N)
    # linear-region margins: w enters the saturation argument through F_hat
    reach = bound_reach(V2 @ Uf, wbar)
    margins = tau_max - reach
    if np.any(margins <= 0):
        bad = int(np.argmin(margins))
        raise LmiInfeasibleError(
            f"tau_max[{bad}] = {tau_max[bad]:g} N m is not larger than the reach of the disturbance feed-forward "
            f"max |(V2 Uf w)_{bad}| = {reach[bad]:g} N m over the bound on w: it alone can saturate "
            f"joint {bad} (increase tau_max or decrease wbar)"
        )
    return _Problem(Phi=Phi, Gamma=Gamma, Wf=Wf, Uf=Uf, K2=K2, V2=V2, tau_max=tau_max, wbar=wbar, dbar=dbar,
                    Cz=Cz, k3_mode=k3_mode, K3_fixed=K3_fixed, initial=_initial_rows(initial_errors, N, r),
                    ebar=float(require_nonnegative("ebar", ebar)) if np.ndim(ebar) == 0 else _scalar_error("ebar"),
                    margins=margins)


def _scalar_error(name: str):
    raise ValueError(f"{name} must be a non-negative scalar")


def _scaled(problem: _Problem, scale: np.ndarray, gamma_ref: float = 1.0) -> _Scaled:
    """The program's data in scaled coordinates xi = S xi_s, w = diag(wbar) w_s, w~ = ws w~_s,
    delta = diag(dbar) delta_s, gamma_z = gamma_ref gamma_s (``scale`` (N,) the diagonal of S; a
    scalar bound is the same number on every component, so the scalar form's program is unchanged)."""
    p = problem
    N, n = p.Gamma.shape
    r = p.Uf.shape[1]
    ws = p.w_scale
    wbar_r, dbar_r = np.broadcast_to(p.wbar, (r,)), np.broadcast_to(p.dbar, (r,))
    S, S_inv = np.diag(scale), np.diag(1.0 / scale)
    vertices = saturation_vertices(n)
    I_n = np.eye(n)
    Gamma_s = S_inv @ p.Gamma
    Uf_s = S_inv @ p.Uf * ws
    Y2s = [Gamma_s @ ((Dl @ p.K2 + (I_n - Dl) @ p.V2) @ p.Uf) * ws for Dl in vertices]
    if np.ndim(p.wbar) == 0:
        Y3s = [Y2 + Uf_s for Y2 in Y2s]                   # w = wbar w_s: the w~ scale
    else:
        Y3s = [(Y2 + Uf_s) * (wbar_r / ws)[None, :] for Y2 in Y2s]
    initial = p.initial
    return _Scaled(
        Phi=S_inv @ p.Phi @ S, Gamma=Gamma_s, Uf=Uf_s, Wf=p.Wf, Cz=p.Cz @ S / math.sqrt(gamma_ref),
        Y2=Y2s, Y3=Y3s,
        vertices=vertices, c_rows=p.V2 @ p.Uf * ws, s=p.margins,
        ratio_d=p.dbar / ws if np.ndim(p.dbar) == 0 else dbar_r / ws,
        per_joint=np.ndim(p.wbar) == 1,
        K3_obs=None if p.K3_fixed is None else p.Wf + p.K3_fixed @ p.Uf,
        initial=np.hstack([initial[:, :N] / scale, initial[:, N:] / ws]) if len(initial) else initial,
        E=p.ebar * S_inv if p.ebar > 0 else None, R=p.rbar * S_inv @ unmatched_basis(p.Gamma) if p.rbar > 0 else None,
        K3_s=None if p.K3_fixed is None else p.K3_fixed @ S / ws, gamma_ref=float(gamma_ref),
        K1_s=None if p.K1_fixed is None else p.K1_fixed @ S,
    )
