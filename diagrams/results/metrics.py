"""Result containers and the metrics written to metrics.json (Cartesian loop, joint loops, LMI).

Logs are read from :class:`VectorLogSink` s publishing at period T: the sample at t = kT is taken
before the discrete updates at kT, i.e. it shows x(k), fe(k), Lbar(k) of the same tick.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diagrams.config import CartesianConfig
from diagrams.errors import SimulationDiverged
from diagrams.results.certificate import as_json, disturbance_bounds, lumped_disturbance
from systems.qlearning import augmented_weights

AXIS_NAMES = ("x", "y", "z")

# ----------------------------------------------------------------------------------------------
# Cartesian results and metrics
# ----------------------------------------------------------------------------------------------
@dataclass
class LoopLog:
    """Per-sample arrays of one Cartesian loop (rows = samples k = 0..N-1)."""

    position: np.ndarray      # (N, n_axes) x(k) [m]
    force: np.ndarray         # (N, n_axes) fe(k) [N]
    gain: np.ndarray          # (N, n_axes, 1+m) Lbar(k)
    cost_to_go: np.ndarray    # (N, n_axes)
    Ce: np.ndarray            # (N, n_axes)
    Ke: np.ndarray            # (N, n_axes)


@dataclass
class CartesianResult:
    config: CartesianConfig
    t: np.ndarray
    sigma: np.ndarray          # (N, n_axes, m)
    learned: LoopLog
    lqr: LoopLog | None
    wall_s: float
    metrics: dict = field(default_factory=dict)


def stage_costs(log: LoopLog, sigma: np.ndarray, S: float, R: float, Ud: np.ndarray) -> np.ndarray:
    """r(k) = eta' Sbar eta + fe' R fe per sample and axis (eq. 15, 17)."""
    Sbar, Rbar = augmented_weights(S, R, Ud)
    eta = np.concatenate([log.position[:, :, None], sigma], axis=2)      # (N, n_axes, 1+m)
    quad = np.einsum("kai,ij,kaj->ka", eta, Sbar, eta)
    return quad + float(np.squeeze(Rbar)) * log.force ** 2


def evaluation_window(config: CartesianConfig, n: int) -> slice:
    """The second environment period for a sinusoid profile long enough, else the second half."""
    env = config.environment
    if env.kind == "sinusoid" and env.Ce_rate > 0:
        period = int(round(2.0 * np.pi / env.Ce_rate))
        if n >= 2 * period:
            return slice(period, 2 * period)
    return slice(n // 2, n)


def steps_to_within(error: np.ndarray, tolerance: float = 0.01, hold: int = 100) -> int | None:
    """First sample after which ``error`` stays below ``tolerance`` for ``hold`` samples."""
    below = error < tolerance
    run = 0
    for k in range(len(below)):
        run = run + 1 if below[k] else 0
        if run >= hold:
            return k - hold + 1
    return None


def cartesian_metrics(result: CartesianResult) -> dict:
    config = result.config
    n = len(result.t)
    window = evaluation_window(config, n)
    first_second = int(round(1.0 / config.T))
    Ud = config.exosystem.Ud_matrix
    learned_cost = stage_costs(result.learned, result.sigma, config.learner.S, config.learner.R, Ud)
    metrics = {}
    for axis in range(result.learned.position.shape[1]):
        name = AXIS_NAMES[axis]
        x = result.learned.position[:, axis]
        steps = np.abs(np.diff(x))
        entry = {"max_reference_step_m": float(np.max(steps[first_second:])) if n > first_second + 1 else None,
                 "max_reference_step_all_m": float(np.max(steps)) if n > 1 else None,
                 "x_final_m": float(x[-1]),
                 "force_rms_N": float(np.sqrt(np.mean(result.learned.force[:, axis] ** 2)))}
        if result.lqr is not None:
            L = result.learned.gain[:, axis, :]
            L_star = result.lqr.gain[:, axis, :]
            error = np.linalg.norm(L - L_star, axis=1) / np.linalg.norm(L_star, axis=1)
            lqr_cost = stage_costs(result.lqr, result.sigma, config.learner.S, config.learner.R, Ud)
            entry.update({
                "gain_rel_error_median": float(np.median(error[window])),
                "gain_rel_error_max": float(np.max(error[window])),
                "gain_rel_error_final": float(error[-1]),
                "evaluation_window_samples": [int(window.start), int(window.stop)],
                "steps_to_1pct": steps_to_within(error, 0.01, 100),
                "cost_ratio_vs_lqr": float(np.sum(learned_cost[:, axis]) / np.sum(lqr_cost[:, axis])),
            })
        metrics[name] = entry
    return metrics


def gain_relative_error(result: CartesianResult) -> np.ndarray:
    """(N, n_axes) |Lbar - Lbar_lqr| / |Lbar_lqr| per sample."""
    L, L_star = result.learned.gain, result.lqr.gain
    return np.linalg.norm(L - L_star, axis=2) / np.linalg.norm(L_star, axis=2)


# ----------------------------------------------------------------------------------------------
# Joint-space results and metrics (the lumped disturbance: diagrams.results.certificate)
# ----------------------------------------------------------------------------------------------
@dataclass
class JointLog:
    """Per-sample arrays of one joint-space loop (rows = samples k)."""

    q: np.ndarray                 # (N, n) joint angles [rad]
    v: np.ndarray                 # (N, n) joint velocities [rad/s]
    torque: np.ndarray            # (N, n) actuator torque tau(k) [N m]
    disturbance_estimate: np.ndarray   # (N, 2n) F_hat(k)
    saturation: np.ndarray        # (N, n) 0/1
    interaction: np.ndarray       # (N, n) J^T fe [N m]


@dataclass
class FullResult:
    config: object
    cartesian: CartesianResult
    reference: np.ndarray         # (N, 2n) q_bar_r(k)
    loops: dict
    design: object
    model: object
    wall_s: float
    calibration: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    recording: object = None      # its Cartesian side as the joint loops read it (diagrams.run.replay)


def joint_metrics(result: FullResult) -> dict:
    config = result.config
    after = int(round(5.0 / config.T))
    n = result.reference.shape[1] // 2
    q_r = result.reference[:, :n]
    metrics: dict = {"rms_error_after_5s": {}, "max_error_after_5s": {}, "saturation_fraction": {},
                     "max_torque_Nm": {}}
    for name, log in result.loops.items():
        error = np.linalg.norm(log.q - q_r, axis=1)
        tail = error[after:]
        metrics["rms_error_after_5s"][name] = float(np.sqrt(np.mean(tail ** 2))) if len(tail) else None
        metrics["max_error_after_5s"][name] = float(np.max(tail)) if len(tail) else None
        metrics["saturation_fraction"][name] = float(np.mean(np.any(log.saturation > 0.5, axis=1)))
        metrics["max_torque_Nm"][name] = float(np.max(np.abs(log.torque)))
        if not np.all(np.isfinite(log.q)):
            raise SimulationDiverged(f"joint loop {name!r} produced non-finite joint angles", None,
                                     f"plant_{name}", "state")
    metrics["certified_bound"] = None             # no design (PD only) or printed gains: nothing certified
    if result.design is not None and getattr(result.design, "bound", None) is not None:
        metrics["certified_bound"] = float(result.design.bound)
        if "dob" in result.loops and metrics["max_error_after_5s"]["dob"] is not None:
            metrics["dob_inside_certified_bound_after_5s"] = bool(
                metrics["max_error_after_5s"]["dob"] <= result.design.bound)
            _, w = lumped_disturbance(result.loops["dob"], result.model)
            metrics["lumped_disturbance"] = disturbance_bounds(w, getattr(result.design, "Wf", None))
    rms = metrics["rms_error_after_5s"]
    if "dob" in rms and "no_dob" in rms and rms["dob"]:
        metrics["rms_ratio_no_dob_over_dob"] = rms["no_dob"] / rms["dob"]
    if "dob" in rms and "pd" in rms and rms["dob"]:
        metrics["rms_ratio_pd_over_dob"] = rms["pd"] / rms["dob"]
    return metrics


def lmi_metrics(design) -> dict:
    """The ``"lmi"`` section of metrics.json, from the design's independent numpy certificate."""
    certificate = design.verify()
    return {"status": "certified", "lam": float(design.lam), "bound": float(design.bound),
            "solve_time_s": float(design.solve_time_s), "solver": design.solver,
            "n_solves": int(design.n_solves), "n_vertices": int(certificate.n_vertices),
            "max_vertex_spectral_radius": float(certificate.max_vertex_spectral_radius),
            "observer_spectral_radius": float(certificate.observer_spectral_radius),
            "max_lmi_eigenvalue": float(certificate.max_lmi_eigenvalue),
            "linear_region_margins_Nm": [float(v) for v in certificate.linear_region_margins],
            "wbar": as_json(design.wbar), "dbar": as_json(design.dbar), "ebar": float(getattr(design, "ebar", 0.0)),
            "bound_form": design.bound_form, "bound_per_joint": design.bound_per_joint.tolist(),
            "budget_margin": float(certificate.budget_margin),
            "solver_statuses": {status: int(count) for status, count in getattr(design, "solver_statuses", ())},
            "tau_max": [float(v) for v in np.atleast_1d(design.tau_max)]}
