"""Benchmarks of the controller (called by tools/bench.py)."""
from __future__ import annotations

import math
import statistics
import time

from autopilot.control.path_controller import PathController, controller_config
from autopilot.types import NavState, Waypoint

TABLE2 = [(0.0, 0.0), (1000.0, 0.0), (3000.0, 2000.0), (6000.0, 2000.0), (8000.0, 5000.0),
          (19000.0, 5000.0)]


def controller_step_us(repeats: int = 3000) -> dict[str, float]:
    """Median wall time of one PathController.update (guidance with n = 40 + ADRC) [us].

    The ship moves along the first leg, 30 m off it, so that prediction, switching checks
    and the observer all run as in a mission.
    """
    ctl = PathController(controller_config({"preset": "default",
                                            "guidance": {"prediction_steps": 40}}))
    ctl.set_path([Waypoint(n, e) for n, e in TABLE2])
    times = []
    nav0 = NavState(0.0, 0.0, 30.0, 0.05, 7.2, 0.04, yaw_rate_rad_s=0.001)
    ctl.reset(nav0, 0.0)
    for i in range(repeats):
        nav = NavState(0.1 * i, 0.72 * i % 900.0, 30.0, 0.05 + 0.01 * math.sin(i / 50), 7.2, 0.04,
                       yaw_rate_rad_s=0.001)
        t0 = time.perf_counter()
        ctl.update(nav, 0.01, 0.1)
        times.append(time.perf_counter() - t0)
    return {"controller_step_us": statistics.median(times) * 1e6,
            "controller_step_p99_us": sorted(times)[int(0.99 * len(times))] * 1e6}
