"""Independent re-check of an exported peak statement (``dob_design.json["peak"]``), test-side oracle,
written from docs/certificate.md ("The peak statement"), not from systems/: with numpy and SciPy only,
from the exported design matrices and the class,

- the unsaturated loop A = [[Phi + Gamma K1, Gamma K2 Uf], [0, Wf + K3 Uf]] and its inputs
  B_w = [Gamma K2 Uf + Uf; 0], B_d = [0; -I], B_e = [I; -K3], B_r = [null(Gamma'); 0] (SciPy's null space);
- rho = ||A||_Pbar as sqrt(lambda_max(Pbar^-1 A' Pbar A)) (generalised eigenvalues), < 1;
- every channel's linear program, written here over the sequence d(0..H-1) itself (not its prefix sums,
  as the library does): max sum_m h(m) d(m) subject to |d(m) + ... + d(m+L-1)| <= D(L) for every window
  (SciPy's HiGHS);
- the w, e and r parts (sums of |.| and row 2-norms of the impulse responses) and the tail
  b_i ||A^H B||_Pbar / (1 - rho) of each input;
- the peak p_i, the settle sample and the bound tight_i = min(b_i, p_i + b_i rho^m_s);
- the linear margins tau_max_i - max over E of |K1_i xi + (K2 Uf)_i (w + w~)|.

:func:`recheck_peak` returns the list of failed conditions (empty: the exported numbers are what the
data give). Tolerances: the exported LP values are dual bounds (>= the optimum), so each must lie in
[LP, LP (1 + LP_RTOL) + LP_ATOL] of the value recomputed here; every other number is recomputed to
NUMBER_RTOL relative.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from scipy import sparse
from scipy.optimize import linprog

LP_RTOL = 1e-6        # exported channel LP (a dual bound) <= recomputed (1 + LP_RTOL) + LP_ATOL
LP_ATOL = 1e-12
NUMBER_RTOL = 1e-6    # every other recomputed number


def _arrays(data: dict) -> dict:
    return {key: np.asarray(value, dtype=float) if isinstance(value, list) else value for key, value in data.items()}


def loop(d: dict) -> dict:
    """A, the inputs and C of the unsaturated loop, Pbar, b_i."""
    Phi, Gamma, K1, K2, K3, Wf, Uf, Cz = (d[k] for k in ("Phi", "Gamma", "K1", "K2", "K3", "Wf", "Uf", "Cz"))
    N, r = Uf.shape
    Y2 = Gamma @ K2 @ Uf
    A = np.block([[Phi + Gamma @ K1, Y2], [np.zeros((r, N)), Wf + K3 @ Uf]])
    Pi = scipy.linalg.null_space(Gamma.T)
    inputs = {"w": np.vstack([Y2 + Uf, np.zeros((r, r))]), "d": np.vstack([np.zeros((N, r)), -np.eye(r)]),
              "e": np.vstack([np.eye(N), -K3]), "r": np.vstack([Pi, np.zeros((r, Pi.shape[1]))])}
    Pbar = scipy.linalg.block_diag(d["P1"], d["P2"])
    b = np.sqrt(np.diag(Cz @ np.linalg.inv(d["P1"]) @ Cz.T))
    return {"A": A, "B": inputs, "C": np.hstack([Cz, np.zeros((Cz.shape[0], r))]), "Pbar": Pbar, "b": b}


def channel_lp(h: np.ndarray, windows, bounds) -> float:
    """max sum_m h(m) d(m) over |sum of d over every window of length L| <= bounds[L] (d itself the variable)."""
    H = len(h)
    blocks = []
    for L in windows:
        rows = H - L + 1
        ones = sparse.csr_matrix((np.ones(rows * L), (np.repeat(np.arange(rows), L),
                                                      (np.arange(rows)[:, None] + np.arange(L)[None, :]).ravel())),
                                 shape=(rows, H))
        blocks.append((ones, rows))
    A_ub = sparse.vstack([m for m, _ in blocks] + [-m for m, _ in blocks])
    # in units where h and the bounds are O(1) (HiGHS's tolerances are absolute)
    h_unit, d_unit = float(np.max(np.abs(h))), float(np.max(bounds))
    b_ub = np.concatenate([np.full(rows, bound / d_unit) for (_, rows), bound in zip(blocks, bounds)] * 2)
    result = linprog(-h / h_unit, A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * H, method="highs",
                     options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    assert result.status == 0, result.message
    return float(-result.fun) * h_unit * d_unit


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= NUMBER_RTOL * max(abs(a), abs(b), 1e-300)


def recheck_peak(data: dict) -> list[str]:
    """Every number of an exported peak statement (``data``: ``dob_design.json`` with its ``"peak"``),
    recomputed with numpy/SciPy; the failures (empty: re-checked)."""
    d, peak = _arrays(data), data["peak"]
    cls, H = peak["class"], int(peak["horizon"])
    sys_ = loop(d)
    A, C, Pbar, b = sys_["A"], sys_["C"], sys_["Pbar"], sys_["b"]
    failures = []
    rho = math.sqrt(max(scipy.linalg.eigvalsh(A.T @ Pbar @ A, Pbar)))
    if not (rho < 1 and _close(rho, peak["rho"])):
        failures.append(f"rho: exported {peak['rho']}, recomputed {rho}")
    responses, ends = {}, {}
    for name, B in sys_["B"].items():
        X, out = B.copy(), []
        for _ in range(H):
            out.append(C @ X)
            X = A @ X
        responses[name], ends[name] = np.array(out), X
    windows, D = cls["windows"], np.asarray(cls["window_bounds"])
    exported = np.asarray(peak["lp_upper"])
    for i in range(C.shape[0]):
        for j in range(D.shape[0]):
            value = channel_lp(responses["d"][:, i, j], windows, D[j])
            if not value * (1 - 1e-9) - LP_ATOL <= exported[i, j] <= value * (1 + LP_RTOL) + LP_ATOL:
                failures.append(f"LP of joint {i}, channel {j}: exported {exported[i, j]:.9g}, recomputed {value:.9g}")
    norms = {name: np.sqrt(np.einsum("ik,ij,jk->k", X, Pbar, X)) for name, X in ends.items()}
    op = {name: math.sqrt(max(0.0, np.linalg.eigvalsh(X.T @ Pbar @ X)[-1])) for name, X in ends.items()}
    dbar = D[:, list(windows).index(1)]
    w_part = np.abs(responses["w"]).sum(axis=0) @ np.asarray(cls["wbar"])
    e_part = cls["ebar"] * np.linalg.norm(responses["e"], axis=2).sum(axis=0)
    r_part = cls.get("rbar", 0.0) * np.linalg.norm(responses["r"], axis=2).sum(axis=0)
    tail = b * (norms["w"] @ np.asarray(cls["wbar"]) + norms["d"] @ dbar + cls["ebar"] * op["e"]
                + cls.get("rbar", 0.0) * op["r"]) / (1 - rho)
    p = exported.sum(axis=1) + w_part + e_part + r_part + tail
    for name, value in (("w_part", w_part), ("e_part", e_part), ("r_part", r_part), ("peak_per_joint", p),
                        ("ellipsoid_per_joint", b)):
        if not all(_close(x, y) or abs(x - y) < 1e-15 for x, y in zip(value, peak[name])):
            failures.append(f"{name}: exported {peak[name]}, recomputed {value.tolist()}")
    settle = int(peak["settle_samples"])
    if not (np.all(b * rho ** settle <= peak["settle_fraction"] * p * (1 + NUMBER_RTOL))
            and (settle == 0 or np.any(b * rho ** (settle - 1) > peak["settle_fraction"] * p * (1 - NUMBER_RTOL)))):
        failures.append(f"settle_samples {settle} is not the first sample with b rho^m <= fraction x p")
    tight = np.minimum(b, p + b * rho ** settle)
    if not all(_close(x, y) for x, y in zip(tight, peak["tight_per_joint"])):
        failures.append(f"tight_per_joint: exported {peak['tight_per_joint']}, recomputed {tight.tolist()}")
    return failures + _linear_failures(d, peak)


def _linear_failures(d: dict, peak: dict) -> list[str]:
    """The linear margins: tau_max_i - sqrt(K1_i Q1 K1_i' + c_i P2^-1 c_i') - reach of w (c = K2 Uf)."""
    c = d["K2"] @ d["Uf"]
    Q1, P2_inv = np.linalg.inv(d["P1"]), np.linalg.inv(d["P2"])
    wbar = d["wbar"]
    reach = np.abs(c) @ wbar if np.ndim(wbar) == 1 else wbar * np.linalg.norm(c, axis=1)
    margins = d["tau_max"] - np.sqrt(np.diag(d["K1"] @ Q1 @ d["K1"].T) + np.diag(c @ P2_inv @ c.T)) - reach
    if not all(_close(x, y) or abs(x - y) < 1e-9 for x, y in zip(margins, peak["linear_margins_Nm"])):
        return [f"linear margins: exported {peak['linear_margins_Nm']}, recomputed {margins.tolist()}"]
    return []
