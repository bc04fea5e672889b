"""Hide the ``[robots]`` extra from every Python process started with this directory on PYTHONPATH
(tests/test_robots_optional.py): once ``systems.robot`` is imported, its lookup of the package's files
(``example_robot_data_root``) fails as it does on a machine without ``example-robot-data``. The
interpreter imports this module at start-up (``site``), also in the subprocesses the tests start."""
import importlib.abc
import importlib.util
import sys


class _HideRobots(importlib.abc.MetaPathFinder):
    """Loads ``systems.robot`` as usual, then replaces its package lookup."""

    def find_spec(self, name, path=None, target=None):
        if name != "systems.robot":
            return None
        sys.meta_path.remove(self)
        try:
            spec = importlib.util.find_spec(name)
        finally:
            sys.meta_path.insert(0, self)
        loader = spec.loader
        original = loader.exec_module

        def exec_module(module):
            original(module)

            def absent():
                raise module.RobotLoadError("robot.preset 'panda' needs the example-robot-data package: "
                                            "pip install -e \".[robots]\" (or pip install example-robot-data)")

            module.example_robot_data_root = absent

        loader.exec_module = exec_module
        return spec


sys.meta_path.insert(0, _HideRobots())
