"""The analysis behind ``scripts/linearize.py``: the final operating point, every case of the
plant and the closed loop at q(0) and there (:func:`analyze`), its JSON report and the eigenvalue
figure (the derivation: ``diagrams/analysis/linearization.py``; the cases: docs/linearization.md)."""
from __future__ import annotations

import json
import time

import numpy as np

from diagrams.analysis.arm_linearization import nominal_gravity_gradient, plant_linearization
from diagrams.analysis.closed_loop import (build_closed_loop, linearize_closed_loop, match_eigenvalues,
                                           predicted_closed_loop, vertex_closed_loop)
from diagrams.analysis.guarded_linearize import finite_difference_jacobian
from diagrams.config import ScenarioConfig
from diagrams.wiring.full import design_controller
from systems.arm import inverse_kinematics_2link
from systems.environment import discrete_matrices
from systems.nominal_model import nominal_model_from_arm
from systems.qlearning import augmented_system, augmented_weights, discounted_lqr_gain


def final_operating_point(config, k: int | None = None) -> tuple[np.ndarray, dict]:
    """q at the learned set point (``diagrams/analysis/linearization.py``, last paragraph): IK(p_rest +
    x*), x* the LQR-impedance steady state at the environment parameters of sample ``k`` (default:
    the last sample of the scenario)."""
    k = config.n_steps if k is None else int(k)
    n_axes = config.exosystem.n_axes
    Ce, Ke = config.environment.profile()(k, n_axes)
    Wd, Ud = config.exosystem.Wd_matrix, config.exosystem.Ud_matrix
    Sbar, Rbar = augmented_weights(config.learner.S, config.learner.R, Ud)
    sigma = np.array(config.exosystem.sigma0, dtype=float)
    x_star = np.zeros(n_axes)
    for axis in range(n_axes):
        Ae, Be = discrete_matrices(Ce[axis], Ke[axis], config.T)
        A, B = augmented_system(Ae, Be, Wd)
        L, _ = discounted_lqr_gain(A, B, Sbar, Rbar, config.learner.gamma)
        L = np.asarray(L, dtype=float).reshape(-1)
        if not np.allclose(Wd, np.eye(Wd.shape[0])):
            raise ValueError("final_operating_point needs a constant set point (Wd = I)")
        # x = Ae x - Be (L_x x + L_s sigma)  =>  x* = -Be L_s sigma / (1 - Ae + Be L_x)
        x_star[axis] = float(-Be * (L[1:] @ sigma[axis]) / (1.0 - Ae + Be * L[0]))
    p_rest = np.asarray(config.p_rest, dtype=float)
    target = p_rest + x_star
    nominal = config.nominal_arm
    q0 = np.asarray(nominal.q0, dtype=float)
    q = inverse_kinematics_2link(target, nominal.lengths, elbow_sign=float(np.sign(q0[1]) or 1.0), q1_near=q0[0])
    info = {"k": k, "x_star_m": x_star.tolist(), "x_star_over_sigma": (x_star / sigma[:, 0]).tolist(),
            "target_m": target.tolist(), "q_final_rad": np.asarray(q).tolist()}
    return np.asarray(q, dtype=float), info


# ----------------------------------------------------------------------------------------------
# the analysis behind scripts/linearize.py
# ----------------------------------------------------------------------------------------------
def _eig_record(eigs, reference=None) -> dict:
    eigs = np.asarray(eigs, dtype=complex)
    order = np.lexsort((eigs.imag, -np.abs(eigs)))
    eigs = eigs[order]
    record = {"eigenvalues": [[float(e.real), float(e.imag)] for e in eigs],
              "spectral_radius": float(np.max(np.abs(eigs)))}
    if reference is not None:
        record["max_eig_difference_vs_lmi_vertex"] = match_eigenvalues(eigs, reference)[0]
    return record


