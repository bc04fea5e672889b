"""Matplotlib figures of simulation results (PNG), one function per figure of the paper."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from diagrams.simulate import AXIS_NAMES, CartesianResult  # noqa: E402


def _save(fig, path: str | Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def fig3_impedance_gain(result: CartesianResult, path: str | Path) -> Path:
    """Fig. 3: learned Lbar = [L1, L2] against the frozen-time LQR gain, both axes."""
    n_axes = result.learned.position.shape[1]
    eta_size = result.learned.gain.shape[2]
    fig, axes = plt.subplots(eta_size, n_axes, figsize=(6 * n_axes, 2.6 * eta_size), sharex=True, squeeze=False)
    for a in range(n_axes):
        for j in range(eta_size):
            ax = axes[j][a]
            if result.lqr is not None:
                ax.plot(result.t, result.lqr.gain[:, a, j], "k--", lw=1.2, label="LQR (knows Ae, Be)")
            ax.plot(result.t, result.learned.gain[:, a, j], lw=1.0, label="Q-learning")
            ax.set_ylabel(f"$L_{j + 1}$ ({AXIS_NAMES[a]} axis)")
            ax.grid(alpha=0.3)
        axes[0][a].set_title(f"Impedance gain, {AXIS_NAMES[a]} axis")
        axes[-1][a].set_xlabel("t [s]")
    axes[0][0].legend(loc="best")
    return _save(fig, path)


def fig4_interaction_force(result: CartesianResult, path: str | Path) -> Path:
    """Fig. 4: interaction force fe (learned and LQR loops) and the environment position."""
    n_axes = result.learned.position.shape[1]
    fig, axes = plt.subplots(2, n_axes, figsize=(6 * n_axes, 5.5), sharex=True, squeeze=False)
    Ud = result.config.exosystem.Ud_matrix[0]
    for a in range(n_axes):
        ax = axes[0][a]
        window = max(min(int(round(1.0 / result.config.T)), len(result.t)), 1)   # runs shorter than 1 s
        kernel = np.ones(window) / window
        ax.plot(result.t, result.learned.force[:, a], color="tab:blue", lw=0.4, alpha=0.35,
                label="Q-learning, per sample (with exploration)")
        ax.plot(result.t, np.convolve(result.learned.force[:, a], kernel, mode="same"), color="tab:blue", lw=1.4,
                label="Q-learning, 1 s mean")
        if result.lqr is not None:
            ax.plot(result.t, np.convolve(result.lqr.force[:, a], kernel, mode="same"), "k--", lw=1.0,
                    label="LQR, 1 s mean")
        ax.set_ylabel(f"$f_e$ [N] ({AXIS_NAMES[a]})")
        ax.set_title(f"Interaction force, {AXIS_NAMES[a]} axis")
        ax.grid(alpha=0.3)
        ax = axes[1][a]
        ax.plot(result.t, result.sigma[:, a, :] @ Ud, "k--", lw=1, label="$x_d = U_d\\sigma$")
        ax.plot(result.t, result.learned.position[:, a], lw=0.8, label="x (Q-learning)")
        if result.lqr is not None:
            ax.plot(result.t, result.lqr.position[:, a], lw=0.8, alpha=0.7, label="x (LQR)")
        ax.set_ylabel(f"x [m] ({AXIS_NAMES[a]})")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0][0].legend(loc="best")
    axes[1][0].legend(loc="best")
    return _save(fig, path)


def fig5_cost_to_go(result: CartesianResult, path: str | Path) -> Path:
    """Fig. 5: cost-to-go estimate z'Hz of the learner (and eta'P eta of the LQR twin)."""
    n_axes = result.learned.position.shape[1]
    fig, axes = plt.subplots(1, n_axes, figsize=(6 * n_axes, 3.5), squeeze=False)
    for a in range(n_axes):
        ax = axes[0][a]
        ax.plot(result.t, result.learned.cost_to_go[:, a], lw=0.8, label="Q-learning $z^T H z$")
        if result.lqr is not None:
            ax.plot(result.t, result.lqr.cost_to_go[:, a], "k--", lw=1, label="LQR $\\eta^T P \\eta$")
        ax.set_yscale("symlog", linthresh=1e-4)
        ax.set_title(f"Cost-to-go, {AXIS_NAMES[a]} axis")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0][0].legend(loc="best")
    return _save(fig, path)


def gain_error_figure(result: CartesianResult, path: str | Path) -> Path:
    """Relative gain error |L - L*| / |L*| per axis (log scale), with the environment damping."""
    from diagrams.simulate import gain_relative_error

    error = gain_relative_error(result)
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for a in range(error.shape[1]):
        ax.semilogy(result.t, np.maximum(error[:, a], 1e-8), lw=0.7, label=f"{AXIS_NAMES[a]} axis")
    ax.axhline(0.01, color="k", ls=":", lw=1, label="1 %")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("relative gain error")
    ax2 = ax.twinx()
    ax2.plot(result.t, result.learned.Ce[:, 0], color="gray", lw=0.8, alpha=0.6)
    ax2.set_ylabel("$C_e$ [N s/m]", color="gray")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def fig6_joint_positions(result, path: str | Path) -> Path:
    """Fig. 6: joint angles q of the DOB loop against the virtual reference q_r."""
    t = result.cartesian.t
    n = result.reference.shape[1] // 2
    log = result.loops["dob"]
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.6 * n), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j][0]
        ax.plot(t, result.reference[:, j], "k--", lw=1.2, label=f"$q_{{r{j + 1}}}$ (reference)")
        ax.plot(t, log.q[:, j], lw=0.9, label=f"$q_{j + 1}$ (DOB)")
        ax.set_ylabel(f"$q_{j + 1}$ [rad]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
    axes[0][0].set_title("Joint positions: bounded DOB tracking the learned virtual reference")
    axes[-1][0].set_xlabel("t [s]")
    return _save(fig, path)


def fig7_joint_errors(result, path: str | Path) -> Path:
    """Fig. 7: joint tracking errors e = q - q_r of the DOB loop and the baselines, and |e| with the
    certified bound."""
    t = result.cartesian.t
    n = result.reference.shape[1] // 2
    labels = {"dob": "bounded DOB", "no_dob": "same, DOB off", "pd": "PD + nominal gravity"}
    fig, axes = plt.subplots(n + 1, 1, figsize=(8, 2.5 * (n + 1)), sharex=True, squeeze=False)
    for name, log in result.loops.items():
        error = log.q - result.reference[:, :n]
        for j in range(n):
            axes[j][0].plot(t, error[:, j], lw=0.7, label=labels.get(name, name))
        axes[n][0].semilogy(t, np.maximum(np.linalg.norm(error, axis=1), 1e-9), lw=0.7, label=labels.get(name, name))
    for j in range(n):
        axes[j][0].set_ylabel(f"$e_{j + 1}$ [rad]")
        axes[j][0].grid(alpha=0.3)
    if getattr(result.design, "bound", None) is not None:
        certified = result.metrics.get("certified", True)
        axes[n][0].axhline(result.design.bound, color="r", ls="--", lw=1,
                           label="certified bound" if certified else "design bound (not certified: bounds exceeded)")
    axes[n][0].axvline(5.0, color="gray", ls=":", lw=1)
    axes[n][0].set_ylabel("|e| [rad]")
    axes[n][0].set_xlabel("t [s]")
    axes[n][0].grid(alpha=0.3)
    axes[0][0].legend(loc="best")
    axes[n][0].legend(loc="best")
    axes[0][0].set_title("Joint tracking errors")
    return _save(fig, path)
