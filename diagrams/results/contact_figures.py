"""Contact-mode figures (PNG): learned policy vs the oracle, forces and tip penetration.

The project's convention (``diagrams.results.figures``, docs/decisions.md "Figures"): the oracle's curve is
a thick light-grey band drawn first, the learned loop's curve thin and coloured on top; where they
coincide to the eye, a difference panel on a log scale shows by how much. Legends sit outside the
data, to the right of each row.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from diagrams.results.figures import DESIRED_STYLE, REFERENCE_STYLE, _legend_outside, _moving_mean, _save  # noqa: E402
from diagrams.results.metrics import AXIS_NAMES  # noqa: E402
from diagrams.results.contact_metrics import policy_error

FULL_RUN_MEAN_S = 10.0   # moving mean of the whole-run views [s] (the exploration's 2-20 Hz sines averaged out)
MEASURED_STYLE = dict(color="#f0a040", lw=2.0, zorder=2)   # under the true force, over the oracle's band


def fig_contact_policy(result, path: str | Path) -> Path:
    """Learned greedy K_j (thin, coloured) on the oracle's (grey band) per axis, and their
    relative difference |K - K*| / |K*| on a log scale."""
    learned = result.loops["learned"].gain
    eta_size = learned.shape[2]
    error = policy_error(result)
    fig, axes = plt.subplots(eta_size + 1, 2, figsize=(13, 2.6 * (eta_size + 1)), sharex=True, squeeze=False)
    for a in range(2):
        for j in range(eta_size):
            ax = axes[j][a]
            ax.plot(result.t, result.oracle_gain[:, a, j], **REFERENCE_STYLE, label="oracle (knows Ce, Ke)")
            ax.plot(result.t, learned[:, a, j], color="C0", lw=0.9, zorder=3,
                    label="Q-learning (measured force and motion)")
            ax.set_ylabel(f"$K_{j + 1}$ ({AXIS_NAMES[a]} axis)")
        ax = axes[eta_size][a]
        _log_difference(ax, result.t, error[:, a], result.config.T, "C3", "$|K - K^*| / |K^*|$")
        ax.set_ylabel("|K - K*| / |K*|")
        ax.set_xlabel("t [s]")
        axes[0][a].set_title(f"Position policy a = K1 x + K2 sigma, {AXIS_NAMES[a]} axis")
    for row in axes:
        for ax in row:
            ax.grid(alpha=0.3, which="both")
        _legend_outside(row[-1])
    return _save(fig, path)


def _columns_mean(values: np.ndarray, T: float, seconds: float = FULL_RUN_MEAN_S) -> np.ndarray:
    """Centred moving mean over ``seconds`` of each column (:func:`diagrams.results.figures._moving_mean`)."""
    return np.stack([_moving_mean(column, T, seconds) for column in values.T], axis=1)


def _zoom_window(result, seconds: float = 2.0) -> slice:
    """A window of ``seconds`` in the middle of the second half of the run (raw signals)."""
    n = len(result.t)
    width = max(2, min(n // 4, int(round(seconds / result.config.T))))
    start = max(0, (3 * n) // 4 - width // 2)
    return slice(start, start + width)


def _settled_limits(ax, t: np.ndarray, curves: list[np.ndarray]) -> str:
    """y range of a whole-run view from ``2 FULL_RUN_MEAN_S`` on (the start-up would squash the
    rest; the difference panels show it); returns the title's note ('' when the run is too short)."""
    settled = t >= 2 * FULL_RUN_MEAN_S
    if np.count_nonzero(settled) < len(t) // 2:
        return ""
    values = np.concatenate([curve[settled] for curve in curves])
    low, high = float(np.min(values)), float(np.max(values))
    pad = 0.15 * (high - low) if high > low else 0.05 * max(abs(high), 1e-12)
    ax.set_ylim(low - pad, high + pad)
    return f", y from {2 * FULL_RUN_MEAN_S:g} s"


def _log_difference(ax, t: np.ndarray, difference: np.ndarray, T: float, color: str, label: str) -> None:
    """|difference| per sample (faint) and its 1 s RMS (solid) on a log scale (exact zeros are not
    drawn); a difference that is 0 at every sample is said in the legend instead."""
    magnitude = np.abs(difference)
    if not np.any(magnitude > 0):
        ax.plot([], [], " ", label=f"{label} = 0 at every sample")
        return
    ax.set_yscale("log")
    ax.plot(t, np.where(magnitude > 0, magnitude, np.nan), color=color, lw=0.4, alpha=0.35)
    rms = np.sqrt(_moving_mean(magnitude ** 2, T))
    ax.plot(t, np.where(rms > 0, rms, np.nan), color=color, lw=1.2, label=f"{label} (1 s RMS; faint: per sample)")


