"""The optional ``[robots]`` extra (``example-robot-data``: the Panda's URDF and meshes) for the tests.

Every test that loads the Panda (or any arm of that package) carries :data:`needs_panda`, so the
README's test command skips it, saying why, on a machine without the package;
``tests/test_robots_optional.py`` runs those modules with the package hidden (:mod:`tests.robots_hidden`).
"""
from __future__ import annotations

import pytest

from systems.robot import RobotLoadError, example_robot_data_root

REASON = "example-robot-data not installed (pip install -e \".[robots]\")"


def robots_available() -> bool:
    """Whether ``systems.robot`` finds the package's files (the same lookup as ``robot.preset 'panda'``)."""
    try:
        example_robot_data_root()
    except RobotLoadError:
        return False
    return True


needs_panda = pytest.mark.skipif(not robots_available(), reason=REASON)
