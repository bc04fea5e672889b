"""Contact-mode figures (PNG): learned policy vs the oracle, forces and tip penetration."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from diagrams.simulate import AXIS_NAMES  # noqa: E402


def _save(fig, path: str | Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def fig_contact_policy(result, path: str | Path) -> Path:
    """Learned greedy K_j (solid) against the oracle (dashed) per axis, and the relative error."""
    from diagrams.contact_run import policy_error

    learned = result.loops["learned"].gain
    eta_size = learned.shape[2]
    error = policy_error(result)
    fig, axes = plt.subplots(eta_size + 1, 2, figsize=(12, 2.6 * (eta_size + 1)), sharex=True, squeeze=False)
    for a in range(2):
        for j in range(eta_size):
            ax = axes[j][a]
            ax.plot(result.t, result.oracle_gain[:, a, j], "k--", lw=1.4, label="oracle (knows Ce, Ke)")
            ax.plot(result.t, learned[:, a, j], lw=0.9, label="Q-learning (measured force and motion)")
            ax.set_ylabel(f"$K_{j + 1}$ ({AXIS_NAMES[a]} axis)")
            ax.grid(alpha=0.3)
        ax = axes[eta_size][a]
        ax.semilogy(result.t, np.maximum(error[:, a], 1e-6), lw=0.8, color="C3")
        ax.set_ylabel("|K - K*| / |K*|")
        ax.grid(alpha=0.3, which="both")
        ax.set_xlabel("t [s]")
        axes[0][a].set_title(f"Position policy a = K1 x + K2 sigma, {AXIS_NAMES[a]} axis")
    axes[min(1, eta_size - 1)][0].legend(loc="center", framealpha=0.8)   # K2 keeps the centre free
    return _save(fig, path)


def fig_contact_force(result, path: str | Path) -> Path:
    """Per axis: measured and true step-averaged force with the oracle policy's force; tip
    penetration x with its reference and the oracle loop's x."""
    learned = result.loops["learned"]
    oracle = result.loops.get("oracle")
    xd = result.sigma @ result.config.exosystem.Ud_matrix[0]
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True, squeeze=False)
    for a in range(2):
        ax = axes[0][a]
        ax.plot(result.t, learned.fe_measured[:, a], lw=0.4, color="0.65", label="measured (sensor)")
        ax.plot(result.t, learned.fe[:, a], lw=1.0, color="C0", label="true, averaged over the sample")
        if oracle is not None:
            ax.plot(result.t, oracle.fe[:, a], "k--", lw=1.0, label="oracle policy (same exploration)")
        ax.set_ylabel(f"$f_e$ ({AXIS_NAMES[a]}) [N]")
        ax.grid(alpha=0.3)
        ax.set_title(f"Contact force, {AXIS_NAMES[a]} axis")
        ax = axes[1][a]
        ax.plot(result.t, 1e3 * xd[:, a], color="C2", lw=1.0, label="set point $U_d\\sigma$")
        ax.plot(result.t, 1e3 * learned.xr[:, a], lw=0.4, color="C1", alpha=0.7, label="reference $x_r(k+1)$")
        ax.plot(result.t, 1e3 * learned.x[:, a], lw=0.9, color="C0", label="tip penetration x")
        if oracle is not None:
            ax.plot(result.t, 1e3 * oracle.x[:, a], "k--", lw=0.9, label="oracle loop x")
        ax.set_ylabel("x [mm]")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0][0].legend(loc="best", fontsize=8)
    axes[1][0].legend(loc="best", fontsize=8)
    return _save(fig, path)
