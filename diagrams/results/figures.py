"""Matplotlib figures of simulation results (PNG), one function per figure of the paper.

Conventions (every figure, every mode, any number of joints / axes; tests/test_figures.py):

- the reference curve (LQR twin, oracle, joint reference q_r) is drawn *thin and dashed, in black,
  on top* (:data:`REFERENCE_STYLE`) of the learned / controlled curve, which is solid, coloured and
  wider: where they coincide both stay visible (the dashes show the colour between them); where
  they coincide everywhere, a difference panel (log scale) shows what the eye cannot;
- one legend per figure (:func:`save_with_legend`: the distinct labels of all panels, under the
  panels), not one per panel;
- every y axis has a unit in brackets (``[-]`` for ratios), the bottom row ``t [s]``;
- log axes only draw positive values (zeros are left out, not floored to a tick at 0); no symlog;
- the certified bound is the bounded DOB's: drawn (``gid="bound"``) on every panel of the DOB's joint
  error, as lines, or as its value where the lines would squash the errors (Fig. 7's per-joint panels
  are scaled to the errors), and on no other controller's panel.

Each function saves the PNG at ``path`` and returns the (closed) ``matplotlib.figure.Figure``, so
that its properties can be checked.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from diagrams.results.metrics import AXIS_NAMES, CartesianResult  # noqa: E402
from diagrams.results.metrics import gain_relative_error

REFERENCE_STYLE = dict(color="k", ls=(0, (4, 3)), lw=0.9, zorder=4)   # thin, dashed, on top
LEARNED_STYLE = dict(color="C0", lw=1.6, zorder=3)                    # wider, solid, under the dashes
DESIRED_STYLE = dict(color="C3", ls=(0, (1, 1.5)), lw=1.3, zorder=5)  # set point x_d: dotted red
PER_SAMPLE_STYLE = dict(color="C0", lw=0.4, alpha=0.3, zorder=2)      # raw samples under the means
BOUND_STYLE = dict(color="r", ls="--", lw=1.2, zorder=10, gid="bound")
MEASURED_AFTER_S = 5.0   # errors are measured after this time [s] (diagrams.results.metrics)


def save_with_legend(fig: Figure, path: str | Path, ncol: int = 3) -> Figure:
    """Grid on every panel, one legend for the whole figure (the distinct labels of all panels,
    in drawing order, under the panels), save ``path`` (PNG, 120 dpi), close, return ``fig``."""
    handles, labels = [], []
    for ax in fig.get_axes():
        ax.grid(alpha=0.3, which="major")
        legend = ax.get_legend()
        if legend is not None:
            legend.remove()
        for handle, label in zip(*ax.get_legend_handles_labels()):
            if label not in labels and not label.startswith("_"):
                handles.append(handle)
                labels.append(label)
    fig.tight_layout()
    if handles:
        fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=min(ncol, len(handles)),
                   fontsize=8, frameon=False)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return fig


def positive(values: np.ndarray) -> np.ndarray:
    """``values`` with the entries <= 0 (or not finite) replaced by NaN: what a log axis can draw."""
    values = np.asarray(values, float)
    return np.where(np.isfinite(values) & (values > 0), values, np.nan)


def log_floor(ax, values: np.ndarray, decades: float = 1.0) -> None:
    """Bottom of a log axis ``decades`` below the 1st percentile of the positive ``values``, so a few
    round-off samples (|e| = 1e-15 at t = 0) do not squash the decades that matter."""
    values = positive(np.ravel(values))
    if np.any(np.isfinite(values)):
        ax.set_ylim(bottom=float(np.nanpercentile(values, 1.0)) * 10.0 ** -decades)


def moving_mean(values: np.ndarray, T: float, seconds: float = 1.0) -> np.ndarray:
    """Centred moving mean over ``seconds`` [s] of samples ``T`` [s] apart; near the ends, the mean
    of the samples that exist. ``values``: (N,)."""
    window = max(min(int(round(seconds / T)), len(values)), 1)   # runs shorter than the window
    kernel = np.ones(window)
    return np.convolve(values, kernel, mode="same") / np.convolve(np.ones(len(values)), kernel, mode="same")


def log_difference(ax, t: np.ndarray, difference: np.ndarray, T: float, color: str, label: str) -> None:
    """|difference| per sample (faint) and its 1 s RMS (solid) on a log scale, zeros left out; a
    difference that is 0 at every sample is written in the panel (no legend entry without a line)."""
    magnitude = np.abs(np.asarray(difference, float))
    if not np.any(magnitude > 0):
        ax.text(0.99, 0.97, f"{label} = 0 at every sample", transform=ax.transAxes, ha="right", va="top",
                fontsize=8, color=color, zorder=20, bbox=dict(facecolor="white", edgecolor="none", alpha=0.9, pad=1.5))
        return
    ax.set_yscale("log")
    ax.plot(t, positive(magnitude), color=color, lw=0.4, alpha=0.35, zorder=2)
    ax.plot(t, positive(np.sqrt(moving_mean(magnitude ** 2, T))), color=color, lw=1.2, zorder=3,
            label=f"{label} (1 s RMS; faint: per sample)")


def loop_name(config) -> str:
    """The learned loop's name in a legend: ``Q-learning``, or ``constant gain`` for ``learner.method = "fixed"``."""
    return "constant gain" if config.learner.method == "fixed" else "Q-learning"


