"""Contact mode's results: per-sample logs of the contact loops, the run's result record and its
metrics (policy error against the cross-term oracle, stage cost, joint-side bounds).
Built by :mod:`diagrams.run.contact_run`, drawn by :mod:`diagrams.results.contact_figures`."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diagrams.config import ScenarioConfig
from diagrams.results.baselines import contact_baselines, sampled_contact
from diagrams.results.certificate import disturbance_bounds, lumped_disturbance
from diagrams.results.metrics import AXIS_NAMES, evaluation_window
from systems.contact_learning import ContactConfig
from systems.fixed_impedance import fixed_impedance_baselines


@dataclass
class ContactLog:
    """Per-sample arrays of one contact loop (rows k = 0..N-1; see the module docstring)."""

    x: np.ndarray               # (N, n_a) [m], n_a learned axes (two-link: 2)
    xr: np.ndarray              # (N, n_a) [m]
    fe: np.ndarray              # (N, n_a) [N]
    fe_measured: np.ndarray     # (N, n_a) [N]
    gain: np.ndarray            # (N, n_a, 1+m)
    exploration: np.ndarray     # (N, n_a) [m]
    joint: object               # diagrams.run.simulate.JointLog (N rows, n joints)
    q_reference: np.ndarray     # (N, 2 n) q_bar_r(k) [q; qdot]


@dataclass
class ContactResult:
    config: ScenarioConfig
    contact: ContactConfig
    t: np.ndarray               # (N,)
    sigma: np.ndarray           # (N, n_a, m)
    Ce: np.ndarray              # (N, n_a) [N s/m]
    Ke: np.ndarray              # (N, n_a) [N/m]
    oracle_gain: np.ndarray     # (N, n_a, 1+m)
    loops: dict
    design: object
    model: object
    wall_s: float
    calibration: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    axes: tuple | None = None   # names of the learned axes (world order); None: AXIS_NAMES[:n_a]

    @property
    def axis_names(self) -> tuple:
        """The learned axes' names, one per column of ``Ce`` (``"x"``, ``"y"``, ``"z"``)."""
        return tuple(self.axes) if self.axes is not None else AXIS_NAMES[:self.Ce.shape[1]]

    @property
    def n_joints(self) -> int:
        """Joints of the arm (columns of the learned loop's q)."""
        return int(self.loops["learned"].joint.q.shape[1])


def stage_cost(log: ContactLog, sigma: np.ndarray, S: float, R: float, Ud: np.ndarray) -> np.ndarray:
    """r(k) = S (x - Ud sigma)^2 + R fe^2 per sample and axis (eq. 9), with the true averaged force."""
    error = log.x - sigma @ Ud[0]
    return S * error ** 2 + R * log.fe ** 2


def policy_error(result: ContactResult) -> np.ndarray:
    """(N, n_a) |K - K_oracle| / |K_oracle| (2-norms) per sample and axis."""
    K = result.loops["learned"].gain
    return np.linalg.norm(K - result.oracle_gain, axis=2) / np.linalg.norm(result.oracle_gain, axis=2)


def contact_metrics(result: ContactResult) -> dict:
    config = result.config
    n = len(result.t)
    window = evaluation_window(config, n)
    after = min(int(round(1.0 / config.T)), max(n - 2, 0))
    learner, Ud = config.learner, config.exosystem.Ud_matrix
    learned = result.loops["learned"]
    error = policy_error(result)
    cost = stage_cost(learned, result.sigma, learner.S, learner.R, Ud)
    oracle = result.loops.get("oracle")
    oracle_cost = stage_cost(oracle, result.sigma, learner.S, learner.R, Ud) if oracle is not None else None
    metrics: dict = {"evaluation_window_samples": [int(window.start), int(window.stop)]}
    for axis, axis_name in enumerate(result.axis_names):
        steps = np.abs(np.diff(np.concatenate([[0.0], learned.xr[:, axis]])))
        entry = {
            "policy_rel_error_median": float(np.median(error[window, axis])),
            "policy_rel_error_max": float(np.max(error[window, axis])),
            "policy_rel_error_final": float(error[-1, axis]),
            "cost_ratio_vs_oracle": (float(np.sum(cost[window, axis]) / np.sum(oracle_cost[window, axis]))
                                     if oracle_cost is not None else None),
            "max_reference_step_m": float(np.max(steps[after:])),
            "max_reference_step_all_m": float(np.max(steps)),
            "tip_tracking_rms_m": float(np.sqrt(np.mean((learned.x[1:, axis] - learned.xr[:-1, axis]) ** 2))),
            "force_mean_N": float(np.mean(learned.fe[window, axis])),
            "oracle_force_mean_N": float(np.mean(oracle.fe[window, axis])) if oracle is not None else None,
            "measured_minus_true_force_std_N": float(np.std(learned.fe_measured[window, axis]
                                                            - learned.fe[window, axis])),
            "x_final_m": float(learned.x[-1, axis]),
        }
        if result.axes is not None:          # a URDF arm at physical scale (the two-link keys stay as they were)
            entry.update(physical_axis_metrics(result, axis, window))
        entry["baselines"] = contact_baselines(result, axis, window, entry["cost_ratio_vs_oracle"])
        metrics[axis_name] = entry
    return metrics


