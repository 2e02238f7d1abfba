"""Scoring of a run: overshoot at turns, cross-track error on straights, observer errors.

Definitions (docs/results.md):
- overshoot of a turn: after the switch to a new leg, the largest excursion beyond that
  leg on the outside of the turn (positive y_e side opposite to the turn direction), as
  long as that leg is active; 0 when the ship never crosses to the outside.
- straights: on each leg, from the first time |y_e| < acquire_m after the switch to it,
  until the ship is within (that waypoint's circle of acceptance + prediction horizon
  distance) of the leg's end waypoint, where the controller deliberately starts turning.
- on the planned track (`guidance.track: planned`) the overshoot, the straights and the
  saturation on straights are hil.track_metrics's: the same excursion beyond the new leg
  on the outside of the turn, but the leg's window ends where the next planned turn begins
  (its wheel-over), and the straights are those of the planned track. A planned track cuts
  the next corner on purpose; with turns to alternating sides that cut lies beyond the leg
  on the outside of the previous turn, which the active-leg window counted as that turn's
  overshoot (167.6 m on the paper's Table 2 mission, where the planned track's own
  excursion beyond the legs is 3-5 m at turns 2-4).
- TEEF = mean |f_hat - f| [rad/s^2], TEER = mean |r_hat - r| [deg/s] over the whole run
  (paper Eq. 27), with the true f = r_dot + r/T - (K/T) delta_actual (design K, T).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from autopilot.control.path_controller import acceptance_radii_m
from autopilot.types import Waypoint
from autopilot.units import wrap_pi
from hil.track import RunResult
from hil.track_metrics import track_scoring


def _turn_signs(waypoints: tuple[tuple[float, float], ...]) -> dict[int, float]:
    """Sign of the turn onto the leg ending at waypoint i (+1 starboard, -1 port)."""
    signs = {}
    for i in range(2, len(waypoints)):
        (n0, e0), (n1, e1), (n2, e2) = waypoints[i - 2], waypoints[i - 1], waypoints[i]
        d = wrap_pi(math.atan2(e2 - e1, n2 - n1) - math.atan2(e1 - e0, n1 - n0))
        signs[i] = 1.0 if d >= 0.0 else -1.0
    return signs


def score(result: RunResult) -> dict[str, Any]:
    """Compute metrics.json for one run."""
    tr = result.track
    sc = result.scenario
    cfg = result.controller
    t = tr["t_s"]
    idx = tr["active_index"].astype(int)
    y_e = tr["y_e_m"]
    wps = sc.waypoints
    signs = _turn_signs(wps)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else sc.controller_period_s

    turns = []
    for i, sign in signs.items():
        mask = idx == i
        if not mask.any():
            continue
        outside = -sign * y_e[mask]
        turns.append({"waypoint": i - 1, "overshoot_m": float(max(0.0, outside.max()))})

    g = cfg.guidance
    speed = float(np.median(tr["sog_mps"]))
    horizon_m = g.prediction_steps * g.prediction_step_s * speed if g.law == "backstepping" else 0.0
    # the controller's own circles: its turn starts there (docs/architecture.md, hil row)
    radii_m = acceptance_radii_m(cfg, [Waypoint(n, e) for n, e in wps])
    straight = np.zeros(len(t), dtype=bool)
    legs_scored = 0
    for i in range(1, len(wps)):
        sel = np.flatnonzero(idx == i)
        if len(sel) == 0:
            continue
        acq = sel[np.abs(y_e[sel]) < sc.scoring.acquire_m]
        if len(acq) == 0:
            continue
        n_end, e_end = wps[i]
        dist_to_go = np.hypot(tr["north_m"][sel] - n_end, tr["east_m"][sel] - e_end)
        radius = radii_m[i] if g.switching != "normal_line" else 0.0
        if i == len(wps) - 1:
            keep = sel >= acq[0]            # last leg: straight to the end of the run
        else:
            keep = (sel >= acq[0]) & (dist_to_go > radius + horizon_m)
        if keep.sum() * dt * speed < sc.scoring.min_straight_m:
            continue
        straight[sel[keep]] = True
        legs_scored += 1

    track_m, track_straight, track_d = track_scoring(result)  # the planned-track view (hil/track_metrics.py)
    if g.track == "planned":
        turns = [{"waypoint": i + 1, "overshoot_m": v}
                 for i, v in enumerate(track_m["polyline_overshoot_per_turn"])]
        straight = track_straight
        y_e = track_d
        legs_scored = len(set(idx[straight].tolist()))
    rudder = tr["rudder_deg"]
    limit = cfg.rudder.angle_max_deg
    on_straight = y_e[straight]
    f_err = np.abs(tr["f_hat_rad_s2"] - tr["f_rad_s2"])
    r_err = np.abs(tr["r_hat_deg_s"] - tr["r_deg_s"])
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    max_os = max((tt["overshoot_m"] for tt in turns), default=0.0)
    out = {
        "scenario": sc.name,
        "seed": sc.seed,
        "preset": cfg.preset,
        "guidance_law": g.law,
        "heading_law": cfg.heading.law,
        "observer": cfg.heading.observer,
        "prediction_steps": g.prediction_steps,
        "prediction_mode": g.prediction_mode,
        "max_overshoot_m": max_os,
        "overshoot_per_turn": turns,
        "xte_rms_m": float(np.sqrt(np.mean(on_straight ** 2))) if on_straight.size else None,
        "xte_max_m": float(np.max(np.abs(on_straight))) if on_straight.size else None,
        "straight_legs_scored": legs_scored,
        "rudder_saturated_fraction": float(np.mean(np.abs(rudder[straight]) >= limit - 0.05))
        if straight.any() else None,
        "rudder_rate_limited_fraction": result.controller_rate_limited_fraction,
        "teef": float(np.mean(f_err)),
        "teef_units": "rad/s^2",
        "teer": float(np.mean(r_err)),
        "teer_units": "deg/s",
        "rudder_rms_deg": float(np.sqrt(np.mean(rudder ** 2))),
        "waypoints_reached": result.waypoints_reached,
        "waypoints_total": len(wps) - 1,
        "finished": result.finished,
        "sim_time_s": duration,
        "wall_time_s": result.wall_time_s,
        "real_time_factor": duration / result.wall_time_s if result.wall_time_s > 0 else None,
    }
    out["track"] = track_m
    out["overshoot_metric"] = "planned track" if g.track == "planned" else "active leg"
    return out

