"""Contact-mode figures (PNG): learned policy vs the oracle, forces and tip penetration.

The conventions of :mod:`diagrams.results.figures` (docs/decisions.md "Figures"): the oracle's
curve thin, dashed and black on top of the learned loop's solid coloured one; where they coincide
to the eye, a difference panel on a log scale shows by how much; one legend per figure; a unit on
every axis. Whole-run views show the whole run (the start-up transient included).
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from diagrams.results.figures import (DESIRED_STYLE, LEARNED_STYLE, REFERENCE_STYLE, log_difference, loop_name,  # noqa: E402
                                      moving_mean, save_with_legend)
from diagrams.results.contact_metrics import policy_error  # noqa: E402
from diagrams.results.metrics import AXIS_NAMES  # noqa: E402

FULL_RUN_MEAN_S = 2.0   # moving mean of the whole-run views [s]: >= 4 periods of the exploration's 2-20 Hz
#                         sines (averaged out), short enough to keep the start-up transient's shape
MEASURED_STYLE = dict(color="#f0a040", lw=2.6, zorder=2)   # wider, under the true force


def axis_names(result) -> tuple:
    """The learned axes' names of ``result`` (``ContactResult.axis_names``; a result-like object
    without them: x, y, ... by the width of ``oracle_gain``)."""
    names = getattr(result, "axis_names", None)
    return tuple(names) if names is not None else AXIS_NAMES[:result.oracle_gain.shape[1]]


def fig_contact_policy(result, path: str | Path) -> Figure:
    """Learned greedy K_j [-] (solid; the position policy a = K1 x + K2 sigma maps metres to metres)
    under the oracle's (dashed) per axis, and their relative difference |K - K*| / |K*| (log)."""
    learned = result.loops["learned"].gain
    eta_size = learned.shape[2]
    error = policy_error(result)
    names = axis_names(result)
    fig, axes = plt.subplots(eta_size + 1, len(names), figsize=(6.5 * len(names), 2.6 * (eta_size + 1)),
                             sharex=True, squeeze=False)
    for a in range(len(names)):
        for j in range(eta_size):
            ax = axes[j][a]
            ax.plot(result.t, learned[:, a, j], **LEARNED_STYLE,
                    label="constant gain" if result.config.learner.method == "fixed"
                    else "Q-learning (measured force and motion)")
            ax.plot(result.t, result.oracle_gain[:, a, j], **REFERENCE_STYLE, label="oracle (knows Ce, Ke)")
            ax.set_ylabel(f"$K_{j + 1}$ ({names[a]}) [-]")
        ax = axes[eta_size][a]
        log_difference(ax, result.t, error[:, a], result.config.T, "C3", "$|K - K^*| / |K^*|$")
        ax.set_ylabel("|K - K*| / |K*| [-]")
        ax.set_xlabel("t [s]")
        axes[0][a].set_title(f"Position policy a = K1 x + K2 sigma, {names[a]} axis")
    return save_with_legend(fig, path)


def _columns_mean(values: np.ndarray, T: float, seconds: float = FULL_RUN_MEAN_S) -> np.ndarray:
    """Centred moving mean over ``seconds`` of each column (:func:`diagrams.results.figures.moving_mean`)."""
    return np.stack([moving_mean(column, T, seconds) for column in values.T], axis=1)


