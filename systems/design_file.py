"""A certified DOB design read back from its ``dob_design.json`` and re-checked before it is used.

``DobDesign.to_json_dict`` / ``SectorDesign.to_json_dict`` write every matrix and multiplier of the
certificate (docs/certificate.md). :func:`load_design` reads such a dict for the controller's nominal
model: every field present and numeric, ``Phi`` and ``Gamma`` those of the model (the design is only
certified for the model it was made on), then the whole certificate recomputed with numpy
(``DobDesign.verify`` / ``SectorDesign.verify``: every LMI's eigenvalues, the budget, the region, the
spectral radii, the bound). A design that fails any of it raises :class:`DesignFileError` naming the
field (``certificate`` for the recomputed conditions), so a real-time controller never runs gains whose
certificate does not hold.
"""
from __future__ import annotations

import math

import numpy as np

from systems.lmi_certificate import CertificateError, DobDesign
from systems.lmi_sector import SectorDesign

MODEL_RTOL = 1e-9   # Phi, Gamma of the file against the model's: the same computation, written with repr

_MATRICES = ("Phi", "Gamma", "Wf", "Uf", "K1", "K2", "K3", "V1", "V2", "P1", "P2", "Cz", "tau_max")
_NUMBERS = ("lam", "mu_w", "mu_d", "wbar", "dbar", "bound")


class DesignFileError(ValueError):
    """A design file that cannot be used; ``field`` names the offending entry."""

    def __init__(self, field: str, detail: str):
        super().__init__(f"{field}: {detail}")
        self.field, self.detail = field, detail


def _matrix(data: dict, key: str) -> np.ndarray:
    if key not in data:
        raise DesignFileError(key, "expected a matrix of numbers, got nothing (the key is missing)")
    try:
        value = np.asarray(data[key], dtype=float)
    except (TypeError, ValueError):
        raise DesignFileError(key, f"expected a matrix of numbers, got {type(data[key]).__name__}") from None
    if not np.all(np.isfinite(value)):
        raise DesignFileError(key, "expected finite numbers, got a non-finite entry")
    return value


def _number(data: dict, key: str, default: float | None = None) -> float:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise DesignFileError(key, f"expected a finite number, got {value!r}")
    return float(value)


def design_from_json_dict(data: dict) -> DobDesign | SectorDesign:
    """The design object of an exported dict (not yet checked: :func:`load_design` checks it)."""
    if not isinstance(data, dict):
        raise DesignFileError("certificate", f"expected a JSON object, got {type(data).__name__}")
    kind = data.get("certificate")
    if kind not in ("vertex", "sector"):
        raise DesignFileError("certificate", f"expected 'vertex' or 'sector' (a certified design), got {kind!r}")
    m = {key: _matrix(data, key) for key in _MATRICES}
    x = {key: _number(data, key) for key in _NUMBERS}
    common = dict(K1=m["K1"], K2=m["K2"], K3=m["K3"], V1=m["V1"], V2=m["V2"], Wf=m["Wf"], Uf=m["Uf"], Phi=m["Phi"],
                  Gamma=m["Gamma"], P1=m["P1"], P2=m["P2"], tau_max=m["tau_max"], Cz=m["Cz"], **x,
                  solver=str(data.get("solver", "")), solve_time_s=_number(data, "solve_time_s", 0.0),
                  n_solves=int(_number(data, "n_solves", 0)))
    try:
        Q1 = np.linalg.inv(m["P1"])
    except np.linalg.LinAlgError:
        raise DesignFileError("P1", "expected an invertible matrix") from None
    if kind == "sector":
        return SectorDesign(Q1=Q1, G=_matrix(data, "G"), Ssec=np.diag(_matrix(data, "Ssec")), **common)
    return DobDesign(Q1=Q1, ebar=_number(data, "ebar", 0.0), mu_e=_number(data, "mu_e", 0.0),
                     k3_mode=str(data.get("k3_mode", "pole")), **common)


def load_design(data: dict, Phi: np.ndarray, Gamma: np.ndarray) -> DobDesign | SectorDesign:
    """The design of ``data`` for the nominal model (``Phi`` (2n, 2n), ``Gamma`` (2n, n)), its
    certificate re-checked with numpy (module docstring); :class:`DesignFileError` otherwise."""
    design = design_from_json_dict(data)
    for key, expected in (("Phi", Phi), ("Gamma", Gamma)):
        got = np.asarray(getattr(design, key))
        expected = np.asarray(expected, dtype=float)
        if got.shape != expected.shape:
            raise DesignFileError(key, f"expected the controller's model of shape {expected.shape}, got shape "
                                       f"{got.shape} (a design for another arm)")
        error = float(np.max(np.abs(got - expected))) / max(float(np.max(np.abs(expected))), 1e-300)
        if error > MODEL_RTOL:
            raise DesignFileError(key, f"expected the controller's nominal model (T, arm), got one that differs by "
                                       f"{error:.2e} relative (a design for another model)")
    try:
        design.verify()
    except CertificateError as error:
        raise DesignFileError("certificate", f"the re-check with numpy failed: {error}") from None
    except (ValueError, np.linalg.LinAlgError) as error:
        raise DesignFileError("certificate", f"the matrices do not fit together: {error}") from None
    return design
