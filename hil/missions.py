"""Seeded mission generator: random open-water missions for evaluating track control.

A mission is a polyline of 4-8 legs (by default), legs 1.5-6 km, turns of 20-150 deg to
either side, in the local frame of the scenario (north/east metres from the mission
origin; the first waypoint is the path start, as in `waypoints:` of configs/scenarios).
The simulator models no land or depth, so "open water" means: the track never comes back
near itself. A draw whose non-adjacent legs pass closer than `clearance_m` is rejected and
redrawn, so that turns do not interact and the track never crosses itself.

Mission k of a set depends only on (seed, k): its generator is
`np.random.default_rng([seed, k])`, so asking for 10 or 1000 missions gives the same
first 10. `mission_overrides(m)` gives the `--set key=value` strings that turn any
scenario into mission m (`hil run SCENARIO --lockstep --set ...` reruns it alone).

Turn sign: positive to starboard (clockwise seen from above), as the heading.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.configio import ConfigError

START_BEFORE_M = 100.0      # the ship starts this far before the first waypoint, on the first leg
MAX_DRAWS = 1000            # rejected draws before giving up on one mission
# duration_s of a mission: its polyline length at 1 m/s (a seventh of the Yupeng's service
# speed, 7.2 m/s), plus a margin. A planned track is longer than its polyline: turns that
# do not fit their legs overshoot and rejoin, and on the generated missions' short legs the
# track reaches 2.3 times the polyline (mission 34 of seed 1, least radius 1432 m), sailed
# at 5-7 m/s (the ship loses 30-50 % of its speed in hard turns). Half the service speed
# (3.6 m/s, the bound before) cut such runs short of their last waypoint. A run ends soon
# after the last waypoint anyway, so a generous bound only costs time when the ship fails.
# 2 m/s was the bound until the rudder reserve (docs/controller.md): its gentler turns in the
# harder sea overshoot and rejoin more, and at 1.2 m/s two of 20 seed-2 runs still ended with
# 7 of 8 waypoints passed.
DURATION_SPEED_MPS = 1.0
DURATION_MARGIN_S = 600.0
ROUND_DECIMALS = 1          # waypoints rounded to 0.1 m: short, exact --set strings


@dataclass(frozen=True)
class MissionSetParams:
    """What a generated mission set looks like (campaign YAML `missions: {generated: ...}`)."""

    count: int = 50
    seed: int = 1
    legs_min: int = 4
    legs_max: int = 8                # inclusive
    leg_min_m: float = 1500.0
    leg_max_m: float = 6000.0
    turn_min_deg: float = 20.0       # magnitude of the course change at an inner waypoint
    turn_max_deg: float = 150.0
    clearance_m: float = 1500.0      # least distance between non-adjacent legs

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ConfigError(f"missions.count={self.count}: expected >= 1")
        if not 1 <= self.legs_min <= self.legs_max <= 50:
            raise ConfigError(f"missions.legs_min/legs_max={self.legs_min}/{self.legs_max}: "
                              "expected 1 <= legs_min <= legs_max <= 50")
        if not 0.0 < self.leg_min_m <= self.leg_max_m:
            raise ConfigError(f"missions.leg_min_m/leg_max_m={self.leg_min_m}/{self.leg_max_m}: "
                              "expected 0 < leg_min_m <= leg_max_m")
        if not 0.0 <= self.turn_min_deg <= self.turn_max_deg < 180.0:
            raise ConfigError(f"missions.turn_min_deg/turn_max_deg={self.turn_min_deg}/"
                              f"{self.turn_max_deg}: expected 0 <= min <= max < 180")
        if self.clearance_m < 0.0:
            raise ConfigError(f"missions.clearance_m={self.clearance_m}: expected >= 0")


@dataclass(frozen=True)
class MissionStart:
    """Ship state at t = 0: on the first leg's line, START_BEFORE_M before its start."""

    north_m: float
    east_m: float
    heading_deg: float               # along the first leg, [0, 360)


@dataclass(frozen=True)
class GeneratedMission:
    index: int                                   # k in the set
    seed: int                                    # the set's seed; the rng is default_rng([seed, k])
    waypoints: tuple[tuple[float, float], ...]   # (north_m, east_m); the first is the path start
    turns_deg: tuple[float, ...]                 # course change at each inner waypoint, + starboard
    initial: MissionStart

    @property
    def name(self) -> str:
        return f"m{self.index:03d}"

    @property
    def length_m(self) -> float:
        """Total length of the legs [m]."""
        w = np.asarray(self.waypoints)
        return float(np.sum(np.hypot(*np.diff(w, axis=0).T)))

    @property
    def duration_s(self) -> float:
        """Upper bound of the run's simulated time [s] (see DURATION_SPEED_MPS), whole seconds."""
        return float(math.ceil(self.length_m / DURATION_SPEED_MPS + DURATION_MARGIN_S))


