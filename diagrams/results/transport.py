"""What a run over LCM adds to its report: the station's log (``station.csv``), the transport's
numbers (``metrics.json["transport"]``, computed by ``diagrams.run.lockstep.transport_metrics``) and,
for a stopped run, what the arm did after the stop (:func:`hold_metrics`)."""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class StationLog:
    """Per station tick (rows k): ``t`` [s], ``q`` (N, n) [rad], ``v``, ``tau_received`` (N, n) [N m]
    (the latest command at kT, before the command of sample k arrives: the one that acted on
    [(k-1)T, kT)), ``command_age_s`` (N,) (kT - its stamp; nan before the first), ``used`` (N,) 0/1,
    ``tau_external`` (N, n) [N m] the status's ``joint_torque_external`` as published (the driver's sign:
    minus Drake's convention for the Panda), ``utime`` (N,) [us] of the latest command (0 before the first)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau_received: np.ndarray
    command_age_s: np.ndarray
    used: np.ndarray
    tau_external: np.ndarray | None = None
    utime: np.ndarray | None = None


def write_station_csv(log: StationLog, path) -> Path:
    """``station.csv``: t, q1..qn, tau_commanded1..n (as received), command_age_s, used,
    tau_external1..n (as published)."""
    n = log.q.shape[1]
    path = Path(path)
    external = log.tau_external if log.tau_external is not None else np.full_like(log.q, np.nan)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t"] + [f"q{i + 1}" for i in range(n)] + [f"tau_commanded{i + 1}" for i in range(n)]
                        + ["command_age_s", "used"] + [f"tau_external{i + 1}" for i in range(n)])
        for k in range(len(log.t)):
            writer.writerow([f"{log.t[k]:.6f}"] + [f"{v:.10g}" for v in log.q[k]]
                            + [f"{v:.10g}" for v in log.tau_received[k]] + [f"{log.command_age_s[k]:.6g}"]
                            + [f"{int(log.used[k])}"] + [f"{v:.10g}" for v in external[k]])
    return path


def hold_metrics(log: StationLog, stop_time: float) -> dict:
    """What the station's arm did after a stop at ``stop_time`` [s]: the largest |q - q(stop)| per joint
    [rad] over the rest of the log (q(stop) the row at the stop), the commands received after it
    (distinct stamps), how many of those rows are a zero torque vector, the time the driver's expiry
    hold took over (the first unused row after the stop) and how long the log runs on [s]."""
    at = int(np.argmin(np.abs(log.t - stop_time)))
    after = log.t > stop_time + 1e-9
    change = np.max(np.abs(log.q[after] - log.q[at]), axis=0) if np.any(after) else np.zeros(log.q.shape[1])
    stamps = log.utime[after] if log.utime is not None else np.zeros(int(np.sum(after)))
    new = sorted({int(u) for u in stamps} - ({int(log.utime[at])} if log.utime is not None else set()))
    zero_rows = int(np.sum(np.all(log.tau_received[after] == 0.0, axis=1)))
    unused = np.flatnonzero(after & (log.used < 0.5))
    return {"q_stop_rad": log.q[at].tolist(), "max_abs_q_change_rad": change.tolist(),
            "max_abs_q_change_max_rad": float(np.max(change)), "commands_after_stop": len(new),
            "zero_command_rows_after_stop": zero_rows,
            "driver_hold_from_s": float(log.t[unused[0]]) if len(unused) else None,
            "logged_until_s": float(log.t[-1])}


def external_torque_check(tau_published: np.ndarray, q: np.ndarray, force_world: np.ndarray, jacobian,
                          tolerance: float = 0.05) -> dict:
    """Contact mode: the published ``joint_torque_external`` (N, n) against minus J(q)^T f (the driver's
    sign for the Panda, Drake's manipulation/README), f (N, 3) [N] the force the controller read at the
    same sample, J = ``jacobian(q)`` (3, n) the contact frame's translational Jacobian at the logged q.
    Relative error ||tau + J^T f|| / ||J^T f|| over the run (Frobenius) and per sample (samples whose
    |J^T f| is at least a tenth of its largest); ``within_tolerance`` (``tolerance``, default 5 %)."""
    rows = min(len(tau_published), len(q), len(force_world))
    expected = np.array([-jacobian(q[k]).T @ force_world[k] for k in range(rows)])
    residual = np.asarray(tau_published[:rows], dtype=float) - expected
    size = np.linalg.norm(expected, axis=1)
    strong = size >= 0.1 * np.max(size) if rows and np.max(size) > 0 else np.zeros(rows, bool)
    overall = float(np.linalg.norm(residual) / np.linalg.norm(expected)) if np.linalg.norm(expected) > 0 else None
    per_sample = float(np.max(np.linalg.norm(residual[strong], axis=1) / size[strong])) if np.any(strong) else None
    sign_flipped = float(np.linalg.norm(tau_published[:rows] + expected) / np.linalg.norm(expected)) \
        if overall is not None else None
    return {"relative_error": overall, "max_relative_error_per_sample": per_sample, "samples": int(rows),
            "relative_error_with_drakes_sign": sign_flipped, "tolerance": tolerance,
            "within_tolerance": bool(overall is not None and per_sample is not None and overall <= tolerance
                                     and per_sample <= tolerance)}
