"""Merging the vehicle's telemetry onto the simulator's truth: the SITL run's track.

The track has the lockstep runner's columns on the simulator's time base (one row per
sensor sample): the truth from the simulator's CSV, the controller's internals (psi_d,
r_hat, f_hat from NAMED_VALUE_FLOAT, the cross-track error from NAV_CONTROLLER_OUTPUT,
the active waypoint from MISSION_CURRENT) from the autopilot's telemetry, stamped with
its time_boot_ms (= simulator time) and interpolated onto the truth's times. So
`hil.metrics.score` and `hil.report.write_run` work unchanged. Track `active_index` =
mission seq - 1, within 1 .. the last waypoint (hil.sitl.setup: item 1 = the path start).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from autopilot.control.path_controller import ControllerConfig
from autopilot.units import wrap_pi
from hil.scenario import Scenario
from hil.sitl.errors import SitlError
from hil.sitl.telemetry import Telemetry
from hil.track import TRACK_COLUMNS, true_disturbance


def read_truth(path: Path) -> dict[str, np.ndarray]:
    """The simulator's truth CSV (sim_bridge.sitl.TRUTH_COLUMNS) as arrays."""
    with path.open() as fh:
        rows = list(csv.reader(fh))
    if len(rows) < 2:
        raise SitlError(f"the simulator's truth {path} has no rows")
    header, body = rows[0], np.array(rows[1:], dtype=float)
    return {name: body[:, i] for i, name in enumerate(header)}


def cross_track_m(north: np.ndarray, east: np.ndarray, a: tuple[float, float],
                 b: tuple[float, float]) -> np.ndarray:
    """Signed distance from the leg a -> b, positive to its right (docs/controller.md)."""
    theta = math.atan2(b[1] - a[1], b[0] - a[0])
    return -(north - a[0]) * math.sin(theta) + (east - a[1]) * math.cos(theta)


