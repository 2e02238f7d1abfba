"""Lockstep runner: vessel simulator and path controller in one process on a manual clock.

The controller is the same `PathController` the autopilot process runs; only the
transport differs (here: function calls, no sockets). Time is the simulator's.
"""
from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from autopilot.clock import ManualClock
from autopilot.configio import deep_merge
from autopilot.control.path_controller import PathController, controller_config
from autopilot.types import Waypoint
from autopilot.units import wrap_pi
from hil.scenario import Scenario
from hil.track import TRACK_COLUMNS, RunResult, true_disturbance
from sim_bridge.scenario import build_simulator, sense

log = logging.getLogger(__name__)


def run_lockstep(scenario: Scenario, controller_overrides: dict[str, Any] | None = None) -> RunResult:
    """Run one scenario to the end of its mission (or duration_s).

    Args:
        scenario: the scenario. controller_overrides: mapping laid over scenario.controller.
    Returns:
        The time series and summary (scored by hil.metrics).
    """
    rng = np.random.default_rng(scenario.seed)
    cfg = controller_config(deep_merge(scenario.controller, controller_overrides or {}),
                            f"{scenario.name}: controller")
    sim = build_simulator(scenario, rng)          # the same ship and draws as `sim-bridge sitl`
    ctl = PathController(cfg)
    ctl.set_path([Waypoint(n, e) for n, e in scenario.waypoints], active_index=1)
    clock = ManualClock(0.0)
    h = cfg.heading
    substeps = int(round(scenario.controller_period_s / scenario.plant_step_s))
    dt_c = substeps * scenario.plant_step_s

    rows: list[tuple] = []
    nav = sense(sim, clock.now(), scenario.sensors, rng)
    ctl.reset(nav, sim.rudder_angle_rad)
    reached = 0
    finish_t: float | None = None
    cmd = sim.rudder_angle_rad
    rate_limited = 0
    steps = 0
    wall0 = time.perf_counter()
    while clock.now() < scenario.duration_s:
        nav = sense(sim, clock.now(), scenario.sensors, rng)
        out = ctl.update(nav, sim.rudder_angle_rad, dt_c)
        reached += len(out.reached)
        if out.finished and finish_t is None:
            finish_t = clock.now()
        cmd = out.rudder_cmd_rad
        rate_limited += out.saturated
        steps += 1
        s = sim.state
        f_true = true_disturbance(sim.yaw_accel_rad_s2, s.r_rad_s, sim.rudder_angle_rad,
                                  gain_per_s=h.nomoto_gain_per_s, time_constant_s=h.nomoto_time_constant_s)
        rows.append((clock.now(), s.north_m, s.east_m, math.degrees(wrap_pi(s.psi_rad)),
                     math.degrees(out.psi_d_rad), math.degrees(cmd), math.degrees(sim.rudder_angle_rad),
                     out.cross_track_m, math.degrees(s.r_rad_s), math.degrees(out.r_hat_rad_s),
                     f_true, out.f_hat_rad_s2, out.active_index, s.u_mps, s.v_mps, sim.sog_mps,
                     float(out.saturated)))
        for _ in range(substeps):
            sim.step(cmd)
        clock.sleep_until(sim.t_s)
        if finish_t is not None and clock.now() - finish_t >= scenario.after_finish_s:
            break
    wall = time.perf_counter() - wall0
    arr = np.array(rows, dtype=float)
    track = {name: arr[:, i] for i, name in enumerate(TRACK_COLUMNS)}
    return RunResult(scenario, cfg, track, wall, reached, finish_t is not None,
                     sim.params.principal.length_m, rate_limited / max(steps, 1))
