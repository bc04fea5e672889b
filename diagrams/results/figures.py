"""Matplotlib figures of simulation results (PNG), one function per figure of the paper."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from diagrams.results.metrics import AXIS_NAMES, CartesianResult  # noqa: E402
from diagrams.results.metrics import gain_relative_error


# Every figure draws the reference curve (LQR twin, desired trajectory, joint reference) as a thick
# light-grey band underneath and the learned / controlled curve thin and coloured on top, so that
# both stay visible where they coincide; where they coincide everywhere, a difference panel shows
# what the eye cannot. Legends sit outside the data, to the right of each row.
REFERENCE_STYLE = dict(color="0.65", lw=3.0, solid_capstyle="butt", zorder=1)
DESIRED_STYLE = dict(color="k", ls="--", lw=1.0, zorder=4)


def _save(fig, path: str | Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def _legend_outside(ax, **kwargs) -> None:
    """Legend to the right of ``ax``, outside the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8, **kwargs)


def _save_grid(fig, axes, path: str | Path) -> Path:
    """Grid on every panel, one legend per row (outside the data, right of the last panel), save."""
    for row in axes:
        for ax in row:
            ax.grid(alpha=0.3)
        _legend_outside(row[-1])
    return _save(fig, path)


def _moving_mean(values: np.ndarray, T: float, seconds: float = 1.0) -> np.ndarray:
    """Centred moving mean over ``seconds``; near the ends, the mean of the samples that exist."""
    window = max(min(int(round(seconds / T)), len(values)), 1)   # runs shorter than the window
    kernel = np.ones(window)
    return np.convolve(values, kernel, mode="same") / np.convolve(np.ones(len(values)), kernel, mode="same")


def fig3_impedance_gain(result: CartesianResult, path: str | Path) -> Path:
    """Fig. 3: learned Lbar = [L1, L2] (on top) against the frozen-time LQR gain, both axes."""
    n_axes = result.learned.position.shape[1]
    eta_size = result.learned.gain.shape[2]
    fig, axes = plt.subplots(eta_size, n_axes, figsize=(6.5 * n_axes, 2.6 * eta_size), sharex=True, squeeze=False)
    for a in range(n_axes):
        for j in range(eta_size):
            ax = axes[j][a]
            if result.lqr is not None:
                ax.plot(result.t, result.lqr.gain[:, a, j], **REFERENCE_STYLE, label="LQR (knows Ae, Be)")
            ax.plot(result.t, result.learned.gain[:, a, j], color="C0", lw=0.9, zorder=3, label="Q-learning")
            ax.set_ylabel(f"$L_{j + 1}$ ({AXIS_NAMES[a]} axis)")
            ax.grid(alpha=0.3)
        axes[0][a].set_title(f"Impedance gain, {AXIS_NAMES[a]} axis")
        axes[-1][a].set_xlabel("t [s]")
    for j in range(eta_size):
        _legend_outside(axes[j][-1])
    return _save(fig, path)


