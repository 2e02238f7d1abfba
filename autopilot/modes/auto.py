"""AUTO: fly the stored mission from its current item with the path controller.

The mission is cut into a *segment*: the NAV_WAYPOINTs from the current item up to
the end or to the first NAV_RETURN_TO_LAUNCH (which adds home as the last point).
DO_CHANGE_SPEED items apply when the waypoint after them becomes active. Items the
boat does not understand are skipped with a STATUSTEXT. The path given to the
controller starts at the boat's position (index 0), so path index i >= 1 maps to a
mission seq through `Segment.seqs`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from autopilot.control.presets import HEAVY_WEATHER
from autopilot.geo import LocalFrame
from autopilot.mission import (CMD_DO_CHANGE_SPEED, CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_WAYPOINT,
                               MissionItem)
from autopilot.modes.base import AUTO, HOLD, SEV_INFO, SEV_NOTICE, SEV_WARNING, Mode
from autopilot.types import NavState, RudderCommand, Waypoint


@dataclass
class Segment:
    """Waypoints to steer through and, per waypoint, its mission seq and preceding DO items."""

    waypoints: list[Waypoint] = field(default_factory=list)
    seqs: list[int] = field(default_factory=list)
    do_items: list[list[int]] = field(default_factory=list)   # seqs of DO items before each wp
    merged: list[list[int]] = field(default_factory=list)     # repeats of each wp, reached with it
    skipped: list[int] = field(default_factory=list)

    def append(self, wp: Waypoint, seq: int, pending: list[int]) -> None:
        if self.waypoints and math.hypot(wp.north_m - self.waypoints[-1].north_m,
                                         wp.east_m - self.waypoints[-1].east_m) < MIN_LEG_M:
            self.merged[-1].append(seq)         # a zero-length leg: reached with the previous
            self.do_items[-1].extend(pending)
            return
        self.waypoints.append(wp)
        self.seqs.append(seq)
        self.do_items.append(pending)
        self.merged.append([])

    def pop_front(self) -> tuple[int, list[int], list[int]]:
        self.waypoints.pop(0)
        return self.seqs.pop(0), self.merged.pop(0), self.do_items.pop(0)


MIN_LEG_M = 1.0     # shorter legs are degenerate for the guidance (Path refuses them)


# The rudder-at-its-stop advisory (Auto._watch_stop): at the limit within STOP_MARGIN_DEG
# (hil/track_metrics.py's margin) for more than STOP_ADVISE_S and more than the mission
# set's 2 % target of the time in AUTO (docs/results.md, issue 12's target). Swept with
# tools/stop_advisory.py --rule (docs/controller.md): 30 s would save more harder-sea
# missions but warns at the first turn of 4 of 50 paper-sea missions (seed 2)
STOP_MARGIN_DEG = 0.05
STOP_ADVISE_S = 60.0
STOP_ADVISE_FRACTION = 0.02


@dataclass
class StopWatch:
    """The advisory's rule, step by step: the time followed and the time with the rudder at
    its angle limit (within STOP_MARGIN_DEG). AUTO's, and tools/stop_advisory.py's on the
    lockstep runs, so that both fire at the same step."""

    advise_s: float = STOP_ADVISE_S
    fraction: float = STOP_ADVISE_FRACTION
    elapsed_s: float = 0.0
    stop_s: float = 0.0

    def step(self, dt: float, rudder_rad: float, angle_max_deg: float) -> bool:
        """Count dt [s] with the rudder applied over it; True while the rule holds."""
        self.elapsed_s += dt
        if abs(rudder_rad) >= math.radians(angle_max_deg - STOP_MARGIN_DEG):
            self.stop_s += dt
        return self.stop_s > self.advise_s and self.stop_s > self.fraction * self.elapsed_s


def _inside(wp: Waypoint, nav: NavState) -> bool:
    """The boat is on wp (< MIN_LEG_M) or inside its own acceptance circle."""
    d = math.hypot(wp.north_m - nav.north_m, wp.east_m - nav.east_m)
    return d < MIN_LEG_M or (wp.acceptance_m is not None and d <= wp.acceptance_m)


def build_segment(items: tuple[MissionItem, ...], start_seq: int, frame: LocalFrame,
                  home_local: tuple[float, float] | None) -> Segment:
    """Cut the mission into the segment that starts at start_seq (see module doc)."""
    seg = Segment()
    pending: list[int] = []
    for seq in range(max(start_seq, 1), len(items)):
        item = items[seq]
        if item.command == CMD_NAV_WAYPOINT:
            n, e = frame.to_local(item.lat_deg, item.lon_deg)
            acc = item.param2 if math.isfinite(item.param2) and item.param2 > 0.0 else None
            seg.append(Waypoint(n, e, acc), seq, pending)
            pending = []
        elif item.command == CMD_NAV_RETURN_TO_LAUNCH:
            if home_local is not None:
                seg.append(Waypoint(home_local[0], home_local[1], None), seq, pending)
            else:
                seg.skipped.append(seq)
            break
        elif item.command == CMD_DO_CHANGE_SPEED:
            pending.append(seq)
        else:
            seg.skipped.append(seq)
    return seg


def warning_texts(warnings, seqs: list[int], offset: int) -> list[str]:
    """STATUSTEXTs of the planned track's warnings; path index i is seqs[i - offset]."""
    out = []
    for w in warnings:
        i = w.index - offset
        out.append(w.text(f"WP{seqs[i]}" if 0 <= i < len(seqs) else None))
    return out


