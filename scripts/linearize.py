#!/usr/bin/env python
"""Linearise the arm and the closed joint-space loop (plant + DOB, learned impedance frozen).

    python scripts/linearize.py --out out/

Writes, in ``--out``:

- ``linearization.json``: the final operating point; per operating point (q(0), final) the plant's
  Drake linearisation vs the closed-form 2-link one (nominal and true arm); per closed-loop case the
  eigenvalues ``[real, imag]``, the spectral radius, the max |eigenvalue difference| against the
  LMI design's unsaturated vertex closed loop (optimal matching), the max error of central finite
  differences of ``EvalUniquePeriodicDiscreteUpdate`` against Drake's ``Linearize`` and of the
  analytic closed-loop prediction; the eigenvalue shifts under gravity and model error.
- ``eigenvalues.png``: unit circle and the eigenvalues of each case, one panel per operating point.

Cases (see ``diagrams/analysis/linearization.py`` for the derivation): ``lmi_vertex`` (As of the design at
that point), ``drake_coinciding_horizontal`` (true = nominal, no in-plane gravity: must equal As),
``drake_coinciding_gravity`` (true = nominal, in-plane gravity: the sampled gravity compensation
leaves a small shift), ``drake_model_error`` (the scenario's true arm, link 2 +20 %),
``drake_model_error_deployed_at_final`` (the design of q(0), as the scenario runs it, at the final
point), ``held_outputs_model_error_at_q0`` (DobController's held outputs on a sampled plant: a
one-sample delay; finite differences of the plain-Python block vs Linearize of its twin).

Each printed case ends with its verdict: ``stable`` (rho < 1), or ``UNSTABLE`` with why. Only
``held_outputs_model_error_at_q0`` is expected to be unstable (rho about 1.34): it is not the loop
that runs (see :data:`EXPECTED_UNSTABLE`); any other unstable case is a real failure.
"""
from __future__ import annotations

import argparse
import sys

from diagrams import cli
from diagrams.analysis.linearization import analyze, plot_eigenvalues, write_report


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out", help="output directory (default: out/)")
    cli.add_scenario_options(parser, ())
    parser.add_argument("--wbar", type=cli.positive_float, default=None,
                        help="design bound on |w| [N m] (default: config dob.wbar, else diagrams.analysis.linearization.ANALYSIS_WBAR = 1.0)")
    parser.add_argument("--dbar", type=cli.nonnegative_float, default=None,
                        help="design bound on |delta| [N m] (default: config dob.dbar, else diagrams.analysis.linearization.ANALYSIS_DBAR = 0.58)")
    return parser.parse_args(argv)


# Cases whose spectral radius is expected to exceed 1, and why (docs/linearization.md, last row).
EXPECTED_UNSTABLE = {
    "held_outputs_model_error_at_q0": "expected: not the deployed loop; a discrete plant updated at the same instants "
                                      "as the controller's held torque applies tau(k) one sample late, and that delay "
                                      "destabilises the loop (the simulated plant is continuous: no such delay)",
}


def verdict(name: str, rho: float) -> str:
    """What a case's spectral radius ``rho`` means: stable, expected unstable (and why), or a failure."""
    if rho < 1.0:
        return "stable"
    if name in EXPECTED_UNSTABLE:
        return f"UNSTABLE, {EXPECTED_UNSTABLE[name]}"
    return "UNSTABLE, NOT EXPECTED: every other case is a deployed or design loop and must have rho < 1"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    config = cli.scenario_from_args(args, ())
    out = cli.make_output_directory(args.out)
    report = analyze(config, wbar=args.wbar, dbar=args.dbar)
    write_report(report, out / "linearization.json")
    plot_eigenvalues(report, out / "eigenvalues.png")
    cases = report["cases"]
    print(f"final operating point q = {report['final_operating_point']['q_final_rad']} rad")
    for name, case in cases.items():
        extra = ""
        if "max_eig_difference_vs_lmi_vertex" in case:
            extra += f"  max|eig - As| {case['max_eig_difference_vs_lmi_vertex']:.3e}"
        if "finite_difference_max_error" in case:
            extra += f"  FD err {case['finite_difference_max_error']:.2e}"
        print(f"{name:42s} rho {case['spectral_radius']:.6f}{extra}  {verdict(name, case['spectral_radius'])}")
    print(f"wrote {out / 'linearization.json'} and {out / 'eigenvalues.png'} ({report['wall_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