def _subplots(rows: int, cols: int, width: float, height: float):
    """A grid of ``rows`` x ``cols`` panels sharing t, each ``width`` x ``height`` inches."""
    return plt.subplots(rows, cols, figsize=(width * cols, height * rows), sharex=True, squeeze=False)


def fig3_impedance_gain(result: CartesianResult, path: str | Path) -> Figure:
    """Fig. 3: learned Lbar = [L1, L2] [N/m] (fe = -Lbar eta, eta = [x; sigma] in m) against the
    frozen-time LQR gain (dashed, on top), and the relative gain error per axis (log)."""
    n_axes = result.learned.position.shape[1]
    eta_size = result.learned.gain.shape[2]
    fig, axes = _subplots(eta_size + (result.lqr is not None), n_axes, 6.5, 2.4)
    name = loop_name(result.config)
    for a in range(n_axes):
        for j in range(eta_size):
            ax = axes[j][a]
            ax.plot(result.t, result.learned.gain[:, a, j], **LEARNED_STYLE, label=name)
            if result.lqr is not None:
                ax.plot(result.t, result.lqr.gain[:, a, j], **REFERENCE_STYLE, label="LQR (knows Ae, Be)")
            ax.set_ylabel(f"$L_{j + 1}$ ({AXIS_NAMES[a]}) [N/m]")
        if result.lqr is not None:
            ax = axes[eta_size][a]
            ax.semilogy(result.t, positive(gain_relative_error(result)[:, a]), color="C3", lw=0.8,
                        label=f"$|L - L^*| / |L^*|$ ({name} vs LQR)")
            ax.set_ylabel("gain error [-]")
        axes[0][a].set_title(f"Impedance gain, {AXIS_NAMES[a]} axis")
        axes[-1][a].set_xlabel("t [s]")
    return save_with_legend(fig, path)


def _cartesian_rows(axes, result: CartesianResult, a: int) -> None:
    """Force and position rows of :func:`fig4_interaction_force` for axis ``a``: per sample
    (faint), 1 s means of Q-learning (solid) and LQR (dashed, on top), the set point."""
    T = result.config.T
    Ud = result.config.exosystem.Ud_matrix[0]
    loop = loop_name(result.config)
    for row, (signal, name, unit) in enumerate((("force", "$f_e$", "N"), ("position", "x", "m"))):
        ax, learned = axes[row][a], getattr(result.learned, signal)[:, a]
        ax.plot(result.t, learned, **PER_SAMPLE_STYLE, label=f"{loop}, per sample (with exploration)")
        ax.plot(result.t, moving_mean(learned, T), **LEARNED_STYLE, label=f"{loop}, 1 s mean")
        if result.lqr is not None:
            ax.plot(result.t, moving_mean(getattr(result.lqr, signal)[:, a], T), **REFERENCE_STYLE,
                    label="LQR, 1 s mean")
        if signal == "position":
            ax.plot(result.t, result.sigma[:, a, :] @ Ud, **DESIRED_STYLE, label="set point $x_d = U_d\\sigma$")
        ax.set_ylabel(f"{name} ({AXIS_NAMES[a]}) [{unit}]")