def _segment_distance(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> float:
    """Least distance between segments p1-p2 and q1-q2 [m] (0 if they cross)."""
    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if d1 * d2 < 0.0 and d3 * d4 < 0.0:
        return 0.0

    def point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        ab = b - a
        denom = float(ab @ ab)
        s = 0.0 if denom == 0.0 else min(max(float((p - a) @ ab) / denom, 0.0), 1.0)
        return float(np.hypot(*(p - (a + s * ab))))

    return min(point_segment(p1, q1, q2), point_segment(p2, q1, q2),
               point_segment(q1, p1, p2), point_segment(q2, p1, p2))


def min_nonadjacent_distance(waypoints: tuple[tuple[float, float], ...] | np.ndarray) -> float:
    """Least distance between any two legs that share no waypoint [m] (inf if none)."""
    w = np.asarray(waypoints, dtype=float)
    best = math.inf
    for i in range(len(w) - 1):
        for j in range(i + 2, len(w) - 1):
            best = min(best, _segment_distance(w[i], w[i + 1], w[j], w[j + 1]))
    return best


def turn_angles_deg(waypoints: tuple[tuple[float, float], ...] | np.ndarray) -> tuple[float, ...]:
    """Course change at each inner waypoint [deg], in (-180, 180], positive to starboard."""
    w = np.asarray(waypoints, dtype=float)
    d = np.diff(w, axis=0)
    course = np.arctan2(d[:, 1], d[:, 0])
    turns = []
    for a, b in zip(course[:-1], course[1:]):
        x = (b - a + math.pi) % (2.0 * math.pi) - math.pi
        turns.append(math.degrees(x))
    return tuple(turns)


def _draw(rng: np.random.Generator, p: MissionSetParams, legs: int) -> np.ndarray:
    """One candidate polyline of `legs` legs from the origin, before the clearance check."""
    course = rng.uniform(0.0, 2.0 * math.pi)
    pts = [np.zeros(2)]
    for k in range(legs):
        if k > 0:
            mag = math.radians(rng.uniform(p.turn_min_deg, p.turn_max_deg))
            course += mag if rng.random() < 0.5 else -mag
        length = rng.uniform(p.leg_min_m, p.leg_max_m)
        pts.append(pts[-1] + length * np.array([math.cos(course), math.sin(course)]))
    return np.round(np.array(pts), ROUND_DECIMALS)


def generate_mission(params: MissionSetParams, index: int) -> GeneratedMission:
    """Mission `index` of the set described by params (independent of params.count).

    Raises:
        ConfigError: no draw met the clearance in MAX_DRAWS tries (parameters too tight).
    """
    rng = np.random.default_rng([params.seed, index])
    # The leg count is drawn once, outside the rejection loop: redrawing it too would favour
    # short missions (long ones fail the clearance more often).
    legs = int(rng.integers(params.legs_min, params.legs_max + 1))
    for _ in range(MAX_DRAWS):
        w = _draw(rng, params, legs)
        if min_nonadjacent_distance(w) >= params.clearance_m:
            break
    else:
        raise ConfigError(f"missions: no mission {index} with clearance {params.clearance_m} m "
                          f"in {MAX_DRAWS} draws; relax the parameters")
    waypoints = tuple((float(n) + 0.0, float(e) + 0.0) for n, e in w)   # + 0.0: no -0.0
    course0 = math.atan2(w[1, 1] - w[0, 1], w[1, 0] - w[0, 0])
    start = MissionStart(
        north_m=round(waypoints[0][0] - START_BEFORE_M * math.cos(course0), 2) + 0.0,
        east_m=round(waypoints[0][1] - START_BEFORE_M * math.sin(course0), 2) + 0.0,
        heading_deg=round(math.degrees(course0) % 360.0, 4) % 360.0)
    return GeneratedMission(index, params.seed, waypoints, turn_angles_deg(w), start)


def generate_missions(params: MissionSetParams) -> list[GeneratedMission]:
    """Missions 0 .. count-1 of the set (see module doc)."""
    return [generate_mission(params, k) for k in range(params.count)]


def float_text(x: float) -> str:
    """Shortest exact text of a float that YAML (1.1, PyYAML) reads back as the same float.

    PyYAML takes `1e-07` for a string: its float pattern wants a dot, so `1.0e-07`.
    """
    x = float(x)
    if math.isnan(x):
        return ".nan"
    if math.isinf(x):
        return ".inf" if x > 0 else "-.inf"
    text = repr(x)
    if "e" in text and "." not in text:
        mant, exp = text.split("e")
        text = f"{mant}.0e{exp}"
    return text


def mission_overrides(m: GeneratedMission, with_duration: bool = True) -> list[str]:
    """`--set key=value` strings that turn any scenario into mission m.

    Sets the waypoints and the initial position and heading, with no sway, yaw rate or
    rudder at t = 0; the initial surge speed stays the scenario's (the vessel's own).

    Args:
        m: the mission. with_duration: also set `duration_s` to m.duration_s (a scenario
            made for a shorter mission would otherwise end the run before the last waypoint).
    """
    wps = ",".join(f"[{float_text(n)},{float_text(e)}]" for n, e in m.waypoints)
    duration = [f"duration_s={float_text(m.duration_s)}"] if with_duration else []
    return [f"waypoints=[{wps}]",
            f"initial.north_m={float_text(m.initial.north_m)}",
            f"initial.east_m={float_text(m.initial.east_m)}",
            f"initial.heading_deg={float_text(m.initial.heading_deg)}",
            "initial.v_mps=0.0",
            "initial.r_deg_s=0.0",
            "initial.rudder_deg=0.0"] + duration
