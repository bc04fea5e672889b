#!/usr/bin/env python
"""Solve the corrected DOB LMI (docs/theory.md §7) and show the paper's Theorem 5.1 failing (E7).

    python scripts/solve_lmi.py [--tau-max 5] [--wbar 1.0] [--dbar 0.58] [--joint-k3] [--json out.json]

Prints, for the default arm (nominal ZOH model at q(0), project disturbance model) and for the
``paper`` preset (the paper's Phi_hat = 0.1 I4, Gamma_hat = [I2; I2] with the project's disturbance
model, because the paper's Wf is unstable): the gains, the guaranteed bound, the numpy
certificate check, solve time; then the outcome of Theorem 5.1 as printed on the paper's data and
the numbers of errata E6, E8, E9, E10.
"""
from __future__ import annotations

import json
import sys

import numpy as np

from diagrams import cli

from systems.arm import ArmParameters
from systems.linalg import spectral_radius
from systems.lmi import default_disturbance_model, design_dob_gains, saturation_vertices, theorem_5_1
from systems.nominal_model import nominal_model_from_arm, paper_preset


def fmt(matrix) -> str:
    return np.array2string(np.asarray(matrix), precision=4, suppress_small=True, max_line_width=120)


def show_design(title: str, design) -> None:
    cert = design.certificate
    print(f"\n=== {title} ===")
    print(f"lam = {design.lam:.4f}, mu_w = {design.mu_w:.4g}, mu_d = {design.mu_d:.4g}, "
          f"wbar = {design.wbar:g}, dbar = {design.dbar:g}, tau_max = {design.tau_max}")
    print(f"guaranteed bound |Cz xi_e| <= {design.bound:.6g} (sqrt(gamma_z)); "
          f"{design.n_solves} solves with {design.solver} in {design.solve_time_s:.2f} s (K3 mode: {design.k3_mode})")
    print("K1 =\n" + fmt(design.K1))
    print("V1 =\n" + fmt(design.V1))
    print("K2 =\n" + fmt(design.K2))
    print("K3 =\n" + fmt(design.K3))
    print("P1 =\n" + fmt(design.P1))
    print("P2 =\n" + fmt(design.P2))
    print("certificate (numpy): " + cert.summary())
    print("  vertex LMI min eigenvalues: " + ", ".join(f"{v:.3e}" for v in cert.vertex_lmi_min_eigenvalues))
    print("  vertex spectral radii:      " + ", ".join(f"{v:.4f}" for v in cert.vertex_spectral_radii))


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--tau-max", type=cli.positive_float, default=5.0, help="per-joint torque limit [N m] (default 5)")
    parser.add_argument("--wbar", type=cli.positive_float, default=1.0, help="bound on |w| [N m] (default 1.0)")
    parser.add_argument("--dbar", type=cli.nonnegative_float, default=0.58, help="bound on the exosystem mismatch [N m] (default 0.58)")
    parser.add_argument("--T", type=cli.positive_float, default=0.01, help="sample period [s]")
    parser.add_argument("--joint-k3", action="store_true", help="design K3 with the LMI instead of pole placement")
    parser.add_argument("--solver", default="clarabel", choices=("clarabel", "csdp", "scs"))
    parser.add_argument("--json", default=None, help="write both designs (to_json_dict) to this file")
    args = parser.parse_args(argv)
    if args.json:
        cli.output_file(args.json, "--json")
    K3_mode = "joint" if args.joint_k3 else None

    arm = nominal_model_from_arm(ArmParameters(), args.T)
    Wf, Uf, K2, V2, _ = default_disturbance_model(arm.Gamma)
    arm_design = design_dob_gains(arm.Phi, arm.Gamma, Wf, Uf, K2, V2, args.tau_max, args.wbar, args.dbar,
                                  solver=args.solver, K3=K3_mode)
    print(f"nominal model: {arm.name}\nPhi_hat =\n{fmt(arm.Phi)}\nGamma_hat =\n{fmt(arm.Gamma)}")
    show_design("default arm (Uf = Gamma_hat, Wf = I, K2 = V2 = -pinv(Gamma_hat))", arm_design)

    preset = paper_preset()
    Wf_p, Uf_p, K2_p, V2_p, _ = default_disturbance_model(preset.Gamma)
    paper_design = design_dob_gains(preset.Phi, preset.Gamma, Wf_p, Uf_p, K2_p, V2_p, args.tau_max, args.wbar,
                                    args.dbar, solver=args.solver, K3=K3_mode)
    show_design("paper preset Phi_hat = 0.1 I4, Gamma_hat = [I2; I2] (project disturbance model)", paper_design)

    print("\n=== Theorem 5.1 as printed (eq. 68, S4 < 0) ===")
    for label, data in (
        ("paper data (Wf, Uf = I4, K2, V2 as printed)", (preset.Phi, preset.Gamma, preset.Wf, preset.Uf, preset.K2, preset.V2)),
        ("arm model, project disturbance model", (arm.Phi, arm.Gamma, Wf, Uf, K2, V2)),
    ):
        result = theorem_5_1(*data, solver=args.solver)
        print(f"{label}: feasible = {result.feasible}, solver status {result.solution_result} "
              f"({result.solve_time_s:.2f} s); {result.explanation}")

    print("\n=== errata ===")
    print(f"E6: saturation vertices for n = 2, 3: {len(saturation_vertices(2))}, {len(saturation_vertices(3))} (2^n, not 2n)")
    print(f"E8: rho(Wf_paper) = {spectral_radius(preset.Wf):.3f} > 1 (the exosystem diverges)")
    print(f"E9: rho(Phi_hat + Gamma_hat K1_paper) = "
          f"{spectral_radius(preset.Phi + preset.Gamma @ preset.K1):.2f} (paper model), "
          f"{spectral_radius(arm.Phi + arm.Gamma @ preset.K1):.3f} on the arm ZOH; "
          f"rho(Wf + K3 Uf)_paper = {spectral_radius(preset.Wf + preset.K3 @ preset.Uf):.3f}")
    print(f"E10: |Phi_paper - Phi_zoh|_F = {np.linalg.norm(preset.Phi - arm.Phi):.3f}, "
          f"|Gamma_paper - Gamma_zoh|_F = {np.linalg.norm(preset.Gamma - arm.Gamma):.3f}; "
          f"eig(Phi_zoh) = {np.round(np.linalg.eigvals(arm.Phi).real, 6)}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"arm": arm_design.to_json_dict(), "paper": paper_design.to_json_dict()}, handle, indent=1)
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
