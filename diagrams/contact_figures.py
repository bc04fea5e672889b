"""Contact-mode figures (PNG): learned policy vs the oracle, forces and tip penetration."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from diagrams.metrics import AXIS_NAMES  # noqa: E402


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


def _moving_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving mean over ``window`` samples (shorter at the ends), per column."""
    window = max(1, min(int(window), len(values)))
    kernel = np.ones(window)
    counts = np.convolve(np.ones(len(values)), kernel, mode="same")
    return np.stack([np.convolve(column, kernel, mode="same") / counts for column in values.T], axis=1)


def _zoom_window(result, seconds: float = 2.0) -> slice:
    """A window of ``seconds`` in the middle of the second half of the run (raw signals)."""
    n = len(result.t)
    width = max(2, min(n // 4, int(round(seconds / result.config.T))))
    start = max(0, (3 * n) // 4 - width // 2)
    return slice(start, start + width)


def fig_contact_force(result, path: str | Path) -> Path:
    """Per axis: measured and true step-averaged force with the oracle policy's force (1 s moving
    mean over the run, and raw over a 2 s zoom), then the tip penetration x with its reference, the
    set point and the oracle loop's x (same two views)."""
    learned = result.loops["learned"]
    oracle = result.loops.get("oracle")
    xd = result.sigma @ result.config.exosystem.Ud_matrix[0]
    window = int(round(1.0 / result.config.T))
    zoom = _zoom_window(result)
    mean = lambda values: _moving_mean(values, window)   # noqa: E731
    fig, axes = plt.subplots(4, 2, figsize=(12, 11), squeeze=False)
    for a in range(2):
        for row, (part, title) in enumerate(((slice(None), "1 s moving mean"), (zoom, "raw, zoom"))):
            view = (lambda v: mean(v)[part]) if row == 0 else (lambda v: v[part])
            t = result.t[part]
            ax = axes[row][a]
            ax.plot(t, view(learned.fe_measured)[:, a], lw=2.0, color="0.75", label="measured (sensor)")
            ax.plot(t, view(learned.fe)[:, a], lw=1.0, color="C0", label="true, averaged over the sample")
            if oracle is not None:
                ax.plot(t, view(oracle.fe)[:, a], "k--", lw=0.9, label="oracle policy (same exploration)")
            ax.set_ylabel(f"$f_e$ ({AXIS_NAMES[a]}) [N]")
            ax.set_title(f"Contact force, {AXIS_NAMES[a]} axis ({title})")
            ax.grid(alpha=0.3)
            ax = axes[row + 2][a]
            ax.plot(t, 1e3 * view(xd)[:, a], color="C2", lw=1.0, label="set point $U_d\\sigma$")
            ax.plot(t, 1e3 * view(learned.xr)[:, a], lw=0.8, color="C1", label="reference $x_r(k+1)$")
            ax.plot(t, 1e3 * view(learned.x)[:, a], lw=1.0, color="C0", label="tip penetration x")
            if oracle is not None:
                ax.plot(t, 1e3 * view(oracle.x)[:, a], "k--", lw=0.9, label="oracle loop x")
            ax.set_ylabel("x [mm]")
            ax.set_title(f"Tip penetration, {AXIS_NAMES[a]} axis ({title})")
            ax.grid(alpha=0.3)
        axes[3][a].set_xlabel("t [s]")
    axes[1][0].legend(loc="best", fontsize=8)
    axes[3][0].legend(loc="best", fontsize=8)
    return _save(fig, path)