def fig4_interaction_force(result: CartesianResult, path: str | Path) -> Figure:
    """Fig. 4: interaction force fe [N], environment position x [m] against x_d, and the difference
    of the learned and LQR positions (the two loops coincide to the eye; log)."""
    n_axes = result.learned.position.shape[1]
    fig, axes = _subplots(2 + (result.lqr is not None), n_axes, 6.5, 2.7)
    for a in range(n_axes):
        _cartesian_rows(axes, result, a)
        axes[0][a].set_title(f"Interaction force and position, {AXIS_NAMES[a]} axis")
        if result.lqr is not None:
            log_difference(axes[2][a], result.t, result.learned.position[:, a] - result.lqr.position[:, a],
                           result.config.T, "C1", f"|x({loop_name(result.config)}) - x(LQR)|")
            axes[2][a].set_ylabel("|x difference| [m]")
        axes[-1][a].set_xlabel("t [s]")
    return save_with_legend(fig, path)


def fig5_cost_to_go(result: CartesianResult, path: str | Path) -> Figure:
    """Fig. 5: cost-to-go estimate z'Hz of the learner and eta'P eta of the LQR twin (dashed, on
    top) [m^2: S = 1 weighs (x - x_d)^2 in m^2, R = 0.2 m^2/N^2 weighs fe^2], log scale, and their
    relative difference (log: it spans decades)."""
    n_axes = result.learned.position.shape[1]
    fig, axes = _subplots(1 + (result.lqr is not None), n_axes, 6.5, 3.0)
    for a in range(n_axes):
        ax = axes[0][a]
        fixed = result.config.learner.method == "fixed"
        ax.semilogy(result.t, positive(result.learned.cost_to_go[:, a]), **LEARNED_STYLE,
                    label="constant gain: $\\eta^T P \\eta$ of its design" if fixed else "Q-learning $z^T H z$")
        if result.lqr is not None:
            ax.semilogy(result.t, positive(result.lqr.cost_to_go[:, a]), **REFERENCE_STYLE, label="LQR $\\eta^T P \\eta$")
        ax.set_ylabel(f"cost-to-go ({AXIS_NAMES[a]}) [m$^2$]")
        ax.set_title(f"Cost-to-go, {AXIS_NAMES[a]} axis")
        if result.lqr is not None:
            lqr = result.lqr.cost_to_go[:, a]
            relative = np.abs(result.learned.cost_to_go[:, a] - lqr) / np.maximum(np.abs(lqr), 1e-12)
            axes[1][a].semilogy(result.t, positive(relative), color="C1", lw=0.6, label="|learned - LQR| / LQR")
            axes[1][a].set_ylabel("relative difference [-]")
        axes[-1][a].set_xlabel("t [s]")
    return save_with_legend(fig, path)


def gain_error_figure(result: CartesianResult, path: str | Path) -> Figure:
    """Relative gain error |L - L*| / |L*| [-] (log), one panel per axis (the axes' errors are alike
    and would hide each other), with the environment damping Ce [N s/m] on the right axis."""
    error = gain_relative_error(result)
    n_axes = error.shape[1]
    fig, axes = _subplots(n_axes, 1, 9.0, 2.8)
    for a in range(n_axes):
        ax = axes[a][0]
        ax.semilogy(result.t, positive(error[:, a]), color=f"C{a}", lw=0.6, label=f"$|L - L^*| / |L^*|$, {AXIS_NAMES[a]} axis")
        ax.axhline(0.01, color="k", ls=":", lw=1, label="1 %")
        ax.set_ylabel(f"gain error ({AXIS_NAMES[a]}) [-]")
        ax2 = ax.twinx()
        ax2.plot(result.t, result.learned.Ce[:, a], color="gray", lw=0.8, alpha=0.6, label="$C_e$ (right axis)")
        ax2.set_ylabel("$C_e$ [N s/m]", color="gray")
    axes[-1][0].set_xlabel("t [s]")
    return save_with_legend(fig, path)