def _closed_loop_case(model, design, plant_params, q_op, reference_eigs, fd_step=1e-6) -> tuple[dict, np.ndarray]:
    loop = build_closed_loop(model, design, plant_params, q_op, "template", feedthrough=True)
    A = linearize_closed_loop(loop)
    A_fd = finite_difference_jacobian(loop.diagram, loop.context, fd_step)
    gradient = nominal_gravity_gradient(model, q_op)
    A_pred = predicted_closed_loop(loop.Ad, loop.Bd, gradient, model, design)
    record = _eig_record(np.linalg.eigvals(A), reference_eigs)
    record.update({
        "finite_difference_max_error": float(np.max(np.abs(A - A_fd))),
        "analytic_prediction_max_error": float(np.max(np.abs(A - A_pred))),
        "linear_region": loop.linear_region,
        "feedback_at_equilibrium_Nm": loop.feedback_op.tolist(),
        "observer_equilibrium_b": loop.b_op.tolist(),
        "equilibrium_torque_Nm": loop.u0.tolist(),
    })
    return record, A


# Bounds [N m] of the linear analysis when neither the caller nor config.dob gives them: a
# configuration choice, not a measurement (the analysis needs a certified K1, not the scenario's
# calibrated one, which takes a full simulation; scripts/linearize.py --wbar/--dbar override it).
ANALYSIS_WBAR, ANALYSIS_DBAR = 1.0, 0.58


def analyze(config=None, wbar: float | None = None, dbar: float | None = None) -> dict:
    """Every case of the issue; returns the JSON-ready report (see scripts/linearize.py).

    ``wbar``/``dbar`` default to ``config.dob`` when given there, else :data:`ANALYSIS_WBAR` /
    :data:`ANALYSIS_DBAR` (the scenario's calibration run is a full simulation; the linear analysis
    only needs a certified K1).
    """
    start = time.perf_counter()
    config = ScenarioConfig() if config is None else config
    if wbar is None:
        wbar = config.dob.wbar if config.dob.wbar is not None else ANALYSIS_WBAR
    if dbar is None:
        dbar = config.dob.dbar if config.dob.dbar is not None else ANALYSIS_DBAR
    nominal, true_arm = config.nominal_arm, config.arm
    q0 = np.asarray(nominal.q0, dtype=float)
    q_final, final_info = final_operating_point(config)
    points = {"q0": q0, "final": q_final}
    report: dict = {"T": config.T, "wbar": wbar, "dbar": dbar, "final_operating_point": final_info,
                    "plant": {}, "cases": {}}
    # (a) the plant's linearisation (checked against the closed form in tests/test_linearization.py)
    for point, q in points.items():
        for label, params in (("nominal", nominal), ("true", true_arm)):
            linear, u0 = plant_linearization(params, q)
            n = params.n_joints
            report["plant"][f"{label}_at_{point}"] = {
                "q_rad": q.tolist(), "u0_Nm": u0.tolist(),
                "gravity_stiffness_eigenvalues": np.linalg.eigvals(-np.asarray(linear.A())[n:, :n]).real.tolist(),
            }
    # (b) closed loops; the controller designed at each point ("coinciding" cases) ...
    designs = {}
    for point, q in points.items():
        model = nominal_model_from_arm(nominal, config.T, q)
        design = design_controller(config, model, wbar, dbar)
        designs[point] = (model, design)
        As = vertex_closed_loop(design)
        lmi_eigs = np.linalg.eigvals(As)
        report["cases"][f"lmi_vertex_at_{point}"] = _eig_record(lmi_eigs) | {"design_point": point,
                                                                             "lam": design.lam,
                                                                             "bound_rad": design.bound}
        # horizontal twin of the nominal arm: same (Phi, Gamma) (gravity is removed from them anyway),
        # G_hat = G = 0 in the plane, so the loop must reproduce As exactly
        model_h = nominal_model_from_arm(nominal.horizontal(), config.T, q)
        if np.max(np.abs(model_h.Phi - model.Phi)) > 1e-12 or np.max(np.abs(model_h.Gamma - model.Gamma)) > 1e-12:
            raise AssertionError("the horizontal nominal model must have the same Phi, Gamma")  # pragma: no cover
        cases = (("coinciding_horizontal", model_h, nominal.horizontal()), ("coinciding_gravity", model, nominal),
                 ("model_error", model, true_arm))
        for label, case_model, params in cases:
            record, _ = _closed_loop_case(case_model, design, params, q, lmi_eigs)
            report["cases"][f"drake_{label}_at_{point}"] = record | {"design_point": point, "plant": label}
    # ... and the deployed controller (designed at q0, as in the scenario) at the final point
    model0, design0 = designs["q0"]
    lmi0 = np.linalg.eigvals(vertex_closed_loop(design0))
    record, _ = _closed_loop_case(model0, design0, true_arm, q_final, lmi0)
    report["cases"]["drake_model_error_deployed_at_final"] = record | {"design_point": "q0", "plant": "model_error"}
    # plain-Python DobController (held outputs, one-sample delay): finite differences vs the twin
    held_py = build_closed_loop(model0, design0, true_arm, q0, "python", feedthrough=False)
    held_t = build_closed_loop(model0, design0, true_arm, q0, "template", feedthrough=False)
    A_held = linearize_closed_loop(held_t)
    A_fd = finite_difference_jacobian(held_py.diagram, held_py.context)
    report["cases"]["held_outputs_model_error_at_q0"] = _eig_record(np.linalg.eigvals(A_held), None) | {
        "note": "DobController with held outputs on a plant sampled at the same instants (one-sample delay); "
                "Linearize of the twin vs finite differences of the plain-Python DobController",
        "finite_difference_max_error": float(np.max(np.abs(A_held - A_fd))),
        "state_size": int(A_held.shape[0]),
    }
    # shifts under model error
    shifts = {}
    for point in points:
        base = np.array([complex(*e) for e in report["cases"][f"drake_coinciding_horizontal_at_{point}"]["eigenvalues"]])
        for label in ("coinciding_gravity", "model_error"):
            other = np.array([complex(*e) for e in report["cases"][f"drake_{label}_at_{point}"]["eigenvalues"]])
            shifts[f"{label}_at_{point}"] = match_eigenvalues(base, other)[0]
    report["eigenvalue_shift_vs_coinciding"] = shifts
    report["wall_s"] = time.perf_counter() - start
    return report


