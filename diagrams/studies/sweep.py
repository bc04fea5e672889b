"""Parameter sweeps: N seeded scenarios from a grid or random spec, run in parallel.

A sweep is a list of *runs*; each run is a plain, picklable dict (its index, the sweep parameters
and the exploration seed). A worker turns it into a :class:`~diagrams.config.ScenarioConfig`,
builds its own diagram and returns one row of metrics (:func:`run_one`), so a run's row depends
only on its dict: the local process pool and a Dask cluster give identical rows
(``tests/test_sweep.py``).

Parameters (``SweepSpec``; each a tuple of values, the grid is their product, the random spec
draws from ``[min, max]`` of each tuple / one of the listed choices):

- ``mass_error``: relative error of link 2's mass and inertia of the *true* arm (0.2 = default);
- ``disturbance_scale``: factor on the external joint torque d(t) (offset and amplitude);
- ``profile``: environment profile ``"sinusoid"`` (eq. 69), ``"constant"``, ``"step"``;
- ``alpha``, ``soft_update``: learner forgetting factor and policy low-pass;
- ``seeds``: exploration seeds (each combination is run once per seed).

``mode="full"``: learned loop + LQR twin + DOB and no-DOB plants with a fixed DOB design
(``wbar``, ``dbar``, the same for every run: the design is computed once per worker and
memoised); ``mode="cartesian"``: learned loop + LQR twin only.
"""
from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diagrams.wiring.full import design_controller, nominal_model
from diagrams.config import DisturbanceConfig, EnvironmentConfig, ScenarioConfig
from diagrams.run.replay import run_full_once
from diagrams.run.simulate import run_cartesian
from systems.arm import ArmParameters
from systems.qlearning import ExplorationConfig, LearnerConfig

PROFILES = ("sinusoid", "constant", "step")
MODES = ("full", "cartesian")


@dataclass(frozen=True)
class SweepSpec:
    """What to sweep (see the module doc). ``kind``: ``"grid"`` (product of the tuples) or
    ``"random"`` (``n_random`` draws from a generator seeded with ``random_seed``)."""

    mass_error: tuple = (0.2,)
    disturbance_scale: tuple = (1.0,)
    profile: tuple = ("sinusoid",)
    alpha: tuple = (0.88,)
    soft_update: tuple = (0.95,)
    seeds: tuple = (0,)
    kind: str = "grid"
    n_random: int = 4
    random_seed: int = 0
    duration: float = 20.0
    mode: str = "full"
    wbar: float = 1.0
    dbar: float = 0.58

    def __post_init__(self) -> None:
        if self.kind not in ("grid", "random"):
            raise ValueError(f"sweep kind must be 'grid' or 'random', got {self.kind!r}")
        if self.mode not in MODES:
            raise ValueError(f"sweep mode must be one of {MODES}, got {self.mode!r}")
        for value in self.profile:
            if value not in PROFILES:
                raise ValueError(f"profile must be one of {PROFILES}, got {value!r}")
        for name in ("mass_error", "disturbance_scale", "profile", "alpha", "soft_update", "seeds"):
            if len(getattr(self, name)) == 0:
                raise ValueError(f"sweep {name} must list at least one value")
        if not self.duration > 0:
            raise ValueError(f"sweep duration must be > 0, got {self.duration}")


def expand(spec: SweepSpec) -> list[dict]:
    """The runs of a spec as picklable dicts (index, parameters, seed)."""
    runs = []
    if spec.kind == "grid":
        for values in itertools.product(spec.mass_error, spec.disturbance_scale, spec.profile, spec.alpha,
                                        spec.soft_update, spec.seeds):
            runs.append(dict(zip(("mass_error", "disturbance_scale", "profile", "alpha", "soft_update", "seed"),
                                 values)))
    else:
        rng = np.random.default_rng(spec.random_seed)

        def uniform(values):
            low, high = float(min(values)), float(max(values))
            return float(rng.uniform(low, high)) if high > low else low

        for _ in range(spec.n_random):
            runs.append({"mass_error": uniform(spec.mass_error), "disturbance_scale": uniform(spec.disturbance_scale),
                         "profile": str(spec.profile[int(rng.integers(len(spec.profile)))]),
                         "alpha": uniform(spec.alpha), "soft_update": uniform(spec.soft_update),
                         "seed": int(spec.seeds[int(rng.integers(len(spec.seeds)))])})
    for index, run in enumerate(runs):
        run.update({"index": index, "duration": float(spec.duration), "mode": spec.mode,
                    "wbar": float(spec.wbar), "dbar": float(spec.dbar)})
        run["seed"] = int(run["seed"])
    return runs


def scenario(run: dict):
    """The ScenarioConfig of one run (every field not swept is the default)."""
    base = ScenarioConfig()
    scale = 1.0 + float(run["mass_error"])
    d = base.disturbance
    k = float(run["disturbance_scale"])
    return dataclasses.replace(
        base, duration=float(run["duration"]),
        environment=EnvironmentConfig(kind=run["profile"]),
        learner=dataclasses.replace(LearnerConfig(), memory="fixed", alpha=float(run["alpha"]),
                                    soft_update=float(run["soft_update"])),
        exploration=dataclasses.replace(ExplorationConfig(), seed=int(run["seed"])),
        arm=ArmParameters().scaled(1, mass_scale=scale, inertia_scale=scale),
        disturbance=DisturbanceConfig(offset=tuple(k * v for v in d.offset),
                                      amplitude=tuple(k * v for v in d.amplitude), frequency_hz=d.frequency_hz))