def _bound_label(result) -> str:
    """What the bound is: the bounded DOB's, certified or only designed (a run that exceeded its bounds)."""
    if result.metrics.get("certified", True):
        return "bounded DOB's certified bound on |e|"
    return "bounded DOB's design bound on |e| (not certified: bounds exceeded)"


def _draw_bound(ax, result, signed: bool) -> None:
    """The DOB design's bound on |e| [rad] (eq. 61) as a dashed red line, and -bound when ``signed``
    (|e_j| <= |e|, so it bounds each joint's error too); nothing when the design has none."""
    bound = getattr(getattr(result, "design", None), "bound", None)
    if bound is None:
        return
    ax.axhline(bound, **BOUND_STYLE, label=_bound_label(result))
    if signed:
        ax.axhline(-bound, **BOUND_STYLE)


def fig6_joint_positions(result, path: str | Path) -> Figure:
    """Fig. 6: joint angles q [rad] of the DOB loop (solid) and the virtual reference q_r (dashed, on
    top), one panel per joint, and |q - q_r| [rad] (log) with the bound (per loop: Fig. 7)."""
    t = result.cartesian.t
    n = result.reference.shape[1] // 2
    log = result.loops["dob"]
    fig, axes = _subplots(n + 1, 1, 9.0, 2.0 if n > 3 else 2.5)
    for j in range(n):
        ax = axes[j][0]
        ax.plot(t, log.q[:, j], **LEARNED_STYLE, label="$q_j$ (bounded DOB)")
        ax.plot(t, result.reference[:, j], **REFERENCE_STYLE, label="$q_{rj}$ (virtual reference)")
        ax.set_ylabel(f"$q_{{{j + 1}}}$ [rad]")
    ax = axes[n][0]
    error = np.linalg.norm(log.q - result.reference[:, :n], axis=1)
    ax.semilogy(t, positive(error), color="C0", lw=0.7, label="$|q - q_r|$ (bounded DOB)")
    _draw_bound(ax, result, signed=False)
    log_floor(ax, error)
    ax.set_ylabel("$|q - q_r|$ [rad]")
    axes[0][0].set_title("Joint positions: bounded DOB tracking the learned virtual reference (errors: Fig. 7)")
    axes[-1][0].set_xlabel("t [s]")
    return save_with_legend(fig, path)


JOINT_LOOPS = (   # one column each, in this order: the certified controller first
    ("dob", "bounded DOB", dict(color="C0", lw=0.9)),
    ("no_dob", "same controller, DOB off", dict(color="C1", lw=0.7)),
    ("pd", "PD + nominal gravity", dict(color="C2", lw=0.7)),
)
#: a per-joint panel draws the bound as lines only while it lies within this factor of the panel's
#: largest error; beyond it the lines would squash the errors to a flat line, so the value is written
BOUND_IN_VIEW = 3.0


def _joint_loops(result) -> list[tuple[str, str, dict]]:
    """(name, label, style) of each loop of ``result``, in :data:`JOINT_LOOPS` order, unknown ones last."""
    known = {name for name, _, _ in JOINT_LOOPS}
    return ([entry for entry in JOINT_LOOPS if entry[0] in result.loops]
            + [(name, name, {}) for name in result.loops if name not in known])


def _scale_to_the_errors(ax, t: np.ndarray, error: np.ndarray) -> tuple[float, str | None]:
    """Y range of a per-joint panel from its errors [rad] after :data:`MEASURED_AFTER_S` (the whole run
    if shorter), padded by 10 %. Returns the largest |e_j| in view and, when a larger start-up
    transient is clipped (the |e| panel below shows it), a note with its peak."""
    shown = error[t >= MEASURED_AFTER_S] if np.any(t >= MEASURED_AFTER_S) else error
    shown = shown[np.isfinite(shown)]
    if shown.size == 0:
        return 0.0, None
    low, high = float(np.min(shown)), float(np.max(shown))
    pad = 0.1 * max(high - low, 1e-12)
    ax.set_ylim(low - pad, high + pad)
    peak = float(np.nanmax(np.abs(error)))
    clipped = peak > max(abs(low), abs(high)) + pad
    return max(abs(low), abs(high)), (f"start-up peak {peak:.3g} rad: clipped" if clipped else None)


