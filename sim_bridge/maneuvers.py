"""Standard manoeuvres in calm water: turning circle and zigzag (IMO Res. MSC.137(76), 2002,
"Standards for ship manoeuvrability"; results in docs/vessels.md).

Both start from the steady straight state at the service speed (n_P from the
self-propulsion balance) with psi = 0, so north is the initial heading direction and
east the transverse direction. The rudder is commanded at t = 0 and moves at the servo
rate. Crossings are interpolated linearly between steps.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal

from sim_bridge.mmg import ShipState
from sim_bridge.simulator import VesselSimulator
from sim_bridge.vessel import VesselParams

log = logging.getLogger(__name__)

Side = Literal["starboard", "port"]


@dataclass(frozen=True)
class Record:
    """Time histories of a manoeuvre (SI units, radians)."""

    t_s: tuple[float, ...]
    north_m: tuple[float, ...]
    east_m: tuple[float, ...]
    psi_rad: tuple[float, ...]
    r_rad_s: tuple[float, ...]
    u_mps: tuple[float, ...]
    v_mps: tuple[float, ...]
    rudder_rad: tuple[float, ...]
    rudder_command_rad: tuple[float, ...]


class _Recorder:
    def __init__(self) -> None:
        self.cols: list[list[float]] = [[] for _ in range(9)]

    def add(self, sim: VesselSimulator) -> None:
        s = sim.state
        for col, val in zip(self.cols, (sim.t_s, s.north_m, s.east_m, s.psi_rad, s.r_rad_s,
                                        s.u_mps, s.v_mps, sim.rudder_angle_rad,
                                        sim.rudder_command_rad)):
            col.append(val)

    def record(self) -> Record:
        return Record(*(tuple(c) for c in self.cols))


def default_dt_s(params: VesselParams) -> float:
    """A step with dt U/L = 0.0034, rounded down.

    A step five times longer (dt U/L = 0.017) changes the KVLCC2 advance by < 0.01 L
    (tests/sim_bridge/test_maneuvers.py), so this one is accurate well beyond the need.
    """
    dt = 0.0034 * params.principal.length_m / params.principal.service_speed_mps
    return float(f"{dt:.2g}")


def straight_start(params: VesselParams) -> ShipState:
    """Steady straight running at the service speed, heading north."""
    return ShipState(u_mps=params.principal.service_speed_mps)


@dataclass(frozen=True)
class TurningResult:
    """Turning-circle indices (IMO MSC.137(76) definitions); lengths over L_pp."""

    advance_over_L: float            # north at 90 deg heading change
    transfer_over_L: float           # |east| at 90 deg
    tactical_diameter_over_L: float  # |east| at 180 deg
    steady_radius_over_L: float      # U / |r| at the end of the run
    speed_ratio: float               # U at the end / U_0
    steady_drift_deg: float          # MMG drift angle at the end (positive in a stbd turn)
    rudder_deg: float
    side: str
    dt_s: float
    record: Record = field(repr=False, compare=False)

    def summary(self) -> dict[str, float | str]:
        """The JSON keys of `sim-bridge maneuver turning --json`."""
        return {k: getattr(self, k) for k in (
            "advance_over_L", "transfer_over_L", "tactical_diameter_over_L",
            "steady_radius_over_L", "speed_ratio", "steady_drift_deg", "rudder_deg", "side", "dt_s")}


def _crossing(x0: float, x1: float, level: float, y0: float, y1: float) -> float:
    """Linear interpolation of y where x crosses level between two samples."""
    if x1 == x0:
        return y1
    a = (level - x0) / (x1 - x0)
    return y0 + a * (y1 - y0)


def turning_circle(params: VesselParams, rudder_deg: float = 35.0, side: Side = "starboard",
                   dt_s: float | None = None, heading_change_deg: float = 540.0) -> TurningResult:
    """Simulate a turning circle from steady straight running.

    Args:
        params: vessel. rudder_deg: rudder magnitude [deg]. side: turn direction.
        dt_s: step [s] (None = default_dt_s). heading_change_deg: run until |psi| reaches
            this, which should be well past the transient (540 deg default).
    Returns:
        TurningResult (AD, TR at 90 deg, DT at 180 deg, steady values at the end).
    """
    dt = default_dt_s(params) if dt_s is None else dt_s
    sign = 1.0 if side == "starboard" else -1.0
    L = params.principal.length_m
    u0 = params.principal.service_speed_mps
    sim = VesselSimulator(params, None, straight_start(params), dt)
    rec = _Recorder()
    rec.add(sim)
    cmd = sign * math.radians(rudder_deg)
    adv = tra = tac = None
    prev = sim.state
    t_max = 200.0 * L / u0
    target = math.radians(heading_change_deg)
    while sim.t_s < t_max:
        s = sim.step(cmd)
        rec.add(sim)
        p0, p1 = sign * prev.psi_rad, sign * s.psi_rad
        if adv is None and p0 < math.pi / 2 <= p1:
            adv = _crossing(p0, p1, math.pi / 2, prev.north_m, s.north_m)
            tra = abs(_crossing(p0, p1, math.pi / 2, prev.east_m, s.east_m))
        if tac is None and p0 < math.pi <= p1:
            tac = abs(_crossing(p0, p1, math.pi, prev.east_m, s.east_m))
        prev = s
        if p1 >= target:
            break
    if adv is None or tac is None:
        raise RuntimeError(f"{params.name}: turn did not reach 180 deg in {t_max:.0f} s")
    U = math.hypot(prev.u_mps, prev.v_mps)
    radius = U / abs(prev.r_rad_s)
    return TurningResult(adv / L, tra / L, tac / L, radius / L, U / u0,
                         math.degrees(math.atan2(-prev.v_mps, prev.u_mps)),
                         rudder_deg, side, dt, rec.record())


@dataclass(frozen=True)
class ZigzagResult:
    """Zigzag overshoots (beyond the execute heading) [deg] and switching times [s]."""

    first_overshoot_deg: float
    second_overshoot_deg: float
    third_overshoot_deg: float
    overshoots_deg: tuple[float, ...]
    first_extreme_t_s: float         # time of the first heading extreme
    angle_deg: float
    side: str
    dt_s: float
    record: Record = field(repr=False, compare=False)

    def summary(self) -> dict[str, float | str | list[float]]:
        """The JSON keys of `sim-bridge maneuver zigzag --json`."""
        out: dict[str, float | str | list[float]] = {k: getattr(self, k) for k in (
            "first_overshoot_deg", "second_overshoot_deg", "third_overshoot_deg",
            "first_extreme_t_s", "angle_deg", "side", "dt_s")}
        out["overshoots_deg"] = list(self.overshoots_deg)
        return out


def zigzag(params: VesselParams, angle_deg: float = 10.0, side: Side = "starboard",
           dt_s: float | None = None, executions: int = 5,
           heading_deg: float | None = None) -> ZigzagResult:
    """Simulate an angle/angle zigzag (rudder angle = execute heading change).

    The rudder command switches sign when the heading passes +-heading_deg (checked
    at step ends); the overshoot after each switch is the heading extreme beyond it.

    Args:
        params: vessel. angle_deg: rudder angle [deg]. side: first rudder to this side.
        dt_s: step [s] (None = default_dt_s). executions: number of rudder reversals
            to simulate (>= 2; the third overshoot is NaN below 3). heading_deg: execute heading
            (None = angle_deg).
    Returns:
        ZigzagResult.
    """
    dt = default_dt_s(params) if dt_s is None else dt_s
    head = math.radians(angle_deg if heading_deg is None else heading_deg)
    sign = 1.0 if side == "starboard" else -1.0
    delta = math.radians(angle_deg)
    sim = VesselSimulator(params, None, straight_start(params), dt)
    rec = _Recorder()
    rec.add(sim)
    direction = sign                 # side of the present rudder command
    switches = 0
    extremes: list[float] = []
    extreme_times: list[float] = []
    t_max = 400.0 * params.principal.length_m / params.principal.service_speed_mps
    peak = 0.0
    peak_t = 0.0
    while sim.t_s < t_max:
        s = sim.step(direction * delta)
        rec.add(sim)
        if switches > 0:
            # Track the extreme on the side we were turning before the last switch.
            excursion = -direction * s.psi_rad
            if excursion > peak:
                peak, peak_t = excursion, sim.t_s
        if direction * s.psi_rad >= head:
            if switches > 0:
                extremes.append(peak)
                extreme_times.append(peak_t)
            if switches >= executions:
                break
            direction = -direction
            switches += 1
            peak = -direction * s.psi_rad
            peak_t = sim.t_s
    overs = tuple(math.degrees(e - head) for e in extremes)
    if len(overs) < 2:
        raise RuntimeError(f"{params.name}: zigzag gave only {len(overs)} overshoots")
    third = overs[2] if len(overs) > 2 else math.nan
    return ZigzagResult(overs[0], overs[1], third, overs, extreme_times[0], angle_deg,
                        side, dt, rec.record())
