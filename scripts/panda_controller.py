#!/usr/bin/env python
"""The DOB controller as a real-time LCM client of a Panda (docs/hardware.md).

    python scripts/panda_controller.py --lcm-url URL --config FILE [--duration S] [--out DIR]

The config must give the calibrated bounds ``dob.wbar`` and ``dob.dbar`` [N m] (from metrics.json
of a ``--transport lcm`` run). Waits up to ``hardware.first_status_timeout_s`` for the first
``PANDA_STATUS``; refuses to start (one ``error:`` line, exit 2) when a status field is not finite
or q is more than ``hardware.q0_tolerance_rad`` from the configured q0; commands are full torques
(drake-franka-driver ``--control_mode=torque --remove_gravity_compensation``) stamped with the wall
clock. On Ctrl-C or an error it sends a zero command and exits; a stale or non-finite status stops
it with zero commands, ``StaleStatusError``, exit 2 and ``DIR/metrics.json``.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from diagrams import cli
from diagrams.config import ConfigError
from diagrams.run.realtime import realtime_controller
from diagrams.run.robot_run import design_robot_controller
from systems.nominal_model import nominal_model_from_robot
from systems.panda_safety import StaleStatusError
from systems.robot import load_robot

from panda_station import lcm_bus, scenario


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--lcm-url", required=True, help="LCM URL of the robot's bus")
    parser.add_argument("--config", required=True, help="scenario JSON with dob.wbar, dob.dbar (robot panda)")
    parser.add_argument("--duration", type=cli.positive_float, default=60.0, help="seconds to run (default 60)")
    parser.add_argument("--out", default=None, help="directory for metrics.json of a stop")
    args = parser.parse_args(argv)
    config = scenario(args.config, args.duration)
    if config.dob.wbar is None or config.dob.dbar is None:
        raise ConfigError("the real-time controller needs the calibrated bounds dob.wbar and dob.dbar [N m]",
                          source=args.config, field="dob")
    lcm = lcm_bus(args.lcm_url)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    design = design_robot_controller(config, robot, model, config.dob.wbar, config.dob.dbar)
    try:
        log = realtime_controller(config, lcm, robot, design, model, args.duration)
    except KeyboardInterrupt:
        print("controller: interrupted, zero command sent", file=sys.stderr)
        return 130
    except StaleStatusError as error:
        if args.out is not None:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            stop = {"error": type(error).__name__, "time_s": error.time, "reason": error.reason,
                    "status_age_s": error.age_s}
            (Path(args.out) / "metrics.json").write_text(json.dumps({"stop": stop}, indent=2), encoding="utf-8")
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"controller: {log.ticks} ticks, latest start {1e3 * max(log.lateness_s):.2f} ms late", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main))
