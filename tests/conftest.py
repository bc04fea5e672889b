"""Session fixtures shared by the LCM test modules (one Panda design instead of one per module)."""
from __future__ import annotations

import pytest

# bounds of the 20 s Panda calibration (seed 1, docs/robots.md): any certified design serves these tests
PANDA_WBAR, PANDA_DBAR = 8.53, 0.395


@pytest.fixture(scope="session")
def panda_design():
    """(robot, nominal model, sector design at PANDA_WBAR / PANDA_DBAR) of the Panda at T = 0.01 s."""
    from diagrams.run.robot_run import design_robot_controller, robot_scenario
    from systems.nominal_model import nominal_model_from_robot
    from systems.robot import load_robot

    config = robot_scenario("panda", duration=1.0, seed=0)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    return robot, model, design_robot_controller(config, robot, model, PANDA_WBAR, PANDA_DBAR)