def write_report(report: dict, path) -> None:
    with open(path, "w", encoding="utf-8") as handle:
        json.dump(report, handle, indent=2, default=float)


PLOT_CASES = (
    ("lmi_vertex", "LMI vertex D = I", "o", 90),
    ("drake_coinciding_horizontal", "Drake, coinciding (horizontal)", "x", 60),
    ("drake_coinciding_gravity", "Drake, coinciding (in-plane gravity)", "+", 80),
    ("drake_model_error", "Drake, model error (+20 % link 2)", "^", 40),
)


def plot_eigenvalues(report: dict, path) -> None:
    """Unit circle and the eigenvalues of each case, one panel per operating point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    theta = np.linspace(0, 2 * np.pi, 400)
    for ax, point in zip(axes, ("q0", "final")):
        ax.plot(np.cos(theta), np.sin(theta), "k-", lw=0.8, label="unit circle")
        for key, label, marker, size in PLOT_CASES:
            case = report["cases"].get(f"{key}_at_{point}")
            if case is None:
                continue
            eigs = np.array(case["eigenvalues"])
            ax.scatter(eigs[:, 0], eigs[:, 1], marker=marker, s=size, label=f"{label} (rho {case['spectral_radius']:.4f})",
                       facecolors="none" if marker == "o" else None, edgecolors="C0" if marker == "o" else None)
        deployed = report["cases"].get(f"drake_model_error_deployed_at_{point}")
        if deployed is not None:
            eigs = np.array(deployed["eigenvalues"])
            ax.scatter(eigs[:, 0], eigs[:, 1], marker="s", s=30, facecolors="none", edgecolors="C3",
                       label=f"Drake, deployed q0 design (rho {deployed['spectral_radius']:.4f})")
        ax.set_aspect("equal")
        ax.set_xlim(-1.1, 1.1)
        ax.set_ylim(-1.1, 1.1)
        ax.axhline(0, color="0.8", lw=0.5)
        ax.axvline(0, color="0.8", lw=0.5)
        ax.set_title(f"closed-loop eigenvalues at {'q(0)' if point == 'q0' else 'the final operating point'}")
        ax.set_xlabel("Re")
        ax.set_ylabel("Im")
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
