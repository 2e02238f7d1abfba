"""What both runners produce: the track's columns, the run result, the paper's true f.

The lockstep runner (hil/lockstep.py) and the SITL runner (hil/sitl/) each fill the same
TRACK_COLUMNS on the simulator's time base and return a RunResult, which hil.metrics
scores and hil.report writes. The true lumped disturbance is computed here once, for both.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from autopilot.control.path_controller import ControllerConfig
from hil.scenario import Scenario

TRACK_COLUMNS = ("t_s", "north_m", "east_m", "heading_deg", "psi_d_deg", "rudder_cmd_deg",
                 "rudder_deg", "y_e_m", "r_deg_s", "r_hat_deg_s", "f_rad_s2", "f_hat_rad_s2",
                 "active_index", "u_mps", "v_mps", "sog_mps", "saturated")


@dataclass
class RunResult:
    scenario: Scenario
    controller: ControllerConfig
    track: dict[str, np.ndarray]                # TRACK_COLUMNS -> one value per sample
    wall_time_s: float
    waypoints_reached: int
    finished: bool
    vessel_length_m: float
    controller_rate_limited_fraction: float
    # the controller's rudder-reserve re-plans (autopilot.control.path_controller.TurnReplan),
    # so the scoring replays the track it sailed (hil.track_metrics.planned_track_of)
    turn_replans: tuple[Any, ...] = ()
    turn_replan_start: tuple[float | None, float] = (None, 0.0)   # the plan's start heading, assist


Num = TypeVar("Num", float, np.ndarray)


def true_disturbance(yaw_accel_rad_s2: Num, r_rad_s: Num, rudder_rad: Num, *,
                     gain_per_s: float, time_constant_s: float) -> Num:
    """The true lumped disturbance f the heading observer estimates [rad/s^2].

    f = r_dot + r / T - (K / T) delta, the part of the yaw acceleration the design's
    first-order Nomoto model T r_dot + r = K delta does not explain (the paper's f of
    Eq. 13/14, scored as TEEF in Eq. 27). K and T are the controller's design values,
    not the simulated hull's, so f also holds the model error the observer must absorb.

    Args:
        yaw_accel_rad_s2: true r_dot [rad/s^2]. r_rad_s: true yaw rate [rad/s].
        rudder_rad: rudder angle actually applied [rad], positive to starboard.
        gain_per_s: design Nomoto gain K [1/s]. time_constant_s: design Nomoto T [s], > 0.
        (Scalars or numpy arrays of one shape.)
    Returns:
        f, of the inputs' shape.
    """
    return yaw_accel_rad_s2 + r_rad_s / time_constant_s - (gain_per_s / time_constant_s) * rudder_rad