def merge_track(truth: dict[str, np.ndarray], tel: Telemetry, scenario: Scenario,
                cfg: ControllerConfig, control: dict[str, list] | None = None
                ) -> tuple[dict[str, np.ndarray], float]:
    """The track (TRACK_COLUMNS) on the truth's times, and the rate-limited fraction.

    Args:
        truth: read_truth's arrays (cut to the scored span). tel: the run's record.
        scenario: the scenario (waypoints). cfg: the controller's config (K, T, limits).
        control: the autopilot's control log (autopilot.control_log.read_control_log): when
            it has rows, psi_d, r_hat and f_hat come from it, one value per control step,
            instead of the NAMED_VALUE_FLOAT telemetry sampled at its stream rate.

    Controller values are interpolated linearly between telemetry samples (held before
    the first and after the last); the cross-track error only between samples of the same
    active leg. After the mission is complete the autopilot holds (HOLD: rudder amidships,
    no NAV_CONTROLLER_OUTPUT): y_e is then the ship's true distance from the last leg.
    """
    t = truth["t_s"]
    n = len(t)
    if control is not None and control["t_s"]:
        # the control log's stamps are the control clock's, as time_boot_ms
        tv, first = np.unique(np.asarray(control["t_s"]) - tel.time_offset_s, return_index=True)
        psi_d_src = np.radians(np.asarray(control["psi_d_deg"])[first])
        r_hat_src = np.asarray(control["r_hat_deg_s"])[first]
        f_hat_src = np.asarray(control["f_hat_rad_s2"])[first]
    else:
        if not tel.nvf:
            raise SitlError("no NAMED_VALUE_FLOAT telemetry recorded (controller never ran?)")
        tv = np.array(sorted(tel.nvf))
        vals = [tel.nvf[x] for x in tv]

        def series(name: str) -> np.ndarray:
            return np.array([v.get(name, np.nan) for v in vals])

        psi_d_src = np.radians(series("psi_d_deg"))
        r_hat_src = series("r_hat_dps")
        f_hat_src = np.radians(series("f_hat_dps2"))
    psi_d_deg = np.degrees([wrap_pi(x) for x in np.interp(t, tv, np.unwrap(psi_d_src))])
    r_hat_deg_s = np.interp(t, tv, r_hat_src)
    f_hat = np.interp(t, tv, f_hat_src)

    # active waypoint (ZOH of MISSION_CURRENT), seq - 1, at least 1
    if tel.current:
        ct = np.array([c[0] for c in tel.current])
        cs = np.array([c[1] for c in tel.current])
        k = np.searchsorted(ct, t, side="right") - 1
        seq = np.where(k >= 0, cs[np.clip(k, 0, None)], cs[0])
    else:
        seq = np.full(n, 2)
    last = len(scenario.waypoints) - 1
    active = np.clip(seq - 1, 1, last).astype(float)

    # cross-track: per active leg, interpolate that leg's samples
    y_e = np.full(n, np.nan)
    if tel.xtrack:
        xt = np.array([x[0] for x in tel.xtrack])
        xv = np.array([x[1] for x in tel.xtrack])
        xs = np.clip(np.array([x[2] for x in tel.xtrack]) - 1, 1, last)
        for leg in np.unique(active):
            rows = active == leg
            sel = xs == leg
            if sel.any():
                y_e[rows] = np.interp(t[rows], xt[sel], xv[sel])
    wps = scenario.waypoints
    done_t = tel.complete_t_s
    fill = np.isnan(y_e) | ((t > done_t) if done_t is not None else np.zeros(n, dtype=bool))
    for leg in np.unique(active[fill]):
        rows = fill & (active == leg)
        i = int(leg)
        y_e[rows] = cross_track_m(truth["north_m"][rows], truth["east_m"][rows], wps[i - 1], wps[i])

    rudder = np.degrees(truth["rudder_rad"])
    cmd = np.degrees(truth["rudder_cmd_rad"])
    rate_limited = rate_limited_rows(t, cmd, cfg.rudder.rate_max_deg_s, cfg.rudder.angle_max_deg)
    h = cfg.heading
    f_true = true_disturbance(truth["yaw_accel_rad_s2"], truth["r_rad_s"], truth["rudder_rad"],
                              gain_per_s=h.nomoto_gain_per_s, time_constant_s=h.nomoto_time_constant_s)
    track = {
        "t_s": t, "north_m": truth["north_m"], "east_m": truth["east_m"],
        "heading_deg": np.degrees([wrap_pi(x) for x in truth["psi_rad"]]),
        "psi_d_deg": psi_d_deg, "rudder_cmd_deg": cmd, "rudder_deg": rudder, "y_e_m": y_e,
        "r_deg_s": np.degrees(truth["r_rad_s"]), "r_hat_deg_s": r_hat_deg_s,
        "f_rad_s2": f_true, "f_hat_rad_s2": f_hat, "active_index": active,
        "u_mps": truth["u_mps"], "v_mps": truth["v_mps"], "sog_mps": truth["sog_mps"],
        "saturated": rate_limited.astype(float),
    }
    assert set(track) == set(TRACK_COLUMNS)
    return {c: np.asarray(track[c], dtype=float) for c in TRACK_COLUMNS}, float(rate_limited.mean())


def rate_limited_rows(t: np.ndarray, cmd_deg: np.ndarray, rate_max_deg_s: float,
                  angle_max_deg: float) -> np.ndarray:
    """Rows where the command that came over CAN was at the rate or angle limit.

    The command arrives as samples (50 Hz wall); the rate is taken between successive
    changes and marks the rows of that interval.
    """
    out = np.abs(cmd_deg) >= angle_max_deg - 0.05
    changes = np.flatnonzero(np.diff(cmd_deg) != 0.0) + 1
    prev = 0
    for k in changes:
        dt = t[k] - t[prev]
        if dt > 0 and abs(cmd_deg[k] - cmd_deg[prev]) >= 0.98 * rate_max_deg_s * dt:
            out[prev + 1:k + 1] = True
        prev = k
    return out
