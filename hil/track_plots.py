"""report.png's planned-track parts: the planned track on the path panel, a zoom per turn.

hil.report lays out its six panels with `report_figure` (which adds a row of turn zooms
below them) and calls `draw_track_panels` to fill the track parts.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil.track import RunResult
from hil.track_metrics import planned_track_of, progress

MAX_ZOOMS = 8          # turn zooms in one row (the first ones; the table has them all)
ZOOM_GAIN = 10.0       # the zooms also draw the deviation from the planned track magnified


def report_figure(result: RunResult) -> tuple[Any, np.ndarray, Any]:
    """A figure with the 3 x 2 panels of hil.report and, below them, a row for turn zooms.

    Returns:
        (figure, 3 x 2 array of axes, the zoom row's grid cell or None without turns).
    """
    import matplotlib.pyplot as plt

    n_turns = min(len(planned_track_of(result).turns), MAX_ZOOMS)
    rows = 4 if n_turns else 3
    fig = plt.figure(figsize=(13, 11 + (3.4 if n_turns else 0.0)))
    gs = fig.add_gridspec(rows, 2, height_ratios=[1.0, 1.0, 1.0] + ([0.95] if n_turns else []))
    ax = np.array([[fig.add_subplot(gs[i, j]) for j in range(2)] for i in range(3)])
    return fig, ax, (gs[3, :] if n_turns else None)


def draw_track_panels(fig: Any, row: Any, result: RunResult, path_ax: Any, xte_ax: Any,
                      metrics: dict[str, Any]) -> None:
    """Planned track on the path panel, the deviation from it beside the leg's cross-track
    error, and planned vs sailed at each turn in the zoom row."""
    track = planned_track_of(result)
    tr = result.track
    end = track.end_s_m + 500.0
    m = track.s <= end
    path_ax.plot(track.east[m], track.north[m], "g-", lw=1.0, label="planned track")
    path_ax.legend(fontsize=7)
    # equal aspect on the mission's own box (the panel narrows instead of the data spreading)
    wps = np.array(result.scenario.waypoints, dtype=float)
    lo_n, hi_n = min(wps[:, 0].min(), tr["north_m"].min()), max(wps[:, 0].max(), tr["north_m"].max())
    lo_e, hi_e = min(wps[:, 1].min(), tr["east_m"].min()), max(wps[:, 1].max(), tr["east_m"].max())
    pad = 0.05 * max(hi_n - lo_n, hi_e - lo_e, 1.0)
    path_ax.set_xlim(lo_e - pad, hi_e + pad)
    path_ax.set_ylim(lo_n - pad, hi_n + pad)
    path_ax.set_aspect("equal", adjustable="box")
    s, d = progress(track, tr["north_m"], tr["east_m"])
    xte_ax.plot(tr["t_s"], d, "g", lw=0.8, label="from the planned track")
    xte_ax.legend(fontsize=7)
    if row is None:
        return
    turns = track.turns[:MAX_ZOOMS]
    sub = row.subgridspec(1, len(turns))
    per_turn = {x["waypoint"]: x["dev_max_m"] for x in metrics.get("track", {}).get("turn_dev_per_turn", [])}
    for k, turn in enumerate(turns):
        a = fig.add_subplot(sub[0, k])
        margin = 300.0
        sel_t = (track.s >= turn.start_s_m - margin) & (track.s <= turn.end_s_m + margin)
        sel_s = (s >= turn.start_s_m - margin) & (s <= turn.end_s_m + margin)
        a.plot(track.east[sel_t], track.north[sel_t], "g-", lw=1.0)
        a.plot(tr["east_m"][sel_s], tr["north_m"][sel_s], "b-", lw=0.9, label="sailed")
        # a deviation of 10 m is invisible on a 2 km turn: the sailed path with its
        # deviation from the planned track magnified, about the track
        th = np.interp(s[sel_s], track.s, track.theta)
        base_n, base_e = np.interp(s[sel_s], track.s, track.north), np.interp(s[sel_s], track.s, track.east)
        a.plot(base_e + ZOOM_GAIN * d[sel_s] * np.cos(th), base_n - ZOOM_GAIN * d[sel_s] * np.sin(th),
               "m--", lw=0.7, label=f"deviation x{ZOOM_GAIN:.0f}")
        if k == 0:
            a.legend(fontsize=5, loc="lower right")
        if 0 < turn.index < len(result.scenario.waypoints):
            wn, we = result.scenario.waypoints[turn.index]
            a.plot(we, wn, "ko", ms=3)
        a.set_aspect("equal", "datalim")
        a.tick_params(labelsize=6)
        dev = per_turn.get(turn.index)
        a.set_title(f"WP{turn.index} {math.degrees(turn.turn_rad):+.0f} deg R {turn.radius_m:.0f} m"
                    + ("" if turn.fitted else " (overshoot)")
                    + ("" if dev is None else f"\nmax dev {dev:.1f} m"), fontsize=7)