_DESIGNS: dict = {}


def _design(config, wbar: float, dbar: float):
    """DOB design for fixed bounds, memoised per worker process (the nominal model is not swept)."""
    key = (wbar, dbar, config.T, config.dob)
    if key not in _DESIGNS:
        model = nominal_model(config)
        _DESIGNS[key] = (model, design_controller(config, model, wbar, dbar))
    return _DESIGNS[key]


def run_one(run: dict) -> dict:
    """Build and simulate one run in this process; return its row (parameters + metrics + status)."""
    row = {key: run[key] for key in ("index", "mass_error", "disturbance_scale", "profile", "alpha",
                                     "soft_update", "seed", "duration", "mode")}
    start = time.perf_counter()
    try:
        config = scenario(run)
        if run["mode"] == "cartesian":
            cartesian = run_cartesian(config)
            joint = {}
        else:
            model, design = _design(config, run["wbar"], run["dbar"])
            result = run_full_once(config, design, model, ("dob", "no_dob"))
            cartesian, joint = result.cartesian, result.metrics
        for axis, entry in cartesian.metrics.items():
            for key in ("gain_rel_error_median", "gain_rel_error_final", "cost_ratio_vs_lqr", "force_rms_N",
                        "max_reference_step_m"):
                row[f"{key}_{axis}"] = entry.get(key)
        for name in ("dob", "no_dob"):
            if joint:
                row[f"rms_error_{name}_rad"] = joint["rms_error_after_5s"].get(name)
                row[f"max_error_{name}_rad"] = joint["max_error_after_5s"].get(name)
        if joint:
            row["rms_ratio_no_dob_over_dob"] = joint.get("rms_ratio_no_dob_over_dob")
            n = result.reference.shape[1] // 2
            for name in ("dob", "no_dob"):
                error = result.loops[name].q - result.reference[:, :n]
                row[f"final_error_{name}_rad"] = float(np.linalg.norm(error[-1]))
        row["status"] = "ok"
        row["error"] = ""
    except Exception as error:           # a failed run is a row too (the sweep goes on)
        row["status"] = "failed"
        row["error"] = f"{type(error).__name__}: {error}"[:300]
    row["wall_s"] = time.perf_counter() - start
    return row


def run_sweep(runs: list[dict], workers: int | None = None, dask_address=None) -> tuple[list[dict], float]:
    """Run every run; returns (rows sorted by index, wall seconds).

    ``workers`` = 1: in this process; otherwise a local ``ProcessPoolExecutor`` (spawned workers,
    default ``os.cpu_count()``). ``dask_address``: a ``dask.distributed`` scheduler address (or a
    ``Client`` / ``LocalCluster``) instead of the local pool (``pip install .[dask]``).
    """
    start = time.perf_counter()
    if dask_address is not None:
        rows = _run_dask(runs, dask_address)
    elif workers == 1:
        rows = [run_one(run) for run in runs]
    else:
        import multiprocessing

        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            rows = list(pool.map(run_one, runs))
    return sorted(rows, key=lambda row: row["index"]), time.perf_counter() - start


def _run_dask(runs: list[dict], address) -> list[dict]:
    try:
        from dask.distributed import Client
    except ImportError as error:     # pragma: no cover - depends on the optional extra
        raise ImportError("--dask needs dask.distributed: pip install '.[dask]'") from error
    if isinstance(address, Client):
        client, own = address, False
    else:
        client, own = Client(address), True
    try:
        futures = client.map(run_one, runs, pure=False)
        return client.gather(futures)
    finally:
        if own:
            client.close()


def identity_columns(row: dict) -> dict:
    """A row without its wall time (what two executions of the same run must agree on)."""
    return {key: value for key, value in row.items() if key != "wall_s"}


def write_csv(rows: list[dict], path: str | Path) -> None:
    columns: list[str] = []
    for row in rows:
        for key in row:
            if key not in columns:
                columns.append(key)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: _format(row.get(key)) for key in columns})


def _format(value):
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return "" if value is None else value


def summary_plot(rows: list[dict], path: str | Path) -> None:
    """Gain error (x axis) and DOB / no-DOB RMS tracking error per run against the mass error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [row for row in rows if row.get("status") == "ok"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for profile in PROFILES:
        subset = [row for row in ok if row["profile"] == profile]
        if not subset:
            continue
        mass = [row["mass_error"] for row in subset]
        axes[0].scatter(mass, [row.get("gain_rel_error_median_x") or np.nan for row in subset], label=profile)
        if "rms_error_dob_rad" in subset[0]:
            axes[1].scatter(mass, [row.get("rms_error_dob_rad") or np.nan for row in subset], label=f"DOB, {profile}")
            axes[1].scatter(mass, [row.get("rms_error_no_dob_rad") or np.nan for row in subset], marker="x",
                            label=f"no DOB, {profile}")
    axes[0].set(xlabel="link-2 mass error [-]", ylabel="median gain error (x axis) [-]", title="Q-learning vs LQR")
    axes[1].set(xlabel="link-2 mass error [-]", ylabel="RMS joint error after 5 s [rad]", title="joint tracking")
    for ax in axes:
        data = [y for collection in ax.collections for y in np.asarray(collection.get_offsets())[:, 1]]
        if any(np.isfinite(y) and y > 0 for y in data):
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
