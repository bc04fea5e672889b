"""The one result type of the pipeline (``diagrams.run.scenario.run_scenario``) for any robot x mode:
what every report (``diagrams.results.report.write_report``) and the summary need."""
from __future__ import annotations

from dataclasses import dataclass, field

from diagrams.config import ScenarioConfig
from diagrams.results.contact_metrics import ContactResult
from diagrams.results.metrics import CartesianResult, FullResult
from diagrams.results.transport import StationLog


@dataclass
class ScenarioResult:
    """One run of a scenario.

    ``mode``: ``"paper"`` (the cascade) or ``"contact"``; ``robot_name``: the arm that ran
    (``two_link``, ``panda`` or the file's stem: run labels and the summary name it);
    ``cartesian``: the Cartesian part, a :class:`CartesianResult` (cascade: learned loop + LQR twin,
    any set of axes) or a :class:`ContactResult` (contact: learned loop + oracle twin);
    ``joint``: the joint loops of the certified run as a :class:`FullResult` (``loops`` by controller
    name, each ``n`` joints; ``reference`` q_bar_r(k) (N, 2n); ``design``, ``model``, ``calibration``,
    ``metrics`` with the certificate's verdict), ``None`` for ``--part cartesian``; ``robot``: the
    loaded ``systems.robot.RobotModel`` of a URDF arm (``None`` for the two-link arm); ``timing``:
    wall times [s] of the certified run (the ``"timing"`` section of metrics.json); ``transport``:
    over LCM, ``metrics.json["transport"]`` (message counts, status age, dropped commands) and
    ``station``: the certified DOB episode's station log (``station.csv``); both ``None`` for the
    single diagram.
    """

    config: ScenarioConfig
    mode: str
    robot_name: str
    cartesian: CartesianResult | ContactResult
    joint: FullResult | None = None
    robot: object = None
    timing: dict = field(default_factory=dict)
    transport: dict | None = None
    station: StationLog | None = None

    @property
    def design(self):
        """The DOB design (or preset gains) of the certified run; ``None`` without joint loops."""
        return None if self.joint is None else self.joint.design

    @property
    def model(self):
        """The controllers' nominal model; ``None`` without joint loops."""
        return None if self.joint is None else self.joint.model

    @property
    def label(self) -> str:
        """``"<robot> <mode>"``, e.g. ``"panda paper"``: how the summary and the progress name the run."""
        return f"{self.robot_name} {self.mode}"
