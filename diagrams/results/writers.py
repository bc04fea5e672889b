"""CSV and JSON writers of run results (column layouts documented in the README)."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from diagrams.config import config_to_dict
from diagrams.results.contact_metrics import ContactResult
from diagrams.results.metrics import AXIS_NAMES, CartesianResult, FullResult


def write_table(path: str | Path, header: list[str], columns: list[np.ndarray]) -> None:
    """One CSV of column blocks (each (N,) x k) stacked side by side, 10 significant digits."""
    table = np.hstack(columns)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in table:
            writer.writerow([f"{v:.10g}" for v in row])


def write_cartesian_csv(result: CartesianResult, path: str | Path) -> None:
    """One row per sample with the columns listed in the README."""
    n_axes = result.learned.position.shape[1]
    eta_size = result.learned.gain.shape[2]
    axes = AXIS_NAMES[:n_axes]
    Ud = result.config.exosystem.Ud_matrix[0]
    header = ["t"]
    header += [f"{p}_{a}" for a in axes for p in ("Ce", "Ke")]
    header += [f"x_{a}" for a in axes] + [f"sigma_{a}" for a in axes] + [f"fe_{a}" for a in axes]
    header += [f"L{j + 1}_{a}" for a in axes for j in range(eta_size)]
    if result.lqr is not None:
        header += [f"L{j + 1}_lqr_{a}" for a in axes for j in range(eta_size)]
    header += [f"cost_to_go_{a}" for a in axes]
    columns = [result.t[:, None]]
    columns.append(np.stack([result.learned.Ce, result.learned.Ke], axis=2).reshape(len(result.t), -1))
    columns += [result.learned.position, result.sigma @ Ud, result.learned.force]
    columns.append(result.learned.gain.reshape(len(result.t), -1))
    if result.lqr is not None:
        columns.append(result.lqr.gain.reshape(len(result.t), -1))
    columns.append(result.learned.cost_to_go)
    write_table(path, header, columns)


def write_metrics(path: str | Path, config, sections: dict, extra_settings: dict | None = None) -> None:
    """metrics.json = {"config": every effective parameter (and ``extra_settings``, e.g. the mode's),
    **sections}."""
    settings = config_to_dict(config)
    learner = settings.get("learner")
    if isinstance(learner, dict) and "gamma" in learner:
        settings["gamma"] = learner["gamma"]  # the discount, also at the top level for quick reading
    settings.update(extra_settings or {})
    data = {"config": settings, **sections}
    with open(path, "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=2, default=float)


def write_joint_csv(result: FullResult, path: str | Path) -> None:
    """``t, q1.., qr1.., e1.., tau1.., Fhat1..Fhat2n, sat1..``, then ``e*_nodob``, ``e*_pd``."""
    n = result.reference.shape[1] // 2
    dob = result.loops["dob"]
    idx = range(1, n + 1)
    header = ["t"] + [f"q{j}" for j in idx] + [f"qr{j}" for j in idx] + [f"e{j}" for j in idx]
    header += [f"tau{j}" for j in idx] + [f"Fhat{j}" for j in range(1, 2 * n + 1)] + [f"sat{j}" for j in idx]
    q_r = result.reference[:, :n]
    columns = [result.cartesian.t[:, None], dob.q, q_r, dob.q - q_r, dob.torque, dob.disturbance_estimate,
               dob.saturation]
    for name, suffix in (("no_dob", "nodob"), ("pd", "pd")):
        if name in result.loops:
            header += [f"e{j}_{suffix}" for j in idx]
            columns.append(result.loops[name].q - q_r)
    write_table(path, header, columns)


def write_contact_csv(result: ContactResult, path: str | Path) -> Path:
    """``t``, then per learned axis a (``result.axis_names``: ``_x``, ``_y`` on the two-link arm,
    ``_x``, ``_y``, ``_z`` or a subset on a URDF arm): ``Ce_a, Ke_a``; ``x_a``, ``sigma_a``, ``xr_a``,
    ``fe_a``, ``fe_measured_a`` (each block over the axes); ``K1_a, K2_a, ...``; ``K1_oracle_a, ...``;
    then ``e1..en`` (one K column per entry of eta; sigma = Ud sigma; e = q - q_r of the learned loop,
    n joints). Two-link: ``t, Ce_x, Ke_x, Ce_y, Ke_y, x_x, x_y, sigma_x, sigma_y, ..., e1, e2``."""
    learned = result.loops["learned"]
    eta_size = learned.gain.shape[2]
    axes, n_joints = result.axis_names, result.n_joints
    header = ["t"] + [f"{p}_{a}" for a in axes for p in ("Ce", "Ke")]
    header += [f"{p}_{a}" for p in ("x", "sigma", "xr", "fe", "fe_measured") for a in axes]
    header += [f"K{j + 1}_{a}" for a in axes for j in range(eta_size)]
    header += [f"K{j + 1}_oracle_{a}" for a in axes for j in range(eta_size)]
    header += [f"e{j + 1}" for j in range(n_joints)]
    n = len(result.t)
    columns = [result.t[:, None], np.stack([result.Ce, result.Ke], axis=2).reshape(n, -1), learned.x,
               result.sigma @ result.config.exosystem.Ud_matrix[0], learned.xr, learned.fe, learned.fe_measured,
               learned.gain.reshape(n, -1), result.oracle_gain.reshape(n, -1),
               learned.joint.q - learned.q_reference[:, :n_joints]]
    write_table(path, header, columns)
    return Path(path)
