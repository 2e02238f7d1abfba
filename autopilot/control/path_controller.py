"""The path-following controller the boat runs: guidance + heading control + mission legs.

This facade is what the autopilot process, the lockstep runner and the SITL runner all
call: the same code everywhere, with time passed in as `dt`.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Literal, Sequence

from autopilot.configio import ConfigError, deep_merge, from_mapping
from autopilot.control.heading import AdrcHeadingController, HeadingOutput, PidHeadingController
from autopilot.control.params import HeadingParams
from autopilot.control.presets import PRESETS
from autopilot.guidance.backstepping import BacksteppingGuidance, GuidanceOutput
from autopilot.guidance.frozen import fast_init
from autopilot.guidance.ilos import IlosGuidance
from autopilot.guidance.params import GuidanceParams
from autopilot.guidance.path import Path, passed_waypoint
from autopilot.guidance.planner import plan_track
from autopilot.guidance.prediction import PredictionInput
from autopilot.guidance.track import PlannedTrack, TrackWarning
from autopilot.guidance.track_guidance import make_track_guidance
from autopilot.guidance.turn_reserve import ReserveEstimate, in_turn_rad, turn_scale, turn_taken_rad
from autopilot.guidance.turns import TurnDesign
from autopilot.types import NavState, ServoLimits, Waypoint
from autopilot.units import wrap_pi

log = logging.getLogger(__name__)

TURN_REPLAN_LOG = "turn re-plan: "
RESERVE_HOLD_M = 100.0       # a re-planned turn starts at least this far ahead of the ship
REPLAN_STEP = 1.05           # a re-check re-plans a turn only for a scale this much larger


@dataclass(frozen=True)
class ControllerConfig:
    """YAML section `controller:`; `preset` names the base values the other keys override."""

    preset: Literal["paper", "default", "heavy_weather", "none"] = "default"
    sample_s: float = 0.1                        # controller period the gains were tuned for
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    heading: HeadingParams = field(default_factory=HeadingParams)
    rudder: ServoLimits = field(default_factory=ServoLimits)

    def __post_init__(self) -> None:
        if not 0.0 < self.sample_s <= 2.0:
            raise ConfigError(f"sample_s={self.sample_s}: expected (0, 2]")


def controller_config(data: dict[str, Any] | None = None, where: str = "controller") -> ControllerConfig:
    """Build a ControllerConfig from a `controller:` mapping, laying it over its preset.

    Raises:
        ConfigError: unknown preset, unknown key, or a value out of range.
    """
    data = dict(data or {})
    preset = data.get("preset", "default")
    if not isinstance(preset, str) or (preset != "none" and preset not in PRESETS):
        raise ConfigError(f"{where}.preset: {preset!r} is not one of {sorted(PRESETS) + ['none']}")
    merged = deep_merge(PRESETS.get(preset, {}), data)
    merged["preset"] = preset
    return from_mapping(ControllerConfig, merged, where)


def _path(cfg: ControllerConfig, waypoints: Sequence[Waypoint]) -> Path:
    g = cfg.guidance
    return Path(waypoints, g.acceptance_radius_m, g.wheel_over_turn_radius_m)


def _plan_inputs(cfg: ControllerConfig) -> tuple[Any, ...]:
    """What the path and the planned track are made from (PathController.reconfigure)."""
    g = cfg.guidance
    return g.track, g.acceptance_radius_m, g.wheel_over_turn_radius_m, turn_design(cfg)


def _reserve_params(cfg: ControllerConfig) -> tuple[Any, ...]:
    g = cfg.guidance
    return tuple(getattr(g, f.name) for f in dataclasses.fields(g) if f.name.startswith("turn_reserve"))


def acceptance_radii_m(cfg: ControllerConfig, waypoints: Sequence[Waypoint]) -> tuple[float, ...]:
    """The circle of acceptance of each waypoint [m], as PathController sizes them.

    A waypoint's own `acceptance_m`, else the wheel-over distance of its turn when
    `guidance.wheel_over_turn_radius_m` > 0, never less than `guidance.acceptance_radius_m`
    (docs/controller.md). Index i is waypoint i; index 0 (the path start) is never reached.
    For code outside the controller that must agree with it (hil's scoring of straights).

    Raises:
        ValueError: fewer than two waypoints or a zero-length leg.
    """
    return _path(cfg, waypoints).radii_m


@fast_init
@dataclass(frozen=True)
class ControlOutput:
    rudder_cmd_rad: float
    psi_d_rad: float
    cross_track_m: float
    leg_angle_rad: float
    sideslip_rad: float
    active_index: int               # waypoint being steered to
    reached: tuple[int, ...]        # waypoints reached during this step
    finished: bool                  # the last waypoint was reached
    wp_dist_m: float
    target_bearing_rad: float
    r_hat_rad_s: float
    f_hat_rad_s2: float
    saturated: bool
    track_error_m: float = 0.0      # planned track: signed distance from it (polyline: y_e)
    track_s_m: float = 0.0          # planned track: arc length of the nearest point
    curvature_per_m: float = 0.0    # planned track: its curvature there


def turn_design(cfg: ControllerConfig) -> TurnDesign:
    """The planner's turn design from the configuration (heading.nomoto_*, guidance.turn_*)."""
    g, h = cfg.guidance, cfg.heading
    return TurnDesign.from_nomoto(h.nomoto_gain_per_s, h.nomoto_time_constant_s,
                                  g.turn_design_speed_mps, math.radians(g.turn_arc_rudder_deg),
                                  math.radians(g.turn_peak_rudder_deg),
                                  math.radians(g.turn_least_arc_rudder_deg),
                                  math.radians(g.turn_least_peak_rudder_deg),
                                  g.wheel_over_turn_radius_m)


def planned_track(cfg: ControllerConfig, waypoints: Sequence[Waypoint],
                  start_heading_rad: float | None = None) -> PlannedTrack:
    """The track PathController plans for these waypoints with configuration cfg.

    For scoring and plots (hil.track_metrics): the same planner, whatever `guidance.track`.
    With `guidance.turn_reserve` the controller re-plans turns as it sails (`PathController.
    track` at the end of a run is the track it sailed); this is the plan at the start.
    """
    return plan_track(waypoints, turn_design(cfg), start_heading_rad)


@dataclass(frozen=True)
class TurnReplan:
    """One turn re-planned for the rudder reserve (diagnostics, logs, scoring)."""

    index: int              # waypoint index of the turn
    scale: float            # every rudder of its design divided by this
    s_m: float              # the ship's arc length on the track when it was decided
    radius_m: float         # the radius it got (after fitting)
    before_radius_m: float  # the radius it had
    taken_deg: float        # the rudder the sea takes toward the turn's side (worst so far)
    std_deg: float          # the waves' spread of the applied rudder


def replan_turn(waypoints: Sequence[Waypoint], base: TurnDesign, track: PlannedTrack,
                designs: dict[int, TurnDesign], index: int, s_m: float,
                start_heading_rad: float | None = None, assist_sign: float = 0.0) -> PlannedTrack | None:
    """`track` with the turn at waypoint `index` re-planned from arc length s_m on (the ship's).

    Every turn already begun at s_m keeps its pieces (fitted ones by their radius); the
    turn at `index` and the ones after are planned with `designs` (the rudder reserve's
    per-turn designs), the turn starting at least RESERVE_HOLD_M ahead of s_m.
    Returns None when that is not possible without changing the track behind s_m.
    """
    behind = [t for t in track.turns if t.start_s_m <= s_m]
    fixed = {t.index: t.radius_m for t in behind if t.index >= 1 and t.fitted}
    new = plan_track(waypoints, base, start_heading_rad, start_assist_sign=assist_sign,
                     designs=designs, fixed_radii=fixed, hold_s_m=s_m + RESERVE_HOLD_M,
                     hold_index=index)
    if len(new.turns) <= len(behind) or any(
            a.index != b.index or abs(a.start_s_m - b.start_s_m) > 1e-6
            or abs(a.end_s_m - b.end_s_m) > 1e-6 for a, b in zip(behind, new.turns)):
        return None
    turn = new.turns[len(behind)]
    if turn.index != index or turn.start_s_m < s_m + RESERVE_HOLD_M - 1e-6:
        return None
    return new


def parse_turn_replans(log_text: str) -> tuple[tuple["TurnReplan", ...], float | None, float]:
    """The re-plans an autopilot log holds (those of its last plan: the same start heading
    and assist sign as the last one), with the start heading and assist sign they need.

    Returns:
        (re-plans in order, start_heading_rad, assist_sign); ((), None, 0.0) without any.
    """
    found: list[dict[str, Any]] = []
    for line in log_text.splitlines():
        _, marker, rest = line.partition(TURN_REPLAN_LOG)
        if not marker:
            continue
        try:
            found.append(json.loads(rest))
        except ValueError:
            continue
    if not found:
        return (), None, 0.0
    fields = {f.name for f in dataclasses.fields(TurnReplan)}
    last = found[-1]
    same = [d for d in found if d.get("start_heading_rad") == last.get("start_heading_rad")
            and d.get("assist_sign") == last.get("assist_sign")]
    return (tuple(TurnReplan(**{k: v for k, v in d.items() if k in fields}) for d in same),
            last.get("start_heading_rad"), float(last.get("assist_sign") or 0.0))


def replay_replans(cfg: ControllerConfig, waypoints: Sequence[Waypoint],
                   replans: Sequence["TurnReplan"], start_heading_rad: float | None = None,
                   assist_sign: float = 0.0) -> PlannedTrack:
    """The track a controller sailed: its plan at the start with its re-plans applied in order.

    For scoring (hil.track_metrics) from the re-plans a run logged (PathController.replans,
    the autopilot's "turn re-plan" log lines in SITL). A re-plan that no longer applies
    (another start) is skipped.
    """
    base = turn_design(cfg)
    track = plan_track(waypoints, base, start_heading_rad, start_assist_sign=assist_sign)
    designs: dict[int, TurnDesign] = {}
    for rp in replans:
        trial = dict(designs)
        trial[rp.index] = base.scaled(rp.scale)
        new = replan_turn(waypoints, base, track, trial, rp.index, rp.s_m, start_heading_rad,
                          assist_sign)
        if new is not None:
            track, designs = new, trial
    return track


class PathController:
    """Guidance (backstepping with Euler prediction, or ILOS) + heading control (ADRC or PID).

    With `guidance.track: planned` the waypoints become a planned track (legs joined by
    turns the ship can sail, autopilot.guidance.planner) and the guidance steers along it
    with the turn fed forward; with `polyline` it steers to the legs and switches at each
    waypoint (the paper's method).

    Args:
        cfg: controller configuration.
    Raises:
        ConfigError: refused configuration (e.g. an unstable observer not forced).
    """

    def __init__(self, cfg: ControllerConfig) -> None:
        self.cfg = cfg
        self._build(cfg)
        self.path: Path | None = None
        self.track: PlannedTrack | None = None
        self.active_index = 1
        self.finished = False
        self._s_m = 0.0
        self._start_heading: float | None = None
        self._last_heading: HeadingOutput | None = None
        # rudder reserve (guidance.turn_reserve): per turn its own design, and the straight's stats
        self._plan_assist = 0.0
        self._turn_designs: dict[int, TurnDesign] = {}
        self._reserve_decided: dict[int, tuple[float, float]] = {}   # index: (scale, next check)
        self._reserve = ReserveEstimate(cfg.guidance.turn_reserve_filter_s,
                                        cfg.guidance.turn_reserve_settle_s)
        self.replans: list[TurnReplan] = []

    @property
    def planned(self) -> bool:
        return self.cfg.guidance.track == "planned"

    def _build(self, cfg: ControllerConfig) -> None:
        g = cfg.guidance
        if g.track == "planned":
            self.guidance = make_track_guidance(g)
        else:
            self.guidance = BacksteppingGuidance(g) if g.law == "backstepping" else IlosGuidance(g)
        turn_design(cfg)       # refuses a bad turn design before anything changes
        h = cfg.heading
        ctl = AdrcHeadingController if h.law == "adrc" else PidHeadingController
        self.heading = ctl(h, cfg.rudder, cfg.sample_s)

    def reconfigure(self, cfg: ControllerConfig, nav: NavState | None = None,
                    rudder_rad: float = 0.0) -> None:
        """Apply a new configuration to the running controller (PARAM_SET).

        The path and active leg are kept; guidance and heading objects are rebuilt and,
        when nav is given, re-seeded bumplessly from it. The planned track is kept as it
        is, the rudder reserve's re-plans included, when nothing it is planned from changed
        (`_plan_inputs`: e.g. GUID_PRED_N, the heading gains or the reserve's own
        parameters, whose changes then apply to the turns still ahead); otherwise it is
        planned again from the waypoints and the re-plans start afresh.
        """
        old = self.cfg
        self._build(cfg)   # raises ConfigError before anything changes if refused
        self.cfg = cfg
        if self.path is not None and _plan_inputs(cfg) == _plan_inputs(old):
            # Measured (tools/stop_advisory.py): re-planning the whole track mid-mission
            # drops every earlier re-plan and meets the ship with a new track mid-turn.
            if _reserve_params(cfg) != _reserve_params(old):
                # turns already decided are checked again at once with the new parameters
                # (not those sailed as they are: too close, or a re-plan refused)
                now = self._reserve.weight_s
                self._reserve_decided = {i: (scale, check if math.isinf(check) else min(check, now))
                                         for i, (scale, check) in self._reserve_decided.items()}
        elif self.path is not None:     # circles of acceptance and turns depend on it
            self.path = self._make_path(self.path.waypoints)
            self._plan(self._start_heading)
            if self.track is not None:  # the ship's place on the new track, near the old one
                self._s_m = self.track.waypoint_s[self.active_index - 1]
                if nav is not None:
                    self._s_m = self.track.locate(nav.north_m, nav.east_m, self._s_m, 2000.0,
                                                  4000.0).s_m
        if nav is not None:
            self.reset(nav, rudder_rad)

    def set_path(self, waypoints: Sequence[Waypoint], active_index: int = 1,
                 start_heading_rad: float | None = None) -> tuple[TrackWarning, ...]:
        """Follow `waypoints`, steering first to waypoint `active_index`.

        Args:
            waypoints: the path; the first is where it starts (usually the ship's position).
            active_index: the waypoint steered to first (>= 1).
            start_heading_rad: planned track only: the ship's heading at the start; the
                track then begins with a turn onto the line to the first waypoint.
        Returns:
            Planned track: the turns that do not fit their legs (say them to the operator).
        Raises:
            ValueError: fewer than two waypoints or a repeated waypoint.
        """
        self.path = self._make_path(waypoints)
        self.active_index = max(1, min(active_index, self.path.last_index))
        self.finished = False
        self._start_heading = start_heading_rad
        self._plan(start_heading_rad)
        self._s_m = self.track.waypoint_s[self.active_index - 1] if self.track is not None else 0.0
        return self.track.warnings if self.track is not None else ()

    def _plan(self, start_heading_rad: float | None) -> None:
        assert self.path is not None
        self._plan_assist = self._assist_sign()
        self._turn_designs = {}
        self._reserve_decided = {}
        self.replans = []
        self.track = (plan_track(self.path.waypoints, turn_design(self.cfg), start_heading_rad,
                                 start_assist_sign=self._plan_assist) if self.planned else None)

    def _turn_reserve_step(self, nav_heading_rad: float, rudder_applied_rad: float, dt: float) -> None:
        """Follow the reserve; lead_m before the next turn, re-plan it if the sea leaves too little.

        docs/controller.md, "Rudder reserve". First lead_m before the turn's start, after
        `turn_reserve_settle_s` of following; then every `turn_reserve_recheck_s` again,
        re-planned when the scale has grown by REPLAN_STEP, until the turn starts less than
        RESERVE_HOLD_M ahead (a turn that close at its first decision is sailed as planned).
        The track behind the ship is kept exactly.
        """
        assert self.track is not None and self.path is not None
        g = self.cfg.guidance
        est = self._reserve
        last = self._last_heading
        if last is not None:
            est.update(nav_heading_rad, -last.f_hat_rad_s2 / self.cfg.heading.b0_per_s2,
                       rudder_applied_rad, dt)
        s = self._s_m
        nxt = next((t for t in self.track.turns if t.index >= 1 and t.start_s_m > s), None)
        if (nxt is None or est.weight_s < g.turn_reserve_settle_s
                or nxt.start_s_m - s > g.turn_reserve_lead_m):
            return
        decided = self._reserve_decided.get(nxt.index)
        if decided is not None and (g.turn_reserve_recheck_s <= 0.0 or est.weight_s < decided[1]):
            return
        if nxt.start_s_m - s < RESERVE_HOLD_M:
            self._reserve_decided[nxt.index] = (decided[0] if decided else 1.0, math.inf)
            return                                        # too close: sailed as it is
        stats = est
        before = decided[0] if decided else 1.0
        base = turn_design(self.cfg)
        entry = self.path.leg_to(nxt.index).theta_rad
        taken = turn_taken_rad(stats, entry, nxt.turn_rad, nxt.fitted)
        taken = in_turn_rad(taken, g.turn_reserve_turn_factor, math.radians(g.turn_reserve_factor_from_deg))
        scale = turn_scale(nxt.turn_rad, taken, stats.std_rad,
                           math.radians(self.cfg.rudder.angle_max_deg),
                           max(base.peak_rudder_rad, base.least_peak_rudder_rad),
                           g.turn_reserve_sigmas, math.radians(g.turn_reserve_margin_deg),
                           g.turn_reserve_max_scale)
        self._reserve_decided[nxt.index] = (before, est.weight_s + g.turn_reserve_recheck_s)
        if scale <= (before * REPLAN_STEP if decided else 1.02):
            return
        designs = dict(self._turn_designs)
        designs[nxt.index] = base.scaled(scale)
        new = replan_turn(self.path.waypoints, base, self.track, designs, nxt.index, s,
                          self._start_heading, self._plan_assist)
        if new is None:
            log.warning("rudder reserve: WP%d re-plan refused (it would change the track behind "
                        "the ship or start behind it)", nxt.index)
            self._reserve_decided[nxt.index] = (before, math.inf)
            return
        turn = next(t for t in new.turns if t.index == nxt.index)
        if decided and nxt.fitted and not turn.fitted:
            # a re-check closer to the turn than lead_m: a wider turn that no longer fits its
            # legs from here would overshoot and rejoin far out (a 125 deg turn at 3x became
            # 19 km of track instead of 4 km on a seed-2 mission); it is sailed as it is
            return
        self._reserve_decided[nxt.index] = (scale, est.weight_s + g.turn_reserve_recheck_s)
        self.track = new
        self._turn_designs = designs
        rp = TurnReplan(nxt.index, scale, s, turn.radius_m, nxt.radius_m,
                        math.degrees(taken), math.degrees(stats.std_rad))
        self.replans.append(rp)
        log.info("rudder reserve: WP%d turn re-planned with rudders / %.2f: R %.0f -> %.0f m "
                 "(the sea takes %.1f deg on its side, waves +- %.1f deg)", rp.index, rp.scale,
                 rp.before_radius_m, rp.radius_m, rp.taken_deg, rp.std_deg)
        # one machine-readable line per re-plan: SITL's scoring replays them (hil.sitl.run)
        log.info("%s%s", TURN_REPLAN_LOG, json.dumps(
            {**dataclasses.asdict(rp), "start_heading_rad": self._start_heading,
             "assist_sign": self._plan_assist}))

    def _assist_sign(self) -> float:
        """The way the observed steady disturbance turns the ship (+1 starboard, -1 port, 0).

        From the heading observer's f_hat: the rudder that holds a course against it is
        -f_hat / b0; more than 2 deg of it means the disturbance turns the ship the other way.
        """
        last = self._last_heading
        if last is None:
            return 0.0
        hold_rad = -last.f_hat_rad_s2 / self.cfg.heading.b0_per_s2
        if abs(hold_rad) < math.radians(2.0):
            return 0.0
        return -1.0 if hold_rad > 0.0 else 1.0

    def check_path(self, waypoints: Sequence[Waypoint]) -> tuple[TrackWarning, ...]:
        """The warnings set_path would give, without changing anything (mission upload)."""
        if not self.planned:
            return ()
        return plan_track(waypoints, turn_design(self.cfg)).warnings

    def reset(self, nav: NavState, rudder_rad: float) -> None:
        """Re-seed observers and filters from the present state (mode change, long gap)."""
        r = nav.yaw_rate_rad_s if nav.yaw_rate_rad_s is not None else 0.0
        self.heading.reset(nav.heading_rad, r, rudder_rad)
        self.guidance.reset(nav.sideslip_rad)

    def _make_path(self, waypoints: Sequence[Waypoint]) -> Path:
        return _path(self.cfg, waypoints)

    def _advance(self, nav: NavState) -> tuple[int, ...]:
        assert self.path is not None
        reached = []
        g = self.cfg.guidance
        while not self.finished:
            if self.track is not None:
                # planned track: passed where the track comes nearest to the waypoint, or
                # inside the waypoint's own acceptance circle (a mission item's param2)
                wp = self.path.waypoints[self.active_index]
                inside = bool(wp.acceptance_m) and math.hypot(
                    nav.north_m - wp.north_m, nav.east_m - wp.east_m) <= wp.acceptance_m
                if self._s_m < self.track.waypoint_s[self.active_index] and not inside:
                    break
            elif not passed_waypoint(self.path.leg_to(self.active_index), nav.north_m, nav.east_m,
                                     g.switching, self.path.radius(self.active_index)):
                break
            reached.append(self.active_index)
            if self.active_index >= self.path.last_index:
                self.finished = True
            else:
                self.active_index += 1
        return tuple(reached)

    def _heading_step(self, psi_d: float, nav: NavState, rudder_applied_rad: float,
                      dt: float, rate_ff: float = 0.0, accel_ff: float = 0.0) -> HeadingOutput:
        out = self.heading.update(psi_d, nav.heading_rad, rudder_applied_rad, dt, nav.yaw_rate_rad_s,
                                  rate_ff, accel_ff)
        self._last_heading = out
        return out

    def _prediction_input(self, nav: NavState, rudder_applied_rad: float) -> PredictionInput:
        h = self.cfg.heading
        last = self._last_heading
        r = last.r_hat_rad_s if last else (nav.yaw_rate_rad_s or 0.0)
        f = last.f_hat_rad_s2 if last else 0.0
        return PredictionInput(nav.north_m, nav.east_m, nav.heading_rad, r, nav.sog_mps,
                               nav.sideslip_rad, rudder_applied_rad, f, h.b0_per_s2,
                               h.nomoto_time_constant_s)

    def update(self, nav: NavState, rudder_applied_rad: float, dt: float) -> ControlOutput:
        """One step of path following.

        Args:
            nav: present navigation state. rudder_applied_rad: the servo's actual angle.
            dt: time since the previous step [s].
        Returns:
            Rudder command and diagnostics. After the last waypoint, the last leg's course
            is held (the mode decides what to do next).
        Raises:
            RuntimeError: no path set.
        """
        if self.path is None:
            raise RuntimeError("PathController.update called before set_path")
        if self.track is not None:
            return self._update_track(nav, rudder_applied_rad, dt)
        reached = self._advance(nav)
        if reached:
            self.heading.setpoint_jump()
        gout: GuidanceOutput = self.guidance.update(self.path, self.active_index,
                                                    self._prediction_input(nav, rudder_applied_rad), dt)
        hout = self._heading_step(gout.psi_d_rad, nav, rudder_applied_rad, dt)
        wp = self.path.waypoints[self.active_index]
        dn, de = wp.north_m - nav.north_m, wp.east_m - nav.east_m
        return ControlOutput(hout.rudder_cmd_rad, gout.psi_d_rad, gout.cross_track_m,
                             gout.leg_angle_rad, gout.sideslip_rad, self.active_index, reached,
                             self.finished, math.hypot(dn, de), math.atan2(de, dn),
                             hout.r_hat_rad_s, hout.f_hat_rad_s2, hout.saturated,
                             gout.cross_track_m)

    def _update_track(self, nav: NavState, rudder_applied_rad: float, dt: float) -> ControlOutput:
        """One step along the planned track (psi_d is continuous: no setpoint jumps)."""
        assert self.track is not None and self.path is not None
        point = self.track.locate(nav.north_m, nav.east_m, self._s_m)
        self._s_m = point.s_m
        # the reserve measures the sea by the heading observer's f_hat: with the PID law
        # (no observer, f_hat 0) it would see no sea at all, so it is ADRC's alone
        if self.cfg.guidance.turn_reserve and self.cfg.heading.law == "adrc":
            self._turn_reserve_step(nav.heading_rad, rudder_applied_rad, dt)
        reached = self._advance(nav)
        state = self._prediction_input(nav, rudder_applied_rad)
        if self.cfg.guidance.law == "backstepping":
            gout = self.guidance.update_track(self.track, point, state, dt)
        else:
            gout = self.guidance.update_track(self.track, point, state, dt, self.active_index)
        hout = self._heading_step(gout.psi_d_rad, nav, rudder_applied_rad, dt, gout.rate_ff_rad_s,
                                  gout.accel_ff_rad_s2)
        wp = self.path.waypoints[self.active_index]
        dn, de = wp.north_m - nav.north_m, wp.east_m - nav.east_m
        leg = self.path.leg_to(self.active_index)
        _, y_leg = leg.errors(nav.north_m, nav.east_m)   # ArduPilot's xtrack: to the leg
        return ControlOutput(hout.rudder_cmd_rad, gout.psi_d_rad, y_leg, leg.theta_rad,
                             gout.sideslip_rad, self.active_index, reached, self.finished,
                             math.hypot(dn, de), math.atan2(de, dn), hout.r_hat_rad_s,
                             hout.f_hat_rad_s2, hout.saturated, point.cross_m, point.s_m,
                             point.kappa_per_m)

    def hold_course(self, psi_d_rad: float, nav: NavState, rudder_applied_rad: float,
                    dt: float) -> ControlOutput:
        """Heading control only, to a fixed desired heading (course hold, MANUAL assist)."""
        hout = self._heading_step(wrap_pi(psi_d_rad), nav, rudder_applied_rad, dt)
        return ControlOutput(hout.rudder_cmd_rad, psi_d_rad, 0.0, psi_d_rad, 0.0,
                             self.active_index, (), self.finished, 0.0, psi_d_rad,
                             hout.r_hat_rad_s, hout.f_hat_rad_s2, hout.saturated)
