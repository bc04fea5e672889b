"""The benchmark's *null-Python* rows: a row's own diagram with every Python block replaced by a Python
block that does no math, so that the cost of the block structure itself can be read against the floor.

A row's ratio to its floor (``full_over_floor`` ...) counts two things: the math of the Python blocks
and the cost of running a block in Python at all (pybind11 dispatch of every callback, input ``Eval``,
``SetFromVector``, the context and cache bookkeeping around them). The floor replaces each Python
block by Drake primitives of the same ports (``diagrams.studies.benchmark_floors``); the null row
replaces it instead by :class:`NullBlock`, a ``LeafSystem`` with the same ports, discrete state
groups and period whose callbacks read only the inputs their outputs have direct feedthrough from and
write constants (the controllers the floor's PD law around q0, computed in Python). The null row's plants, integrator, sources and
loggers are the floor's, and so is its physics (plants at rest; the contact floor's arm held in a
Drake bushing medium), so its integrator takes the floor's steps.

No implementation of the blocks' math, however fast, can cost less than the null block that keeps its
ports and events: ``null / floor`` is the lowest ratio that the row's block structure allows. A
target below it can only be met by changing that structure (fewer Python blocks per tick), not by
faster arithmetic inside the blocks (docs/performance.md).
"""
from __future__ import annotations

from unittest import mock

import numpy as np
from pydrake.systems.framework import LeafSystem, PortDataType

import diagrams.wiring.cartesian as cartesian_build
import diagrams.wiring.full as full_build
from diagrams.studies.benchmark_floors import _FloorBuilder, _panda_builds, live_values, patched_build
from diagrams.wiring.cartesian import build_cartesian_diagram
from diagrams.wiring.full import build_full_diagram

#: where the two-link diagrams of the benchmark create their builders
TWO_LINK_BUILDER_MODULES = (full_build, cartesian_build)


class NullBlock(LeafSystem):
    """A Python block with ``system``'s ports (names, order, sizes, types), its discrete state groups
    (sizes) and one periodic update of period ``T`` [s] when it has discrete state, doing no math:

    - the update rewrites its groups with their values and reads no input (a controller: its ``state``);
    - a vector output with direct feedthrough reads (``Eval``) the vector inputs it has feedthrough from
      (``system.HasDirectFeedthrough``), as any implementation of it must, and writes its value in the live
      diagram's initial context (``values``; zeros when it had none); a held output is a state output of
      a group of its own; an output of a stateless block without feedthrough is that constant;
    - abstract outputs return that value.

    So the null block makes the callbacks the live block's consumers and events require and nothing
    more: a lower bound of any implementation's dispatch cost.

    ``pd`` = (Kp (n,), Kd (n,), tau0 (n,), q0 (n,)): a controller, whose held ``torque`` is updated to
    ``tau0 + Kp (q0 - q) - Kd v`` from its ``state`` input (the floor's PD law, here in Python)."""

    def __init__(self, system, values: dict, T: float, pd: tuple | None = None):
        super().__init__()
        self.set_name(f"null_{system.get_name()}")
        self._original = system             # the wiring's own queries (e.g. ``TipSpatialForce.matches``)
        self._inputs = [self._declare_input(system.get_input_port(i)) for i in range(system.num_input_ports())]
        self._pd = pd
        context = system.CreateDefaultContext()
        self._groups = [self.DeclareDiscreteState(context.get_discrete_state(g).size())
                        for g in range(context.num_discrete_state_groups())]
        self._held: dict = {}
        has_state = bool(self._groups) or context.num_abstract_states() > 0
        for j in range(system.num_output_ports()):
            self._declare_output(system, j, values.get(system.get_output_port(j).get_name()), has_state)
        if self._groups or self._held:
            self.DeclarePeriodicDiscreteUpdateEvent(float(T), 0.0, self._update)

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._original, name)

    def _declare_input(self, port):
        if port.get_data_type() == PortDataType.kVectorValued:
            return self.DeclareVectorInputPort(port.get_name(), port.size())
        return self.DeclareAbstractInputPort(port.get_name(), port.Allocate())

    def _declare_output(self, system, j: int, value, has_state: bool) -> None:
        port = system.get_output_port(j)
        name = port.get_name()
        if port.get_data_type() != PortDataType.kVectorValued:
            model = value if value is not None else port.Allocate()
            self.DeclareAbstractOutputPort(name, lambda: model.Clone(), lambda c, out: out.SetFrom(model))
            return
        y0 = np.zeros(port.size()) if value is None else np.asarray(value, float).copy()
        sources = [self._inputs[i] for i in range(system.num_input_ports()) if system.HasDirectFeedthrough(i, j)
                   and self._inputs[i].get_data_type() == PortDataType.kVectorValued]
        feedthrough = any(system.HasDirectFeedthrough(i, j) for i in range(system.num_input_ports()))
        if (feedthrough and not (self._pd is not None and name == "torque")) or not has_state:
            self.DeclareVectorOutputPort(name, port.size(), lambda c, out, y0=y0, sources=sources:
                                         self._constant(c, out, y0, sources))
            return
        group = self.DeclareDiscreteState(y0)
        self._held[group] = name
        self.DeclareStateOutputPort(name, group)

    @staticmethod
    def _constant(context, output, y0: np.ndarray, sources: list) -> None:
        for port in sources:
            port.Eval(context)
        output.SetFromVector(y0)

    def _update(self, context, discrete_state) -> None:
        for group in self._groups:
            discrete_state.set_value(group, context.get_discrete_state(group).value())
        for group, name in self._held.items():
            value = context.get_discrete_state(group).value()
            if self._pd is not None and name == "torque":
                value = self._pd_torque(context, value.size)
            discrete_state.set_value(group, value)

    def _pd_torque(self, context, n: int) -> np.ndarray:
        Kp, Kd, tau0, q0 = self._pd
        state = self.GetInputPort("state").Eval(context)
        return tau0 + Kp * (q0 - state[:n]) - Kd * state[n:2 * n]


