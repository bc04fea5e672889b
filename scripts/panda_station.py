#!/usr/bin/env python
"""The simulated Panda (diagrams/wiring/station.py) paced at real time on an LCM bus.

    python scripts/panda_station.py --lcm-url udpm://239.255.76.67:7667?ttl=0 [--config FILE] [--duration S]

Publishes ``PANDA_STATUS`` every T, reads ``PANDA_COMMAND`` (torque mode, full torque; drops a
command older than ``hardware.expire_s`` and then holds gravity compensation plus damping) and the
simulation-only ``PANDA_SIM_TIP_FORCE``. ``faults.status_stop_at`` stops the status. docs/hardware.md.
"""
from __future__ import annotations

import sys

from pydrake.lcm import DrakeLcm

from diagrams import cli
from diagrams.config import ConfigError, ScenarioConfig, config_from_dict, read_json
from diagrams.run.realtime import realtime_station
from diagrams.run.robot_run import robot_scenario
from systems.robot import load_robot


def scenario(config_path: str | None, duration: float) -> ScenarioConfig:
    """The Panda scenario of ``robot_scenario`` with the optional JSON file on top."""
    base = robot_scenario("panda", duration=duration)
    if config_path is None:
        return base
    return config_from_dict(ScenarioConfig, read_json(config_path), base=base, source=config_path)


def lcm_bus(url: str) -> DrakeLcm:
    """A ``DrakeLcm`` on ``url`` (``ConfigError`` naming ``--lcm-url`` when it cannot be opened)."""
    try:
        return DrakeLcm(url)
    except RuntimeError as error:
        raise ConfigError(f"cannot open the LCM bus {url!r}: {error}", source="--lcm-url") from error


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--lcm-url", required=True, help="LCM URL (memq:// only within one process)")
    parser.add_argument("--config", default=None, help="scenario JSON (robot panda; faults.status_stop_at)")
    parser.add_argument("--duration", type=cli.positive_float, default=60.0, help="seconds to run (default 60)")
    args = parser.parse_args(argv)
    config = scenario(args.config, args.duration)
    lcm = lcm_bus(args.lcm_url)
    robot = load_robot(config.robot)
    try:
        log = realtime_station(config, lcm, robot, args.duration)
    except KeyboardInterrupt:
        print("station: interrupted", file=sys.stderr)
        return 130
    late = max(log.lateness_s) if log.lateness_s else 0.0
    print(f"station: {log.ticks} ticks, latest start {1e3 * late:.2f} ms after its deadline", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main))
