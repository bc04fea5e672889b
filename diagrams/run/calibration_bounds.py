"""The bounds of the calibration loop (``diagrams.run.calibration``) and the per-joint certificate.

Two sets of bounds, two roles (docs/certificate.md, "Per-joint bounds"):

* the **gains' bounds** (:class:`GainBounds`): one bound on the 2-norm of w and of delta, floored,
  measured on the PD run and the DOB runs of the calibration episode and inflated by ``dob.margin``
  until a DOB run stays inside them (the loop of ``diagrams.run.calibration``). The LMI designed for
  them gives the gains K1. Their saturation region and budget keep the gains moderate, which the arm's
  own model error needs: the lumped disturbance grows with the gains (a per-joint design for the
  Panda's calibrated per-joint bounds has 5-6x its K1 and a DOB run that saturates 90 % of the time,
  with |delta| 112 N m);
* the **certificate's bounds** (``dob.bound_form``): ``"scalar"`` -- the gains' design is the
  certificate (one 2-norm bound, as before per-joint bounds); ``"per_joint"`` -- ``dob.margin`` x
  every joint's max |w_i| and |delta_i| on the last DOB calibration run, *the run of these same
  gains*, and the certificate is the LMI of those gains over that box (:func:`certificate_of_gains`:
  ``design_dob_gains(..., K1=...)`` / ``design_dob_gains_sector(..., K1=...)``, the smallest bound the
  gains admit); the bounds are measured under the gains they certify; ``"auto"`` (default) -- of
  the two certificates of the gains (the 2-norm one and the per-joint one), the one with the smaller
  bound, both known before the certified run. If the per-joint LMI is infeasible the gains' scalar
  certificate is kept, and the calibration record says so.

Bounds given in the configuration keep the form they are written in: numbers bound the 2-norms (the
scalar certificate, no calibration); lists (one entry per joint) bound every joint, and the gains are
designed for their 2-norms.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diagrams.results.certificate import as_json
from systems.lmi import CertificateError, LmiInfeasibleError
from systems.lmi_bounds import describe, form_of

__all__ = ["GainBounds", "certificate_form", "given_bounds", "certificate_of_gains"]


def certificate_form(dob) -> str:
    """The form of the certificate's bounds: that of bounds given in the configuration (a number:
    2-norm, a list: per joint), else ``dob.bound_form``."""
    given = dob.wbar if dob.wbar is not None else dob.dbar
    return form_of(given) if given is not None else dob.bound_form


def given_bounds(dob, n: int) -> tuple:
    """``(dob.wbar, dob.dbar)`` as the designs take them: floats, or (n,) arrays (one per joint);
    ``ValueError`` naming the field for a list of another length. ``None`` stays None."""
    out = []
    for name in ("wbar", "dbar"):
        value = getattr(dob, name)
        if value is not None and np.ndim(value) == 1 and len(value) != n:
            raise ValueError(f"dob.{name}: expected a number (a bound on the 2-norm) or a list of {n} numbers (one "
                             f"bound per joint), got a list of {len(value)}")
        out.append(None if value is None else float(value) if np.ndim(value) == 0 else np.asarray(value, float))
    return tuple(out)


def _norm(bound) -> float:
    return float(np.linalg.norm(np.atleast_1d(bound)))


@dataclass
class GainBounds:
    """The bounds (2-norms, N m) the next design of the gains uses and where they came from."""

    wbar: float
    dbar: float
    ebar: float
    source: str                                   # "config" | "calibration"
    iterations: list = field(default_factory=list)
    rbar: float = 0.0                             # the reference's unmatched part (state units), a design input like ebar

    def inflate(self, dob, measured: dict, floors: bool, unmatched_input: bool = True) -> None:
        """``margin`` x the measured maxima (never below the current bounds; floors on the first);
        ``ebar`` only when the design takes it (``CalibrationTarget.unmatched_input``)."""
        wbar, dbar = dob.margin * measured["wbar_measured"], dob.margin * measured["dbar_measured"]
        if floors:
            wbar, dbar = max(wbar, dob.wbar_floor), max(dbar, dob.dbar_floor)
        self.wbar = _norm(dob.wbar) if dob.wbar is not None else max(self.wbar, wbar)
        self.dbar = _norm(dob.dbar) if dob.dbar is not None else max(self.dbar, dbar)
        if unmatched_input:
            self.ebar = max(self.ebar, dob.margin * measured["ebar_measured"])
            measured_r = dob.margin * measured.get("rbar_measured", 0.0)
            self.rbar = float(dob.rbar) if dob.rbar is not None else max(self.rbar, measured_r)

    def covers(self, measured: dict, unmatched_input: bool = True) -> bool:
        return (measured["wbar_measured"] <= self.wbar and measured["dbar_measured"] <= self.dbar
                and (not unmatched_input or (measured["ebar_measured"] <= self.ebar
                                             and (self.rbar == 0.0 or measured.get("rbar_measured", 0.0) <= self.rbar))))

    def unmatched(self) -> dict:
        """The keyword arguments of ``CalibrationTarget.design`` beyond ``ebar``: ``rbar`` when it is modelled."""
        return {"rbar": self.rbar} if self.rbar > 0.0 else {}


def certificate_of_gains(config, target, bounds: GainBounds, design):
    """The certificate of ``design``'s gains in the form of ``dob.bound_form`` (module docstring): the
    per-joint one, or ``design`` itself (the scalar form, a target without ``certify``, an infeasible
    per-joint LMI, or with ``"auto"`` a per-joint bound that is not smaller); the step is recorded in
    ``bounds.iterations`` (``per_joint_certificate``)."""
    dob = config.dob
    form = certificate_form(dob)
    if form == "scalar" or target.certify is None:
        return design
    n = target.model.Gamma.shape[1]
    if bounds.source == "config":
        wbar, dbar = given_bounds(dob, n)
        source = "dob.wbar, dob.dbar (the configuration)"
    else:
        runs = [step for step in bounds.iterations if "wbar_measured_per_joint" in step]
        if not runs:
            return design
        wbar = dob.margin * np.asarray(runs[-1]["wbar_measured_per_joint"])
        dbar = dob.margin * np.asarray(runs[-1]["dbar_measured_per_joint"])
        source = f"{runs[-1]['run']} (the same gains, from its entry sample) x dob.margin {dob.margin:g}"
    step = {"run": "per_joint_certificate", "source": source, "wbar_design": as_json(wbar),
            "dbar_design": as_json(dbar), "ebar_design": bounds.ebar, "gains_bound": float(design.bound)}
    try:
        certificate = target.certify(design, wbar, dbar, bounds.ebar, **bounds.unmatched())
    except (LmiInfeasibleError, CertificateError) as error:
        step["kept"] = f"the scalar certificate of the gains: the per-joint LMI is infeasible ({error})"
        bounds.iterations.append(step)
        return design
    step.update(bound=float(certificate.bound), bound_per_joint=certificate.bound_per_joint.tolist())
    if form == "auto" and not certificate.bound < design.bound:
        step["kept"] = (f"the scalar certificate of the gains: its bound {design.bound:.4g} rad is not larger than the "
                        f"per-joint one's {certificate.bound:.4g} (dob.bound_form 'auto')")
        bounds.iterations.append(step)
        return design
    step["kept"] = f"per-joint certificate (wbar = {describe(wbar)}, dbar = {describe(dbar)} N m)"
    bounds.iterations.append(step)
    return certificate