def physical_axis_metrics(result: ContactResult, axis: int, window: slice) -> dict:
    """The robot contact run's extra numbers of axis ``axis`` over ``window``: the force offset the
    learner saw (mean fm - fe [N]), the mean |fe| [N], and the fixed-impedance baselines of
    :func:`systems.fixed_impedance.fixed_impedance_baselines` on the logged profile and exploration
    (best constant K in hindsight, oracle of the mean damping): each one's accumulated cost under the
    run's exploration relative to the oracle policy's (``*_cost_ratio_vs_oracle``, beside the
    learner's ``cost_ratio_vs_oracle``) and its oracle-criterion ratio (>= 1)."""
    learned = result.loops["learned"]
    baselines = fixed_impedance_baselines(sampled_contact(result, axis), window, oracle=result.oracle_gain[:, axis, :])
    entry = {"force_offset_seen_N": float(np.mean(learned.fe_measured[window, axis] - learned.fe[window, axis])),
             "force_abs_mean_N": float(np.mean(np.abs(learned.fe[window, axis])))}
    for name in ("best_constant", "mean_damping"):
        entry[f"{name}_K"] = [float(v) for v in baselines[name]["K"]]
        entry[f"{name}_cost_ratio_vs_oracle"] = float(baselines[name]["cost_ratio_vs_oracle"])
        entry[f"{name}_oracle_cost_ratio"] = float(baselines[name]["oracle_cost_ratio"])
    return entry


def joint_contact_metrics(result: ContactResult) -> dict:
    """Joint RMS / max error after 5 s, saturation after 1 s, peak torque per loop; the measured
    lumped disturbance of the learned loop and the design's bound (``certified_bound``, which
    :func:`diagrams.run.calibration.run_calibrated` keeps only when the certificate's hypotheses hold)."""
    T = result.config.T
    n = len(result.t)
    after5, after1 = min(int(round(5.0 / T)), n - 1), min(int(round(1.0 / T)), n - 1)
    metrics: dict = {"rms_error_after_5s": {}, "max_error_after_5s": {}, "saturation_fraction_after_1s": {},
                     "max_torque_Nm": {}, "max_torque_after_1s_Nm": {}}
    for name, log in result.loops.items():
        e = np.linalg.norm(log.joint.q - log.q_reference[:, :result.n_joints], axis=1)[after5:]
        metrics["rms_error_after_5s"][name] = float(np.sqrt(np.mean(e ** 2)))
        metrics["max_error_after_5s"][name] = float(np.max(e))
        metrics["saturation_fraction_after_1s"][name] = float(np.mean(np.any(log.joint.saturation[after1:] > 0.5,
                                                                             axis=1)))
        metrics["max_torque_Nm"][name] = float(np.max(np.abs(log.joint.torque)))
        metrics["max_torque_after_1s_Nm"][name] = float(np.max(np.abs(log.joint.torque[after1:])))
    metrics["saturation_after_1s"] = any(v > 0 for v in metrics["saturation_fraction_after_1s"].values())
    bound = getattr(result.design, "bound", None)
    metrics["certified_bound"] = None      # set by the certificate check (diagrams.run.calibration) when it holds
    if bound is not None:
        _, w = lumped_disturbance(result.loops["learned"].joint, result.model)
        metrics["lumped_disturbance"] = disturbance_bounds(w)
        metrics["certified_bound"] = float(bound)
        metrics["inside_bound_after_5s"] = bool(metrics["max_error_after_5s"]["learned"] <= bound)
    return metrics