def upload_warnings(ctx, items: tuple[MissionItem, ...], nav: NavState | None) -> list[str]:
    """What AUTO would warn about this mission's turns, said at upload (STATUSTEXTs).

    The path starts at the boat (or, without a position, at the first waypoint), as AUTO's.
    """
    if ctx.frame is None:
        return []
    seg = build_segment(items, 1, ctx.frame, ctx.home_local())
    start = [Waypoint(nav.north_m, nav.east_m)] if nav is not None else []
    path = start + seg.waypoints
    if len(path) < 2:
        return []
    try:
        warnings = ctx.controller.check_path(path)
    except ValueError:            # a repeated point: AUTO drops it at entry
        return []
    return warning_texts(warnings, seg.seqs, len(start))


class Auto(Mode):
    """The mission with the paper's guidance and ADRC (through PathController)."""

    number, name = AUTO, "AUTO"

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self._seg = Segment()
        self._active = 1
        self._replans_said = 0          # the controller's rudder-reserve re-plans told so far
        self._replans_seen: object = None   # ... of this list (the controller's)
        self._stop = StopWatch()        # time in AUTO on this path, and at the stop [s, control clock]
        self._stop_said = False

    def enter(self, nav: NavState | None) -> bool:
        ctx = self.ctx
        if nav is None or ctx.frame is None:
            self.refusal = "AUTO: no position"
            return False
        if ctx.mission.total == 0:
            self.refusal = "AUTO: no mission"
            return False
        if ctx.mission_complete:              # a finished mission starts again from item 1
            ctx.mission.set_current(1)
            ctx.mission_complete = False
        seg = build_segment(ctx.mission.items, ctx.mission.current_seq, ctx.frame, ctx.home_local())
        if not seg.waypoints:
            self.refusal = "AUTO: no waypoint from current item"
            return False
        for seq in seg.skipped:
            ctx.text(SEV_WARNING, f"Skipping unsupported mission item {seq}")
        # the boat may sit on the first waypoint (e.g. resumed after a restart there), or
        # inside its own acceptance circle: reached now; the path then starts at it
        start: Waypoint | None = None
        while seg.waypoints and _inside(seg.waypoints[0], nav):
            start = seg.waypoints[0]
            seq, merged, _do = seg.pop_front()
            for s in [seq] + merged:
                ctx.reached(s)
            if seg.seqs:
                ctx.mission.set_current(seg.seqs[0])
        if not seg.waypoints:
            ctx.mission_complete = True
            self.refusal = "AUTO: mission already complete"
            return False
        self._seg = seg
        if start is None or math.hypot(start.north_m - seg.waypoints[0].north_m,
                                       start.east_m - seg.waypoints[0].east_m) < MIN_LEG_M:
            start = Waypoint(nav.north_m, nav.east_m)
            heading = nav.heading_rad    # a planned track turns from it onto the first leg
        else:
            heading = None               # the first leg runs from the waypoint reached
        path = [Waypoint(start.north_m, start.east_m)] + seg.waypoints
        warnings = ctx.controller.set_path(path, active_index=1, start_heading_rad=heading)
        self._stop = StopWatch()
        self._stop_said = False
        for text in warning_texts(warnings or (), seg.seqs, 1):
            ctx.text(SEV_WARNING, text)
        ctx.controller.reset(nav, ctx.rudder_applied_rad)
        self._activate(1)
        return True

    def _activate(self, index: int) -> None:
        ctx = self.ctx
        self._active = index
        i = index - 1
        if not 0 <= i < len(self._seg.seqs):
            return
        for do_seq in self._seg.do_items[i]:
            item = ctx.mission.items[do_seq]
            if math.isfinite(item.param2) and item.param2 > 0.0:
                ctx.target_speed_mps = item.param2
                ctx.text(SEV_INFO, f"Target speed {item.param2:.1f} m/s")
        ctx.mission.set_current(self._seg.seqs[i])

    def update(self, nav: NavState | None, now_s: float, dt: float) -> RudderCommand:
        ctx = self.ctx
        assert nav is not None
        out = ctx.controller.update(nav, ctx.rudder_applied_rad, dt)
        ctx.last_output = out
        self._say_replans()
        self._watch_stop(dt)
        for index in out.reached:
            if 1 <= index <= len(self._seg.seqs):
                seq = self._seg.seqs[index - 1]
                for s in [seq] + self._seg.merged[index - 1]:
                    ctx.reached(s)
                ctx.text(SEV_INFO, f"Reached waypoint #{seq}")
        if out.finished:
            ctx.mission_complete = True
            ctx.text(SEV_INFO, "Mission complete")
            ctx.request_mode(HOLD)
        elif out.active_index != self._active:
            self._activate(out.active_index)
        return RudderCommand(angle_rad=out.rudder_cmd_rad, stamp_s=now_s)

    def _say_replans(self) -> None:
        """A STATUSTEXT for each turn the rudder reserve re-planned (the track the ground
        station's user drew is sailed wider there: say where and how much, as a track
        control system announces a changed track)."""
        replans = getattr(self.ctx.controller, "replans", ())
        if replans is not self._replans_seen:
            # a new list: the controller planned its track again (a new path, or a PARAM_SET
            # that reconfigured it: PathController._plan starts the re-plans afresh)
            self._replans_seen, self._replans_said = replans, 0
        while self._replans_said < len(replans):
            rp = replans[self._replans_said]
            self._replans_said += 1
            i = rp.index - 1
            seq = self._seg.seqs[i] if 0 <= i < len(self._seg.seqs) else rp.index
            self.ctx.text(SEV_NOTICE, f"Turn #{seq} widened R{rp.before_radius_m:.0f}->"
                                      f"{rp.radius_m:.0f}m: rudder reserve")

    def _watch_stop(self, dt: float) -> None:
        """Say once per path when the rudder has sat at its angle limit for more than
        STOP_ADVISE_S and STOP_ADVISE_FRACTION of the time in AUTO. With the default's
        planned track and rudder reserve that is the sea beyond what the preset keeps off
        the stop (docs/results.md "Mission set": the default in the harder sea), and AUTO
        names the two parameters that make the `heavy_weather` preset of it, to set at once
        (a PARAM_SET of them keeps the track sailed so far: PathController.reconfigure).
        Otherwise (already heavy_weather, the polyline or the paper's preset, the reserve
        off) it says the fact alone: those parameters are not the answer there."""
        cfg = getattr(self.ctx.controller, "cfg", None)
        rudder = getattr(cfg, "rudder", None)
        if not dt > 0.0 or rudder is None:
            return
        held = self._stop.step(dt, self.ctx.rudder_applied_rad, rudder.angle_max_deg)
        if self._stop_said or not held:
            return
        self._stop_said = True
        share = f"Rudder at its stop {100.0 * self._stop.stop_s / self._stop.elapsed_s:.1f}% of AUTO"
        g, heavy = getattr(cfg, "guidance", None), HEAVY_WEATHER["guidance"]
        if not (g is not None and g.track == "planned" and g.turn_reserve
                and (g.prediction_steps != heavy["prediction_steps"]
                     or g.turn_reserve_turn_factor < heavy["turn_reserve_turn_factor"])):
            self.ctx.text(SEV_WARNING, share)
            return
        self.ctx.text(SEV_WARNING, f"{share}: heavy sea")
        # to set at once: set the moment it is said, the harder set's missions end within
        # 2 % on 41 of 50 instead of 36 (seed 2: 47 instead of 41), none pushed above
        # (docs/controller.md "Rudder reserve"). They make the mission longer: the
        # operator decides, unless AUTO_HEAVY 1 lets the vehicle set them itself.
        advice = f"GUID_PRED_N {heavy['prediction_steps']}, GUID_TRN_RSVF {heavy['turn_reserve_turn_factor']:g}"
        if self.ctx.config.heavy_sea == "set":        # AUTO_HEAVY 1: the vehicle sets them
            self.ctx.set_params((("GUID_PRED_N", float(heavy["prediction_steps"])),
                                 ("GUID_TRN_RSVF", float(heavy["turn_reserve_turn_factor"]))))
            self.ctx.text(SEV_WARNING, f"AUTO_HEAVY: {advice} set")
        else:
            self.ctx.text(SEV_WARNING, f"Set {advice}")

    @property
    def active_seq(self) -> int | None:
        i = self._active - 1
        return self._seg.seqs[i] if 0 <= i < len(self._seg.seqs) else None
