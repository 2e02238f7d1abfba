"""Lockstep runner: vessel simulator and path controller in one process on a manual clock.

The controller is the same `PathController` the autopilot process runs; only the
transport differs (here: function calls, no sockets). Time is the simulator's.
"""
from __future__ import annotations

import logging
import math
import time
from typing import Any, Callable

import numpy as np

from autopilot.clock import ManualClock
from autopilot.configio import deep_merge
from autopilot.control.path_controller import ControllerConfig, PathController, controller_config
from autopilot.types import Waypoint
from hil.scenario import Scenario
from hil.track import TRACK_COLUMNS, RunResult, true_disturbance
from sim_bridge.scenario import build_simulator, sense

log = logging.getLogger(__name__)

# columns the loop collects in radians (heading_deg apart: it is wrapped too)
_DEGREE_COLUMNS = ("psi_d_deg", "rudder_cmd_deg", "rudder_deg", "r_deg_s", "r_hat_deg_s")


def run_lockstep(scenario: Scenario, controller_overrides: dict[str, Any] | None = None,
                 make_controller: Callable[[ControllerConfig], PathController] = PathController) -> RunResult:
    """Run one scenario to the end of its mission (or duration_s).

    Args:
        scenario: the scenario. controller_overrides: mapping laid over scenario.controller.
        make_controller: builds the controller from its config (PathController; a subclass
            for experiments, e.g. tools/stop_advisory.py's reconfiguring one).
    Returns:
        The time series and summary (scored by hil.metrics).
    """
    rng = np.random.default_rng(scenario.seed)
    cfg = controller_config(deep_merge(scenario.controller, controller_overrides or {}),
                            f"{scenario.name}: controller")
    sim = build_simulator(scenario, rng)          # the same ship and draws as `sim-bridge sitl`
    ctl = make_controller(cfg)
    ctl.set_path([Waypoint(n, e) for n, e in scenario.waypoints], active_index=1)
    clock = ManualClock(0.0)
    h = cfg.heading
    substeps = int(round(scenario.controller_period_s / scenario.plant_step_s))
    dt_c = substeps * scenario.plant_step_s

    # The track's columns are collected raw (radians, unwrapped heading) and converted once
    # at the end with numpy: np.degrees and the array form of wrap_pi give the same numbers
    # as math.degrees and wrap_pi per sample (tests/hil/test_lockstep.py), for less per step.
    rows: list[tuple] = []
    append = rows.append
    nav = sense(sim, clock.now(), scenario.sensors, rng)
    ctl.reset(nav, sim.rudder_angle_rad)
    reached = 0
    finish_t: float | None = None
    rate_limited = 0
    steps = 0
    duration_s = scenario.duration_s
    after_finish_s = scenario.after_finish_s
    sensors = scenario.sensors
    update, advance, servo = ctl.update, sim.advance, sim.servo
    t = clock.now()
    wall0 = time.perf_counter()
    while t < duration_s:
        nav = sense(sim, t, sensors, rng)
        rudder = servo.angle_rad
        out = update(nav, rudder, dt_c)
        reached += len(out.reached)
        if out.finished and finish_t is None:
            finish_t = t
        cmd = out.rudder_cmd_rad
        rate_limited += out.saturated
        steps += 1
        u, v, r, n, e, psi = sim.state_values
        vn, ve = sim.ground_velocity_ne()
        append((t, n, e, psi, out.psi_d_rad, cmd, rudder, out.cross_track_m, r, out.r_hat_rad_s,
                sim.yaw_accel_rad_s2, out.f_hat_rad_s2, out.active_index, u, v, math.hypot(vn, ve),
                float(out.saturated)))
        for _ in range(substeps):
            advance(cmd)
        clock.sleep_until(sim.t_s)
        t = clock.now()
        if finish_t is not None and t - finish_t >= after_finish_s:
            break
    wall = time.perf_counter() - wall0
    arr = np.array(rows, dtype=float)
    col = TRACK_COLUMNS.index
    # the f column holds r_dot so far: f of the whole run at once (elementwise, the same numbers)
    arr[:, col("f_rad_s2")] = true_disturbance(
        arr[:, col("f_rad_s2")], arr[:, col("r_deg_s")], arr[:, col("rudder_deg")],
        gain_per_s=h.nomoto_gain_per_s, time_constant_s=h.nomoto_time_constant_s)
    for name in _DEGREE_COLUMNS:                # radians -> degrees (math.degrees' product)
        arr[:, col(name)] = np.degrees(arr[:, col(name)])
    i = col("heading_deg")                      # wrapped first: degrees(wrap_pi(psi))
    arr[:, i] = np.degrees((arr[:, i] + math.pi) % (2.0 * math.pi) - math.pi)
    track = {name: arr[:, i] for i, name in enumerate(TRACK_COLUMNS)}
    return RunResult(scenario, cfg, track, wall, reached, finish_t is not None,
                     sim.params.principal.length_m, rate_limited / max(steps, 1),
                     tuple(ctl.replans))