def _joint_bound(ax, result, largest: float) -> str | None:
    """The DOB's bound on a per-joint panel (|e_j| <= |e|): ±bound lines while they lie within
    :data:`BOUND_IN_VIEW` x the panel's ``largest`` error; else (returned) a note with its value, so
    the errors keep the panel's height."""
    bound = getattr(getattr(result, "design", None), "bound", None)
    if bound is None:
        return None
    if bound <= BOUND_IN_VIEW * largest:
        low, high = ax.get_ylim()
        _draw_bound(ax, result, signed=True)
        ax.set_ylim(min(low, -1.05 * bound), max(high, 1.05 * bound))
        return None
    ratio = f" ({bound / largest:.0f}x)" if largest > 0 else ""
    kind = "certified" if result.metrics.get("certified", True) else "design (not certified)"
    return f"{kind} bound ±{bound:.4g} rad: off scale{ratio}"


def _panel_notes(ax, notes: list, bound_note: str | None) -> None:
    """The notes of a per-joint panel in one line above its top right corner (outside the data); the
    text has gid ``"bound"`` when it gives the bound."""
    lines = [note for note in (*notes, bound_note) if note]
    if lines:
        ax.text(1.0, 1.02, "; ".join(lines), transform=ax.transAxes, fontsize=7, ha="right", va="bottom",
                color=BOUND_STYLE["color"] if bound_note else "0.3", gid="bound" if bound_note else None)


def fig7_joint_errors(result, path: str | Path) -> Figure:
    """Fig. 7: joint tracking errors e_j = q_j - q_rj [rad], one column per controller (the bounded DOB,
    the same controller with the DOB off, PD + nominal gravity), one row per joint, each panel scaled to
    its errors after the 5 s mark, and |e| [rad] (log, the same range in every column) at the bottom.
    The certified bound is the DOB's: drawn in the DOB's column only (written as a value where it is off
    a per-joint panel's scale)."""
    t = result.cartesian.t
    n = result.reference.shape[1] // 2
    loops = _joint_loops(result)
    fig, axes = plt.subplots(n + 1, len(loops), figsize=(9.0 if len(loops) == 1 else 5.2 * len(loops),
                                                         (2.0 if n > 3 else 2.5) * (n + 1)), sharex=True, squeeze=False)
    norms = []
    for c, (name, label, style) in enumerate(loops):
        error = result.loops[name].q - result.reference[:, :n]
        for j in range(n):
            ax = axes[j][c]
            ax.plot(t, error[:, j], zorder=2, label=label, **style)
            ax.set_ylabel(f"$e_{{{j + 1}}}$ [rad]")
            largest, clipped = _scale_to_the_errors(ax, t, error[:, j])
            _panel_notes(ax, [clipped], _joint_bound(ax, result, largest) if name == "dob" else None)
        norms.append(np.linalg.norm(error, axis=1))
        axes[n][c].semilogy(t, positive(norms[-1]), zorder=2, label=label, **style)
        axes[n][c].set_ylabel("|e| [rad]")
        axes[n][c].set_xlabel("t [s]")
        axes[0][c].set_title(label, loc="left", fontsize=10, pad=14)   # above the panel's notes
        if c > 0:
            axes[n][c].sharey(axes[n][0])
        if name == "dob":
            _draw_bound(axes[n][c], result, signed=False)
    log_floor(axes[n][0], np.concatenate(norms))
    for ax in axes.ravel():
        ax.axvline(MEASURED_AFTER_S, color="k", ls=":", lw=1, zorder=10,
                   label=f"t = {MEASURED_AFTER_S:g} s: errors measured after this")
    fig.suptitle("Joint tracking errors (the certified bound is the bounded DOB's)",
                 y=1.0 + 0.3 / fig.get_figheight())   # above the panels' titles (the PNG is cropped to fit)
    return save_with_legend(fig, path)
