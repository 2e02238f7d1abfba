"""Track-control scoring of a run: deviation from the planned track, and the polyline view.

All from the sailed positions and the geometry, not from the controller's own outputs, so
the same numbers score every variant (planned or polyline guidance, backstepping or ILOS).
The planned track is rebuilt from the run's waypoints and controller configuration with the
planner the controller uses (autopilot.guidance.planner.plan_track), so a polyline variant
is measured against the track the planned default would have sailed.

Definitions (docs/results.md, "Mission set"):
- progress s and deviation d: the nearest point of the planned track, followed along the
  run (d > 0 right of the track);
- mission time: from the start until the final waypoint is passed (below); everything
  else is over the mission time;
- turns: samples whose s lies in a planned turn (from its first to its last curvature);
  `turn_dev_max_m` is the largest |d| there; `turn_dev_settled_max_m` the largest after
  the start-up (the first STARTUP_S, as for the straights): a mission whose first turn
  begins at its start sails that turn with the observer and the crab angle still settling;

- straights: the other samples, after the start-up (the first STARTUP_S, scored as
  `startup_dev_max_m`) and from the first time |d| < acquire_m; `straight_xte_rms_m`,
  `straight_xte_max_m`;
- overshoot (the paper's metric, beyond the polyline): after passing inner waypoint i and
  until passing waypoint i + 1 or reaching the planned wheel-over of the next turn (the
  next corner's own cut is not this turn's overshoot), the largest excursion beyond the
  new leg on the outside of the turn (0 if none);
- corner cut: the distance from inner waypoint i to the sailed path at its closest (between
  passing waypoints i - 1 and i + 1), positive when that point is inside the corner;
- rudder at its limit: fraction of the mission time with |rudder| >= limit - 0.05 deg;
- turn re-plans of the rudder reserve (docs/controller.md): how many turns were re-planned
  gentler during the run (`turn_replans`) and the largest scale of their rudders
  (`turn_replan_max_scale`, 1 when none); the scored track is the re-planned one;
- waypoints passed: inner waypoints on crossing their bisector line, the final one on
  crossing its normal line, each after the previous and, for a controller on the planned
  track, near the waypoint's own progress on it (`passing_indices`); `passed_in_order`
  also asks that the controller reported every one, one at a time.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from autopilot.control.path_controller import PlannedTrack, planned_track, replay_replans
from autopilot.types import Waypoint
from hil.track import RunResult

LIMIT_MARGIN_DEG = 0.05
# The generated missions (and the paper's) start the ship along its first leg without the
# crab angle the current asks for: it drifts off while the heading loop turns it (tens of
# metres in a 1 m/s cross current). That start-up is scored on its own, not as a straight.
STARTUP_S = 180.0
# A waypoint's line counts as crossed only from this far before its arc length on the
# planned track (passing_indices): about a ship length beyond the largest progress error.
PASS_SLACK_M = 200.0


def planned_track_of(result: RunResult) -> PlannedTrack:
    """The planned track of the run's waypoints and controller configuration.

    With the rudder reserve's re-plans (guidance.turn_reserve) the track the controller
    sailed: its plan at the start with each logged re-plan applied in order.
    """
    wps = [Waypoint(n, e) for n, e in result.scenario.waypoints]
    if result.turn_replans:
        heading, assist = result.turn_replan_start
        return replay_replans(result.controller, wps, result.turn_replans, heading, assist)
    return planned_track(result.controller, wps)


def progress(track: PlannedTrack, north_m: np.ndarray, east_m: np.ndarray,
             every: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """(s, d) of every sample: followed sequentially every `every` samples, then refined."""
    n = len(north_m)
    coarse = np.arange(0, n, every)
    s_c = np.empty(len(coarse))
    s = 0.0
    for j, i in enumerate(coarse):
        s = track.locate(float(north_m[i]), float(east_m[i]), s).s_m
        s_c[j] = s
    hints = np.interp(np.arange(n), coarse, s_c)
    d = track.project_many(north_m, east_m, hints, iterations=3)
    # the refined s of each sample: its hint moved by the along-track offset
    return np.maximum.accumulate(hints), d


def passing_indices(wps: tuple[tuple[float, float], ...], north_m: np.ndarray,
                    east_m: np.ndarray, s_m: np.ndarray | None = None,
                    waypoint_s_m: tuple[float, ...] | None = None) -> list[int | None]:
    """First sample past each waypoint 1 .. last, in order (None: never passed).

    Inner waypoint i is passed on crossing its bisector line (normal to the mean of the two
    leg directions; for a reversal, the normal of the incoming leg), the final waypoint on
    crossing its normal line; each is looked for only after the previous one was passed.
    With the samples' progress along the planned track (s_m) and the waypoints' own
    (waypoint_s_m), a crossing counts only within PASS_SLACK_M before the waypoint's s:
    the lines are infinite, and a turn that overshoots its legs (a short leg, a 150 deg
    turn) can sail across a later waypoint's line kilometres from it, long before it.
    """
    out: list[int | None] = []
    start = 0
    for i in range(1, len(wps)):
        u_in = np.subtract(wps[i], wps[i - 1])
        u_in = u_in / np.hypot(*u_in)
        normal = u_in
        if i < len(wps) - 1:
            u_out = np.subtract(wps[i + 1], wps[i])
            mean = u_in + u_out / np.hypot(*u_out)
            if np.hypot(*mean) > 1e-6:
                normal = mean
        ahead = (north_m[start:] - wps[i][0]) * normal[0] + (east_m[start:] - wps[i][1]) * normal[1]
        crossed = ahead >= 0.0
        if s_m is not None and waypoint_s_m is not None:
            crossed &= s_m[start:] >= waypoint_s_m[i] - PASS_SLACK_M
        hit = np.flatnonzero(crossed)
        if not len(hit):
            out.extend([None] * (len(wps) - i))
            break
        start += int(hit[0])
        out.append(start)
    return out


def _leg_cross(a: tuple[float, float], b: tuple[float, float], n: np.ndarray,
               e: np.ndarray) -> np.ndarray:
    th = math.atan2(b[1] - a[1], b[0] - a[0])
    return -(n - a[0]) * math.sin(th) + (e - a[1]) * math.cos(th)


def track_score(result: RunResult, acquire_m: float | None = None) -> dict[str, Any]:
    """Track metrics of one run (module doc); keys are flat, units in the names."""
    return track_scoring(result, acquire_m)[0]


def track_scoring(result: RunResult, acquire_m: float | None = None
                  ) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """(track metrics, mask of the samples scored as straights, deviation d of every sample)."""
    tr = result.track
    sc = result.scenario
    acquire = sc.scoring.acquire_m if acquire_m is None else acquire_m
    track = planned_track_of(result)
    t, north, east = tr["t_s"], tr["north_m"], tr["east_m"]
    s, d = progress(track, north, east)
    wps = sc.waypoints
    # a ship on the planned track passes a waypoint near the waypoint's progress on it; a
    # polyline variant's progress along a track it does not sail means nothing: lines alone
    if result.controller.guidance.track == "planned":
        pass_idx = passing_indices(wps, north, east, s, track.waypoint_s)
    else:
        pass_idx = passing_indices(wps, north, east)
    passed = 0
    for k in pass_idx:
        if k is None:
            break
        passed += 1
    end = pass_idx[-1] if pass_idx and pass_idx[-1] is not None else len(t) - 1
    mission = np.arange(len(t)) <= end
    in_turn = np.zeros(len(t), dtype=bool)
    turn_devs = []
    for turn in track.turns:
        sel = mission & (s >= turn.start_s_m) & (s <= turn.end_s_m)
        in_turn |= sel
        if sel.any():
            turn_devs.append({"waypoint": turn.index, "turn_deg": math.degrees(turn.turn_rad),
                              "radius_m": turn.radius_m, "fitted": turn.fitted,
                              "dev_max_m": float(np.abs(d[sel]).max())})
    settled = t - t[0] >= STARTUP_S
    acq = np.flatnonzero((np.abs(d) < acquire) & settled)
    straight = mission & ~in_turn & (np.arange(len(t)) >= (acq[0] if len(acq) else len(t)))
    startup = mission & ~settled
    overshoot, cuts = [], []
    for i in range(1, len(wps) - 1):
        a = pass_idx[i - 1]
        b = pass_idx[i] if pass_idx[i] is not None else len(t) - 1
        turn = math.atan2(wps[i + 1][1] - wps[i][1], wps[i + 1][0] - wps[i][0]) - math.atan2(
            wps[i][1] - wps[i - 1][1], wps[i][0] - wps[i - 1][0])
        sign = 1.0 if (turn + math.pi) % (2 * math.pi) - math.pi >= 0.0 else -1.0
        if a is not None:
            # the leg ends where the next turn begins (its wheel-over on the planned track),
            # so the next corner's own cut is not counted as this turn's overshoot
            stop = b
            nxt = next((tt for tt in track.turns if tt.index == i + 1), None)
            if nxt is not None:
                later = np.flatnonzero(s[a:b + 1] >= nxt.start_s_m)
                stop = a + int(later[0]) if len(later) else b
            outside = -sign * _leg_cross(wps[i], wps[i + 1], north[a:stop + 1], east[a:stop + 1])
            overshoot.append(float(max(0.0, outside.max())))
        lo = pass_idx[i - 2] if i >= 2 and pass_idx[i - 2] is not None else 0
        hi = b
        if hi > lo:
            dn, de = north[lo:hi + 1] - wps[i][0], east[lo:hi + 1] - wps[i][1]
            dist = np.hypot(dn, de)
            j = int(np.argmin(dist))
            u_in = np.array([wps[i][0] - wps[i - 1][0], wps[i][1] - wps[i - 1][1]])
            u_out = np.array([wps[i + 1][0] - wps[i][0], wps[i + 1][1] - wps[i][1]])
            inside = u_out / np.hypot(*u_out) - u_in / np.hypot(*u_in)   # points into the corner
            cuts.append(float(math.copysign(dist[j], dn[j] * inside[0] + de[j] * inside[1])))
    rudder = tr["rudder_deg"][mission]
    limit = result.controller.rudder.angle_max_deg
    idx = tr["active_index"].astype(int)
    steps = np.diff(idx)
    in_order = (passed == len(wps) - 1 and result.waypoints_reached == len(wps) - 1
                and bool(np.all((steps == 0) | (steps == 1))))
    on_straight = d[straight]
    return ({
        "turn_dev_max_m": max((x["dev_max_m"] for x in turn_devs), default=0.0),
        "turn_dev_settled_max_m": float(np.abs(d[in_turn & settled]).max())
        if (in_turn & settled).any() else 0.0,
        "turn_dev_per_turn": turn_devs,
        "track_dev_max_m": float(np.abs(d[mission]).max()) if mission.any() else None,
        "startup_dev_max_m": float(np.abs(d[startup]).max()) if startup.any() else None,
        "straight_xte_rms_m": float(np.sqrt(np.mean(on_straight ** 2))) if on_straight.size else None,
        "straight_xte_max_m": float(np.abs(on_straight).max()) if on_straight.size else None,
        "polyline_overshoot_max_m": max(overshoot, default=0.0),
        "polyline_overshoot_per_turn": overshoot,
        "corner_cut_max_m": max(cuts, default=0.0),
        "corner_cut_per_turn": cuts,
        "rudder_at_limit_fraction": float(np.mean(np.abs(rudder) >= limit - LIMIT_MARGIN_DEG))
        if rudder.size else None,
        "mission_rudder_rms_deg": float(np.sqrt(np.mean(rudder ** 2))) if rudder.size else None,
        "waypoints_passed": passed,
        "passed_in_order": in_order,
        "mission_time_s": float(t[end] - t[0]) if passed == len(wps) - 1 else None,
        "planned_turns_not_fitted": sum(1 for tt in track.turns if not tt.fitted),
        "turn_replans": len(result.turn_replans),
        "turn_replan_max_scale": max((rp.scale for rp in result.turn_replans), default=1.0),
    }, straight, d)
