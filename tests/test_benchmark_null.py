"""The benchmark's null-Python rows (diagrams/studies/benchmark_null.py): the live diagram's Python blocks
replaced by blocks of the same ports doing no math, with the floor's physics, and the lower bounds
computed from them (docs/performance.md, "What the block structure allows")."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, PortDataType

from diagrams.config import ScenarioConfig
from diagrams.studies.benchmark_floors import build_floor_diagram
from diagrams.studies.benchmark_null import NullBlock, build_null_two_link, structure_bounds
from diagrams.wiring.full import build_full_diagram, design_controller, nominal_model


def _leaves(system) -> list:
    if isinstance(system, Diagram):
        return [leaf for child in system.GetSystems() for leaf in _leaves(child)]
    return [system]


def _ports(system) -> list:
    """(name, kind, size) of every input then every output port, at any depth of a leaf."""
    ports = []
    for get, count in ((system.get_input_port, system.num_input_ports()),
                       (system.get_output_port, system.num_output_ports())):
        for i in range(count):
            port = get(i)
            vector = port.get_data_type() == PortDataType.kVectorValued
            ports.append((port.get_name(), "vector" if vector else "abstract", port.size() if vector else 0))
    return ports


@pytest.fixture(scope="module")
def two_link():
    config = ScenarioConfig(duration=1.0)
    model = nominal_model(config)
    return config, design_controller(config, model, 1.0, 0.58), model


def test_every_python_block_of_the_full_diagram_is_a_null_block_with_its_ports(two_link):
    """Each Python-defined top-level block of the live diagram has a NullBlock of the same name in the
    null diagram, with the same port names, kinds and sizes in the same order; nothing else runs Python."""
    config, design, model = two_link
    live = build_full_diagram(config, design, model)[0]
    null = build_null_two_link(config, design, model, "full")
    python = {s.get_name(): s for s in live.GetSystems()
              if any(not type(leaf).__module__.startswith("pydrake") for leaf in _leaves(s))}
    nulls = {s.get_name(): s for s in null.GetSystems() if isinstance(s, NullBlock)}
    assert len(python) >= 8 and set(nulls) == set(python)
    for name, system in python.items():
        assert _ports(nulls[name]) == _ports(system), name
    others = [leaf for leaf in _leaves(null) if not isinstance(leaf, NullBlock)]
    assert all(type(leaf).__module__.startswith("pydrake") for leaf in others)


def test_the_null_diagram_has_the_floor_physics_its_plants_follow_the_floor_plants(two_link):
    """The null controllers apply the floor's PD law around q0 (in Python), so the null diagram's plants
    move as the floor's do under the same disturbance d(t) (about 0.01 rad from q0 in 1 s): within 2 %
    of that motion (measured 0.8 %: the floor's tip force is a constant 0.01 N stand-in, the null's
    the live block's initial output)."""
    config, design, model = two_link

    def positions(diagram):
        from diagrams.run.simulate import configure_integrator
        simulator = Simulator(diagram)
        configure_integrator(simulator, config)
        simulator.AdvanceTo(1.0)
        plants = sorted((s for s in diagram.GetSystems() if s.get_name().startswith("plant_")),
                        key=lambda s: s.get_name())
        return {p.get_name(): p.GetPositions(p.GetMyContextFromRoot(simulator.get_context())) for p in plants}

    null, floor = positions(build_null_two_link(config, design, model, "full")), positions(build_floor_diagram(config))
    assert set(null) == set(floor) == {"plant_dob", "plant_no_dob", "plant_pd"}
    q0 = np.asarray(config.nominal_arm.q0, float)
    for name in null:
        motion = np.max(np.abs(floor[name] - q0))
        assert motion > 1e-3                   # the disturbance moves them: a real comparison
        assert np.max(np.abs(null[name] - floor[name])) <= 0.02 * motion, name


def test_structure_bounds_are_motion_plus_python_dispatch_over_the_floor():
    """Hand-computed: full 10 s/10 s floor 2, trajectory floor 5, null 4 -> 5/2 + 4/2 - 1 = 3.5; the Cartesian
    bound is null/floor = 6/2 = 3; the Panda contact per second against panda_full: (live-steps floor
    0.4 s/s (8.8 s for 11 000 steps, scaled to the live run's 10 000) + null 0.12 - floor 0.1) / panda_full
    0.14 s/s = 3.0; measured 0.5/0.14."""
    def row(wall, simulated):
        return {"wall_s": {"median": wall}, "simulated_s": simulated}

    results = {"floor": row(2.0, 10), "floor_trajectory": row(5.0, 10), "null_full": row(4.0, 10),
               "floor_cartesian": row(2.0, 10), "null_cartesian": row(6.0, 10), "panda_full": row(14.0, 100),
               "panda_contact": row(10.0, 20), "floor_panda_contact": row(2.0, 20),
               "null_panda_contact": row(2.4, 20), "floor_panda_contact_live_steps": row(8.8, 20)}
    # the floor at the live step count took 11 000 steps for the live run's 10 000: scaled to 8.0 s
    results["floor_panda_contact_live_steps"].update(live_steps=10000, integrator={"steps": 11000})
    data = structure_bounds(results)
    bounds = data["lower_bounds"]
    assert bounds["full_over_floor"] == pytest.approx(3.5, rel=1e-12)
    assert bounds["cartesian_over_floor"] == pytest.approx(3.0, rel=1e-12)
    assert bounds["panda_contact_over_floor"] == pytest.approx(8.0 / 2.0 + 2.4 / 2.0 - 1.0, rel=1e-12)
    assert bounds["panda_contact_per_s_over_panda_full"] == pytest.approx((0.4 + 0.12 - 0.1) / 0.14, rel=1e-12)
    assert data["measured"]["panda_contact_per_s_over_panda_full"] == pytest.approx(0.5 / 0.14, rel=1e-12)
    assert "dob_only_over_floor" not in bounds              # its rows were not measured