class _NullBuilder(_FloorBuilder):
    """:class:`benchmark_floors._FloorBuilder` adding a :class:`NullBlock` in place of every Python-defined
    system (a Python-defined diagram becomes one null block, as the floor makes it one stand-in)."""

    stand_in = NullBlock


def build_null_two_link(config, design, model, row: str):
    """The null-Python diagram of the two-link row ``row`` (``"full"``, ``"dob_only"``, ``"cartesian"``):
    the row's own build (:func:`diagrams.studies.benchmark.two_link_factories`) with :class:`NullBlock`s;
    the controllers hold the arm at q0 by the floor's PD law around q0 with the nominal gravity there."""
    builds = {"full": lambda: build_full_diagram(config, design, model)[0],
              "dob_only": lambda: build_full_diagram(config, design, model, ("dob",), include_lqr=False)[0],
              "cartesian": lambda: build_cartesian_diagram(config)[0]}
    build = builds[row]
    q0 = np.asarray(config.nominal_arm.q0, float)
    pd = (np.asarray(config.pd.Kp, float), np.asarray(config.pd.Kd, float),
          np.asarray(full_build.nominal_model(config).gravity_torque(q0), float), q0)
    values = live_values(build())
    diagram = patched_build([mock.patch.object(module, "DiagramBuilder", lambda: _NullBuilder(values, config.T, pd))
                             for module in TWO_LINK_BUILDER_MODULES], build)
    diagram.set_name(f"null_{row}")
    return diagram


def build_null_panda(setup: tuple, mode: str):
    """The null-Python diagram of the Panda row of ``mode``: the floor's build (:func:`_panda_builds`:
    plants, the contact floor's bushing medium and set point, the PD law) with :class:`NullBlock`s in
    place of the floor's Drake stand-ins."""
    build, patches = _panda_builds(setup, mode, True, builder=_NullBuilder)
    diagram = patched_build(patches, build)[0]
    diagram.set_name(f"null_panda_{mode}")
    return diagram


def _per_second(results: dict, name: str) -> float:
    """Median wall seconds per simulated second of row ``name``; the floor at the live step count is
    scaled to the live run's steps (its maximum step makes it take a few more: cost per step held)."""
    row = results[name]
    steps = row.get("integrator", {}) or {}
    scale = row["live_steps"] / steps["steps"] if "live_steps" in row and steps.get("steps") else 1.0
    return scale * row["wall_s"]["median"] / row["simulated_s"]


def structure_bounds(results: dict) -> dict:
    """The lowest ratios the rows' block structure allows (``benchmark.json["lower_bounds"]``, docs/performance.md):
    a row costs at least Drake's own work with the live run's motion plus the Python blocks' dispatch
    with no math (its null row minus its floor), so ``row / floor >= motion / floor + null / floor - 1``
    with ``motion`` the trajectory floor (two-link; the Cartesian loop has no plant: ``null / floor``) or the
    contact floor at the live run's step count (Panda contact). ``panda_contact_per_s_over_panda_full``:
    the same lower bound per simulated second against ``panda_full``'s measured cost; the measured ratio
    is ``measured["panda_contact_per_s_over_panda_full"]``. Keys whose rows were not measured are left out."""
    def ratio(a, b):
        return _per_second(results, a) / _per_second(results, b)

    bounds, measured = {}, {}
    for row, floor, motion in (("full", "floor", "floor_trajectory"), ("dob_only", "floor_dob_only",
                                                                       "floor_trajectory_dob_only"),
                               ("panda_contact", "floor_panda_contact", "floor_panda_contact_live_steps")):
        if {f"null_{row}", floor, motion} <= set(results):
            bounds[f"{row}_over_floor"] = ratio(motion, floor) + ratio(f"null_{row}", floor) - 1.0
    if {"null_cartesian", "floor_cartesian"} <= set(results):
        bounds["cartesian_over_floor"] = ratio("null_cartesian", "floor_cartesian")
    if {"panda_contact", "panda_full"} <= set(results):
        measured["panda_contact_per_s_over_panda_full"] = ratio("panda_contact", "panda_full")
    if {"null_panda_contact", "floor_panda_contact", "floor_panda_contact_live_steps", "panda_full"} <= set(results):
        python = _per_second(results, "null_panda_contact") - _per_second(results, "floor_panda_contact")
        bounds["panda_contact_per_s_over_panda_full"] = (
            (_per_second(results, "floor_panda_contact_live_steps") + python) / _per_second(results, "panda_full"))
    return {"lower_bounds": bounds, "measured": measured}


__all__ = ["NullBlock", "build_null_panda", "build_null_two_link", "structure_bounds"]