def fig4_interaction_force(result: CartesianResult, path: str | Path) -> Path:
    """Fig. 4: interaction force fe, the environment position x against x_d, and the difference of
    the learned and LQR positions (the two loops coincide to the eye)."""
    n_axes = result.learned.position.shape[1]
    fig, axes = plt.subplots(3, n_axes, figsize=(6.5 * n_axes, 8.0), sharex=True, squeeze=False)
    Ud = result.config.exosystem.Ud_matrix[0]
    T = result.config.T
    for a in range(n_axes):
        ax = axes[0][a]
        ax.plot(result.t, result.learned.force[:, a], color="C0", lw=0.4, alpha=0.3,
                label="Q-learning, per sample (with exploration)")
        if result.lqr is not None:
            ax.plot(result.t, _moving_mean(result.lqr.force[:, a], T), **REFERENCE_STYLE, label="LQR, 1 s mean")
        ax.plot(result.t, _moving_mean(result.learned.force[:, a], T), color="C0", lw=1.0, zorder=3,
                label="Q-learning, 1 s mean")
        ax.set_ylabel(f"$f_e$ [N] ({AXIS_NAMES[a]})")
        ax.set_title(f"Interaction force and position, {AXIS_NAMES[a]} axis")
        ax = axes[1][a]
        ax.plot(result.t, result.learned.position[:, a], color="C0", lw=0.4, alpha=0.3,
                label="x (Q-learning), per sample")
        if result.lqr is not None:
            ax.plot(result.t, _moving_mean(result.lqr.position[:, a], T), **REFERENCE_STYLE, label="x (LQR), 1 s mean")
        ax.plot(result.t, _moving_mean(result.learned.position[:, a], T), color="C0", lw=1.0, zorder=3,
                label="x (Q-learning), 1 s mean")
        ax.plot(result.t, result.sigma[:, a, :] @ Ud, **DESIRED_STYLE, label="$x_d = U_d\\sigma$")
        ax.set_ylabel(f"x [m] ({AXIS_NAMES[a]})")
        ax = axes[2][a]
        if result.lqr is not None:   # the loops coincide to the eye: their difference, log scale
            difference = np.abs(result.learned.position[:, a] - result.lqr.position[:, a])
            ax.semilogy(result.t, np.maximum(difference, 1e-9), color="C1", lw=0.4, alpha=0.5, label="per sample")
            ax.semilogy(result.t, np.maximum(np.sqrt(_moving_mean(difference ** 2, T)), 1e-9), color="C3", lw=1.2,
                        label="1 s RMS")
        ax.set_ylabel("|x(Q-learning) - x(LQR)| [m]")
        ax.set_xlabel("t [s]")
    return _save_grid(fig, axes, path)


def fig5_cost_to_go(result: CartesianResult, path: str | Path) -> Path:
    """Fig. 5: cost-to-go estimate z'Hz of the learner (on top) and eta'P eta of the LQR twin, and
    their relative difference (log scale: it spans decades)."""
    n_axes = result.learned.position.shape[1]
    rows = 2 if result.lqr is not None else 1
    fig, axes = plt.subplots(rows, n_axes, figsize=(6.5 * n_axes, 3.2 * rows), sharex=True, squeeze=False)
    for a in range(n_axes):
        ax = axes[0][a]
        if result.lqr is not None:
            ax.plot(result.t, result.lqr.cost_to_go[:, a], **REFERENCE_STYLE, label="LQR $\\eta^T P \\eta$")
        ax.plot(result.t, result.learned.cost_to_go[:, a], color="C0", lw=0.8, zorder=3, label="Q-learning $z^T H z$")
        ax.set_yscale("symlog", linthresh=1e-4)
        ax.set_ylabel(f"cost-to-go ({AXIS_NAMES[a]} axis)")
        ax.set_title(f"Cost-to-go, {AXIS_NAMES[a]} axis")
        if result.lqr is not None:
            lqr = result.lqr.cost_to_go[:, a]
            relative = np.abs(result.learned.cost_to_go[:, a] - lqr) / np.maximum(np.abs(lqr), 1e-12)
            axes[1][a].semilogy(result.t, np.maximum(relative, 1e-8), color="C1", lw=0.6, label="|learned - LQR| / LQR")
            axes[1][a].set_ylabel("relative difference")
        axes[-1][a].set_xlabel("t [s]")
    return _save_grid(fig, axes, path)


