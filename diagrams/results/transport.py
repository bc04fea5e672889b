"""What a run over LCM adds to its report: the station's log (``station.csv``) and the transport's
numbers (``metrics.json["transport"]``, computed by ``diagrams.run.lockstep.transport_metrics``)."""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class StationLog:
    """Per station tick (rows k): ``t`` [s], ``q`` (N, n) [rad], ``v``, ``tau_received`` (N, n) [N m]
    (the latest command at kT, before the command of sample k arrives: the one that acted on
    [(k-1)T, kT)), ``command_age_s`` (N,) (kT - its stamp; nan before the first), ``used`` (N,) 0/1."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau_received: np.ndarray
    command_age_s: np.ndarray
    used: np.ndarray


def write_station_csv(log: StationLog, path) -> Path:
    """``station.csv``: t, q1..qn, tau_commanded1..n (as received), command_age_s."""
    n = log.q.shape[1]
    path = Path(path)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t"] + [f"q{i + 1}" for i in range(n)] + [f"tau_commanded{i + 1}" for i in range(n)]
                        + ["command_age_s"])
        for k in range(len(log.t)):
            writer.writerow([f"{log.t[k]:.6f}"] + [f"{v:.10g}" for v in log.q[k]]
                            + [f"{v:.10g}" for v in log.tau_received[k]] + [f"{log.command_age_s[k]:.6g}"])
    return path