def _force_rows(axes, result, a: int, zoom: slice) -> None:
    """Rows 0-2 of :func:`fig_contact_force` for axis ``a``."""
    learned, oracle, T = result.loops["learned"], result.loops.get("oracle"), result.config.T
    for row, (part, title) in enumerate(((slice(None), f"{FULL_RUN_MEAN_S:g} s mean"), (zoom, "raw, zoom"))):
        view = (lambda v: _columns_mean(v, T)[part]) if row == 0 else (lambda v: v[part])
        t, ax = result.t[part], axes[row][a]
        if oracle is not None:
            ax.plot(t, view(oracle.fe)[:, a], **REFERENCE_STYLE, label="oracle policy (same exploration)")
        ax.plot(t, view(learned.fe_measured)[:, a], **MEASURED_STYLE, label="Q-learning: measured (sensor)")
        ax.plot(t, view(learned.fe)[:, a], color="C0", lw=0.8, zorder=3, label="Q-learning: true, averaged over T")
        if row == 0:
            curves = [view(loop.fe)[:, a] for loop in (learned, oracle) if loop is not None]
            title += _settled_limits(ax, t, curves + [view(learned.fe_measured)[:, a]])
        ax.set_ylabel(f"$f_e$ ({AXIS_NAMES[a]}) [N]")
        ax.set_title(f"Contact force, {AXIS_NAMES[a]} axis ({title})")
    ax = axes[2][a]
    if oracle is not None:
        _log_difference(ax, result.t, learned.fe[:, a] - oracle.fe[:, a], T, "C3", "|fe(Q-learning) - fe(oracle)|")
    _log_difference(ax, result.t, learned.fe_measured[:, a] - learned.fe[:, a], T, "C1", "|measured - true|")
    ax.set_ylabel("force difference [N]")


def _penetration_rows(axes, result, a: int, zoom: slice) -> None:
    """Rows 3-5 of :func:`fig_contact_force` for axis ``a`` (x in mm)."""
    learned, oracle, T = result.loops["learned"], result.loops.get("oracle"), result.config.T
    xd = result.sigma @ result.config.exosystem.Ud_matrix[0]
    for row, (part, title) in enumerate(((slice(None), f"{FULL_RUN_MEAN_S:g} s mean"), (zoom, "raw, zoom"))):
        view = (lambda v: _columns_mean(v, T)[part]) if row == 0 else (lambda v: v[part])
        t, ax = result.t[part], axes[row + 3][a]
        if oracle is not None:
            ax.plot(t, 1e3 * view(oracle.x)[:, a], **REFERENCE_STYLE, label="oracle loop x")
        ax.plot(t, 1e3 * view(xd)[:, a], **DESIRED_STYLE, label="set point $U_d\\sigma$")
        ax.plot(t, 1e3 * view(learned.xr)[:, a], color="C1", lw=0.8, zorder=3, label="reference $x_r(k+1)$")
        ax.plot(t, 1e3 * view(learned.x)[:, a], color="C0", lw=1.0, zorder=3, label="tip penetration x")
        if row == 0:
            curves = [1e3 * view(v)[:, a] for v in (learned.x, learned.xr, xd)]
            curves += [1e3 * view(oracle.x)[:, a]] if oracle is not None else []
            title += _settled_limits(ax, t, curves)
        ax.set_ylabel("x [mm]")
        ax.set_title(f"Tip penetration, {AXIS_NAMES[a]} axis ({title})")
    ax = axes[5][a]
    if oracle is not None:
        _log_difference(ax, result.t, learned.x[:, a] - oracle.x[:, a], T, "C3", "|x(Q-learning) - x(oracle)|")
    _log_difference(ax, result.t[1:], learned.x[1:, a] - learned.xr[:-1, a], T, "C0", "tracking |x(k+1) - x_r(k)|")
    ax.set_ylabel("x difference [m]")
    ax.set_xlabel("t [s]")


def fig_contact_force(result, path: str | Path) -> Path:
    """Per axis: the oracle policy's force (grey band), the measured (orange band) and true step-averaged force of the
    learned loop (10 s moving mean over the run, raw over a 2 s zoom) and their differences (log);
    then the tip penetration x with its reference, the set point and the oracle loop's x (same two
    views) and the differences x - x_oracle, x(k+1) - x_r(k) (log)."""
    zoom = _zoom_window(result)
    fig, axes = plt.subplots(6, 2, figsize=(13, 16), squeeze=False)
    for a in range(2):
        _force_rows(axes, result, a, zoom)
        _penetration_rows(axes, result, a, zoom)
    for row in axes:
        for ax in row:
            ax.grid(alpha=0.3, which="both")
        _legend_outside(row[-1])
    return _save(fig, path)