def _zoom_window(result, seconds: float = 2.0) -> slice:
    """A window of ``seconds`` in the middle of the second half of the run (raw signals)."""
    n = len(result.t)
    width = max(2, min(n // 4, int(round(seconds / result.config.T))))
    start = max(0, (3 * n) // 4 - width // 2)
    return slice(start, start + width)


def _views(result, zoom: slice):
    """The two views of the force and penetration rows: (part, transform, title suffix)."""
    T = result.config.T
    t_zoom = result.t[zoom]
    return ((slice(None), lambda v: _columns_mean(v, T), f"{FULL_RUN_MEAN_S:g} s moving mean, whole run"),
            (zoom, lambda v: v[zoom], f"raw samples, zoom on t = {t_zoom[0]:.1f}-{t_zoom[-1]:.1f} s"))


def _force_rows(axes, result, a: int, zoom: slice) -> None:
    """Rows 0-2 of :func:`fig_contact_force` for axis ``a``."""
    learned, oracle, T = result.loops["learned"], result.loops.get("oracle"), result.config.T
    names, name = axis_names(result), loop_name(result.config)
    for row, (part, view, title) in enumerate(_views(result, zoom)):
        t, ax = result.t[part], axes[row][a]
        ax.plot(t, view(learned.fe_measured)[:, a], **MEASURED_STYLE, label=f"{name}: measured (sensor)")
        ax.plot(t, view(learned.fe)[:, a], **{**LEARNED_STYLE, "lw": 1.0}, label=f"{name}: true, averaged over T")
        if oracle is not None:
            ax.plot(t, view(oracle.fe)[:, a], **REFERENCE_STYLE, label="oracle policy (same exploration)")
        ax.set_ylabel(f"$f_e$ ({names[a]}) [N]")
        ax.set_title(f"Contact force, {names[a]} axis: {title}", fontsize=10)
    ax = axes[2][a]
    if oracle is not None:
        log_difference(ax, result.t, learned.fe[:, a] - oracle.fe[:, a], T, "C3", f"|fe({name}) - fe(oracle)|")
    log_difference(ax, result.t, learned.fe_measured[:, a] - learned.fe[:, a], T, "C1", "|measured - true|")
    ax.set_ylabel("force difference [N]")
    ax.set_title(f"Force differences, {names[a]} axis: whole run", fontsize=10)


def _penetration_rows(axes, result, a: int, zoom: slice) -> None:
    """Rows 3-5 of :func:`fig_contact_force` for axis ``a`` (x in mm)."""
    learned, oracle, T = result.loops["learned"], result.loops.get("oracle"), result.config.T
    names = axis_names(result)
    xd = result.sigma @ result.config.exosystem.Ud_matrix[0]
    for row, (part, view, title) in enumerate(_views(result, zoom)):
        t, ax = result.t[part], axes[row + 3][a]
        ax.plot(t, 1e3 * view(learned.xr)[:, a], color="C1", lw=1.0, zorder=3, label="reference $x_r(k+1)$")
        ax.plot(t, 1e3 * view(learned.x)[:, a], **LEARNED_STYLE, label="tip penetration x")
        if oracle is not None:
            ax.plot(t, 1e3 * view(oracle.x)[:, a], **REFERENCE_STYLE, label="oracle loop x")
        ax.plot(t, 1e3 * view(xd)[:, a], **DESIRED_STYLE, label="set point $U_d\\sigma$")
        ax.set_ylabel("x [mm]")
        ax.set_title(f"Tip penetration, {names[a]} axis: {title}", fontsize=10)
    ax = axes[5][a]
    if oracle is not None:
        log_difference(ax, result.t, learned.x[:, a] - oracle.x[:, a], T, "C3",
                       f"|x({loop_name(result.config)}) - x(oracle)|")
    log_difference(ax, result.t[1:], learned.x[1:, a] - learned.xr[:-1, a], T, "C0", "tracking |x(k+1) - x_r(k)|")
    ax.set_ylabel("x difference [m]")
    ax.set_title(f"Penetration differences, {names[a]} axis: whole run", fontsize=10)
    ax.set_xlabel("t [s]")


def fig_contact_force(result, path: str | Path) -> Figure:
    """Per axis: the measured (orange, wide) and true step-averaged force of the learned loop and the
    oracle policy's force (dashed) [N], as a 2 s moving mean over the whole run and raw over a 2 s
    zoom, and their differences (log); then the tip penetration x [mm] with its reference, the set
    point and the oracle loop's x (same two views) and the differences x - x_oracle,
    x(k+1) - x_r(k) [m] (log)."""
    zoom = _zoom_window(result)
    n_axes = len(axis_names(result))
    fig, axes = plt.subplots(6, n_axes, figsize=(6.5 * n_axes, 16), squeeze=False)
    for a in range(n_axes):
        _force_rows(axes, result, a, zoom)
        _penetration_rows(axes, result, a, zoom)
        for row in (0, 2, 3, 5):
            axes[row][a].set_xlabel("t [s]")
        axes[1][a].set_xlabel("t [s]")
        axes[4][a].set_xlabel("t [s]")
    return save_with_legend(fig, path)