def gain_error_figure(result: CartesianResult, path: str | Path) -> Path:
    """Relative gain error |L - L*| / |L*| (log scale), one panel per axis (the axes' errors are
    alike and would hide each other), with the environment damping on the right axis."""
    error = gain_relative_error(result)
    n_axes = error.shape[1]
    fig, axes = plt.subplots(n_axes, 1, figsize=(9, 2.8 * n_axes), sharex=True, squeeze=False)
    for a in range(n_axes):
        ax = axes[a][0]
        ax.semilogy(result.t, np.maximum(error[:, a], 1e-8), color=f"C{a}", lw=0.6, label=f"{AXIS_NAMES[a]} axis")
        ax.axhline(0.01, color="k", ls=":", lw=1, label="1 %")
        ax.set_ylabel(f"$|L - L^*| / |L^*|$ ({AXIS_NAMES[a]})")
        ax2 = ax.twinx()
        ax2.plot(result.t, result.learned.Ce[:, a], color="gray", lw=0.8, alpha=0.6, label="$C_e$ (right axis)")
        ax2.set_ylabel("$C_e$ [N s/m]", color="gray")
        handles = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
        ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.02), ncol=len(handles), fontsize=8,
                  borderaxespad=0.0)
        ax.grid(alpha=0.3)
    axes[-1][0].set_xlabel("t [s]")
    return _save(fig, path)


def fig6_joint_positions(result, path: str | Path) -> Path:
    """Fig. 6: joint angles q of the DOB loop (on top) against the virtual reference q_r (their
    difference is Fig. 7)."""
    t = result.cartesian.t
    n = result.reference.shape[1] // 2
    log = result.loops["dob"]
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.6 * n), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j][0]
        ax.plot(t, result.reference[:, j], **REFERENCE_STYLE, label=f"$q_{{r{j + 1}}}$ (reference)")
        ax.plot(t, log.q[:, j], color="C0", lw=0.7, zorder=3, label=f"$q_{j + 1}$ (DOB)")
        ax.set_ylabel(f"$q_{j + 1}$ [rad]")
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    axes[0][0].set_title("Joint positions: bounded DOB tracking the learned virtual reference (errors: Fig. 7)")
    axes[-1][0].set_xlabel("t [s]")
    return _save(fig, path)


JOINT_LOOPS = (   # drawn in this order: the largest errors first, the DOB on top
    ("pd", "PD + nominal gravity", dict(color="C2", lw=0.6)),
    ("no_dob", "same controller, DOB off", dict(color="C1", lw=0.6)),
    ("dob", "bounded DOB", dict(color="C0", lw=0.6)),
)


def fig7_joint_errors(result, path: str | Path) -> Path:
    """Fig. 7: joint tracking errors e = q - q_r of the DOB loop and the baselines, and |e| (log
    scale) with the certified bound and the 5 s mark after which errors are measured."""
    t = result.cartesian.t
    n = result.reference.shape[1] // 2
    fig, axes = plt.subplots(n + 1, 1, figsize=(9, 2.5 * (n + 1)), sharex=True, squeeze=False)
    known = {name for name, _, _ in JOINT_LOOPS}
    loops = [entry for entry in JOINT_LOOPS if entry[0] in result.loops]
    loops += [(name, name, {}) for name in result.loops if name not in known]
    for z, (name, label, style) in enumerate(loops):
        error = result.loops[name].q - result.reference[:, :n]
        for j in range(n):
            axes[j][0].plot(t, error[:, j], zorder=2 + z, label=label, **style)
        axes[n][0].semilogy(t, np.maximum(np.linalg.norm(error, axis=1), 1e-9), zorder=2 + z, label=label, **style)
    for j in range(n):
        axes[j][0].set_ylabel(f"$e_{j + 1}$ [rad]")
    if getattr(result.design, "bound", None) is not None:
        certified = result.metrics.get("certified", True)
        axes[n][0].axhline(result.design.bound, color="r", ls="--", lw=1.2, zorder=10,
                           label="certified bound" if certified else "design bound (not certified: bounds exceeded)")
    for ax in axes[:, 0]:
        ax.axvline(5.0, color="k", ls=":", lw=1, zorder=10, label="t = 5 s: errors measured after this")
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    axes[n][0].set_ylabel("|e| [rad]")
    axes[n][0].set_xlabel("t [s]")
    axes[0][0].set_title("Joint tracking errors")
    return _save(fig, path)
