"""Plan a track the ship can sail from a mission polyline (pure code, no state).

Straight legs joined at every inner waypoint by a turn of autopilot.guidance.turns. Rules
(docs/controller.md, "Planned track"):

- **Radius.** Each turn starts from its preferred radius: the design radius (the design
  Nomoto model's steady radius at the design arc rudder, or WP_TURN_RADIUS when set), or,
  when the mission item carries its own acceptance radius, the radius whose wheel-over
  distance (the entry's tangent length) equals it. Never below the least radius.
- **Fitting.** A leg shared by two turns is shared in proportion to what each turn would
  take at its preferred radius. A turn that does not fit its share gets the largest radius
  between the least and the preferred that does. If only the outgoing side is short, the
  turn takes the least radius and the next turn gets what is left.
- **Overshoot.** A turn whose entry does not fit even at the least radius (or a turn near
  180 deg, which no tangent arc can make) starts as early as its incoming leg allows (but
  no more than a 150 deg turn's wheel-over distance before its waypoint), turns past the
  next leg's direction and rejoins that leg with an opposite turn: the track stays
  continuous and the waypoint is not skipped; a TrackWarning names the radius it would
  have needed.
- **Passing.** Each waypoint counts as passed where the track comes nearest to it (for a
  fitted turn: the middle of the turn, i.e. crossing its bisector); the final waypoint is on
  the last leg (unless the last turn overshoots past it), so it is passed on crossing its
  normal line. The track continues beyond it
  along the last leg (`runout_m`), so the ship holds that line while the mode decides.
- **Start pose.** With `start_heading_rad`, the track begins with a turn from the present
  heading onto the straight line to the first waypoint (GUIDED, RTL, AUTO from a standing
  start): a turn, then that line; of the two ways round the shorter, or the way a steady
  disturbance already turns the ship if that is at most 25 % longer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from autopilot.guidance.track import PlannedTrack, TrackWarning, TurnInfo
from autopilot.guidance.turns import MIN_TURN_RAD, Piece, TurnDesign, piece_end, piece_offsets, turn_shape
from autopilot.types import Waypoint
from autopilot.units import wrap_pi

RUNOUT_M = 10_000.0
MAX_TANGENT_TURN_RAD = math.radians(178.0)   # sharper turns always overshoot and rejoin
START_ALIGNED_RAD = math.radians(0.5)        # start heading this close to the leg: no join
OVERSHOOT_CAP_RAD = math.radians(150.0)      # an overshooting turn starts at most this
                                             # turn's wheel-over distance before its corner


@dataclass
class _Chain:
    """Pieces laid end to end from a start pose, with the running pose."""

    n: float
    e: float
    theta: float
    pieces: list[tuple[float, float, float, float, Piece]]   # (s0, n0, e0, theta0, piece)
    s: float = 0.0

    def add(self, piece: Piece) -> None:
        if piece.length_m <= 1e-9:
            return
        self.pieces.append((self.s, self.n, self.e, self.theta, piece))
        dn, de = piece_end(piece, self.theta)
        self.n += dn
        self.e += de
        self.theta += piece.turn_rad
        self.s += piece.length_m

    def line_to_along(self, length_m: float) -> None:
        if length_m > 1e-9:
            self.add(Piece(length_m))


def _tangents(turn_rad: float, radius_m: float, design: TurnDesign) -> tuple[float, float]:
    return turn_shape(turn_rad, radius_m, design).tangent_lengths()


def _radius_for_wheel_over(turn_rad: float, wheel_over_m: float, design: TurnDesign) -> float:
    """Radius whose entry tangent length is wheel_over_m (>= least radius)."""
    lo, hi = design.least_radius_m, max(design.design_radius_m, design.least_radius_m) * 20.0
    if _tangents(turn_rad, lo, design)[0] >= wheel_over_m:
        return lo
    if _tangents(turn_rad, hi, design)[0] <= wheel_over_m:
        return hi
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if _tangents(turn_rad, mid, design)[0] <= wheel_over_m:
            lo = mid
        else:
            hi = mid
    return lo


def _largest_fitting(turn_rad: float, r_hi: float, r_lo: float, room_in: float, room_out: float,
                     design: TurnDesign, use_out: bool = True) -> float | None:
    """Largest radius in [r_lo, r_hi] whose tangent lengths fit the rooms, or None."""
    def fits(r: float) -> bool:
        t_in, t_out = _tangents(turn_rad, r, design)
        return t_in <= room_in and (not use_out or t_out <= room_out)

    if fits(r_hi):
        return r_hi
    grid = np.geomspace(r_hi, r_lo, 10)[1:]
    prev = r_hi
    for r in grid:
        if fits(float(r)):
            lo, hi = float(r), prev     # lo fits, hi does not
            for _ in range(25):
                mid = math.sqrt(lo * hi)
                lo, hi = (mid, hi) if fits(mid) else (lo, mid)
            return lo
        prev = float(r)
    return None


def _overshoot_pieces(turn_rad: float, start: tuple[float, float, float], corner: tuple[float, float],
                      out_theta: float, radius_m: float, design: TurnDesign) -> list[Piece]:
    """From `start`, turn by (turn + phi), sail straight, turn by -phi: end on the outgoing line.

    The outgoing line passes through `corner` with direction out_theta; every candidate ends
    in that direction. Candidates: intercept angles phi of 15-120 deg with the straight that
    closes the gap, and the S-curve without a straight (phi solved). Chosen: the one that
    rejoins the line nearest after the corner (so a short next leg keeps as much of its
    length as it can); when every candidate rejoins before the corner, the latest.
    """
    sgn = 1.0 if turn_rad >= 0.0 else -1.0
    n0, e0, th0 = start
    on, oe = math.cos(out_theta), math.sin(out_theta)

    def build(phi: float, straight_m: float) -> _Chain:
        ch = _Chain(n0, e0, th0, [])
        for p in turn_shape(turn_rad + sgn * phi, radius_m, design).pieces:
            ch.add(p)
        ch.line_to_along(straight_m)
        for p in turn_shape(-sgn * phi, radius_m, design).pieces:
            ch.add(p)
        return ch

    def outside(ch: _Chain) -> float:
        """Offset of the chain's end from the outgoing line, > 0 outside the turn [m]."""
        return -sgn * (-(ch.n - corner[0]) * oe + (ch.e - corner[1]) * on)

    def along(ch: _Chain) -> float:
        return (ch.n - corner[0]) * on + (ch.e - corner[1]) * oe

    plain = build(0.0, 0.0)
    d0 = outside(plain)
    if abs(d0) < 1e-6:
        return [p for _, _, _, _, p in plain.pieces]
    # outside (d0 > 0): turn further first (phi > 0); inside (a start past the corner): less
    side = 1.0 if d0 > 0.0 else -1.0
    candidates: list[_Chain] = []
    prev = 0.0
    for phi in side * np.radians([15.0, 30.0, 45.0, 60.0, 90.0, 120.0]):
        no_straight = build(float(phi), 0.0)
        gap = outside(no_straight)
        if gap * side >= 0.0:
            # each metre of straight at intercept phi closes sin(phi) of the gap
            candidates.append(build(float(phi), gap / math.sin(float(phi))))
        else:
            lo, hi = prev, float(phi)     # the S-curve without straight: outside(phi) = 0
            for _ in range(36):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if outside(build(mid, 0.0)) * side > 0.0 else (lo, mid)
            candidates.append(build(hi, 0.0))
            break
        prev = float(phi)
    if not candidates:
        candidates.append(plain)
    after = [c for c in candidates if along(c) >= 0.0]
    best = min(after, key=along) if after else max(candidates, key=along)
    return [p for _, _, _, _, p in best.pieces]


def _join_side(start: tuple[float, float], heading_rad: float, target: tuple[float, float],
               radius: float, sgn: float, design: TurnDesign) -> tuple[list[Piece], float] | None:
    """The turn to side sgn after which the straight leads to target: (pieces, total length)."""
    c0, s0 = math.cos(heading_rad), math.sin(heading_rad)

    def miss(alpha: float) -> tuple[float, float]:
        """(target right of the end direction [m], target ahead of the end [m])."""
        sh = turn_shape(sgn * alpha, radius, design)
        en = start[0] + sh.end_n_m * c0 - sh.end_e_m * s0
        ee = start[1] + sh.end_n_m * s0 + sh.end_e_m * c0
        th = heading_rad + sgn * alpha
        dn, de = target[0] - en, target[1] - ee
        return -dn * math.sin(th) + de * math.cos(th), dn * math.cos(th) + de * math.sin(th)

    prev_a = 1e-3
    prev_c = miss(prev_a)[0]
    for a in np.radians(np.arange(2.0, 359.0, 2.0)):
        c, along = miss(float(a))
        if (c > 0.0) != (prev_c > 0.0) and along > 0.0:
            lo, hi, c_lo = prev_a, float(a), prev_c
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if (miss(mid)[0] > 0.0) == (c_lo > 0.0):
                    lo = mid
                else:
                    hi = mid
            ahead = miss(hi)[1]
            if ahead > 1.0:
                shape = turn_shape(sgn * hi, radius, design)
                return list(shape.pieces), shape.length_m + ahead
        prev_a, prev_c = float(a), c
    return None


def _start_join(start: tuple[float, float], heading_rad: float, target: tuple[float, float],
                design: TurnDesign, assist_sign: float = 0.0) -> list[Piece] | None:
    """A turn from (start, heading) after which a straight line leads to target, or None.

    Of the turn to port and the turn to starboard (design radius; the least radius when
    neither exists), the shorter way to the target; but the way the disturbance already
    turns the ship (`assist_sign`, +1 starboard, -1 port, 0 unknown) when it is at most
    25 % longer: a near reversal against a steady yaw moment would need more rudder.
    """
    for radius in (design.design_radius_m, design.least_radius_m):
        found = {sgn: _join_side(start, heading_rad, target, radius, sgn, design) for sgn in (1.0, -1.0)}
        ways = {sgn: f for sgn, f in found.items() if f is not None}
        if not ways:
            continue
        best = min(ways, key=lambda k: ways[k][1])
        other = -best
        if assist_sign and other == assist_sign and other in ways and ways[other][1] <= 1.25 * ways[best][1]:
            best = other
        return ways[best][0]
    return None


def plan_track(waypoints: Sequence[Waypoint], design: TurnDesign,
               start_heading_rad: float | None = None, runout_m: float = RUNOUT_M,
               start_assist_sign: float = 0.0, designs: Mapping[int, TurnDesign] | None = None,
               fixed_radii: Mapping[int, float] | None = None,
               hold_s_m: float = 0.0, hold_index: int = 1) -> PlannedTrack:
    """Plan the track through `waypoints` (the first is the start).

    Args:
        waypoints: at least two points, no zero-length leg; a waypoint's acceptance_m (> 0)
            sets the wheel-over distance of its turn.
        design: the ship's turn design.
        start_heading_rad: present heading at the start, or None to start along the first leg.
        runout_m: straight track beyond the final waypoint along the last leg [m].
        start_assist_sign: the way a steady disturbance turns the ship now (+1 starboard,
            -1 port, 0 unknown), which the start turn prefers when it is not much longer.
        designs: per inner waypoint index, its own turn design instead of `design` (the
            rudder reserve of autopilot.guidance.turn_reserve: a gentler turn where the sea
            takes much of the rudder on that side).
        fixed_radii: per inner waypoint index, a fitted turn laid at exactly this radius,
            claiming its whole tangent lengths before any share (a re-plan keeps the turns
            already sailed as they were). Ignored for a turn it no longer fits.
        hold_s_m: no turn at waypoint index >= hold_index (other than a fixed one) starts
            before this arc length [m] (a re-plan ahead of the ship); a turn whose entry
            does not fit after it overshoots and rejoins.
    Returns:
        The sampled track with its turns, passing points and warnings.
    Raises:
        ValueError: fewer than two waypoints or a leg shorter than 1 mm.
    """
    pts = [(w.north_m, w.east_m) for w in waypoints]
    if len(pts) < 2:
        raise ValueError("a track needs at least two waypoints")
    for i in range(1, len(pts)):
        if math.hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]) < 1e-3:
            raise ValueError(f"waypoint {i} repeats waypoint {i - 1}")
    theta0 = math.atan2(pts[1][1] - pts[0][1], pts[1][0] - pts[0][0])
    chain = _Chain(pts[0][0], pts[0][1], theta0, [])
    turns: list[TurnInfo] = []
    warnings: list[TrackWarning] = []
    if start_heading_rad is not None and abs(wrap_pi(start_heading_rad - theta0)) > START_ALIGNED_RAD:
        join = _start_join(pts[0], start_heading_rad, pts[1], design, start_assist_sign)
        if join is not None:
            chain.theta = start_heading_rad
            for p in join:
                chain.add(p)
            turns.append(TurnInfo(0, wrap_pi(theta0 - start_heading_rad), design.design_radius_m,
                                  0.0, chain.s, True))
    # the polyline as sailed: after a start join its first leg starts where the join ends
    poly = [(chain.n, chain.e)] + pts[1:]
    thetas = [math.atan2(poly[j + 1][1] - poly[j][1], poly[j + 1][0] - poly[j][0])
              for j in range(len(poly) - 1)]
    lengths = [math.hypot(poly[j + 1][0] - poly[j][0], poly[j + 1][1] - poly[j][1])
               for j in range(len(poly) - 1)]
    inner = range(1, len(poly) - 1)
    deltas = {i: wrap_pi(thetas[i] - thetas[i - 1]) for i in inner}
    designs = dict(designs or {})
    fixed = dict(fixed_radii or {})
    dsg = {i: designs.get(i, design) for i in inner}
    preferred = {}
    for i in inner:
        acc = waypoints[i].acceptance_m
        preferred[i] = fixed.get(i) or (_radius_for_wheel_over(deltas[i], acc, dsg[i])
                                        if acc and acc > 0.0 else dsg[i].design_radius_m)
    want = {i: _tangents(deltas[i], preferred[i], dsg[i]) for i in inner}
    share_out: dict[int, float] = {}
    for j, length in enumerate(lengths):     # leg j runs from poly[j] to poly[j + 1]
        # a turn that cannot be a tangent turn (inf) overshoots and claims no share
        out_j = want[j][1] if j in want and math.isfinite(want[j][1]) else 0.0
        in_j = want[j + 1][0] if (j + 1) in want and math.isfinite(want[j + 1][0]) else 0.0
        demand = out_j + in_j
        if j in fixed:                       # laid as it was: its whole exit first
            share_out[j] = out_j
        elif (j + 1) in fixed:
            share_out[j] = min(out_j, max(length - in_j, 0.0))
        else:
            share_out[j] = out_j * (1.0 if demand <= length else length / demand)
    waypoint_s = [0.0]
    prev_end_s = chain.s
    for i in inner:
        design_i = dsg[i]
        least = design_i.least_radius_m
        corner = poly[i]
        t_in_dir = (math.cos(thetas[i - 1]), math.sin(thetas[i - 1]))
        room_in = (corner[0] - chain.n) * t_in_dir[0] + (corner[1] - chain.e) * t_in_dir[1]
        # the room the entry may use: not before hold_s_m (chain is on the straight to corner)
        room_entry = (room_in if i in fixed or i < hold_index
                      else room_in - max(hold_s_m - chain.s, 0.0))
        delta = deltas[i]
        turn_start_s = chain.s
        radius = None
        if abs(delta) < MIN_TURN_RAD:
            chain.line_to_along(room_in)
            waypoint_s.append(chain.s)
            continue
        if i in fixed and abs(delta) <= MAX_TANGENT_TURN_RAD \
                and _tangents(delta, fixed[i], design_i)[0] <= room_in + 1e-6:
            radius = fixed[i]
        elif abs(delta) <= MAX_TANGENT_TURN_RAD:
            r_hi = max(preferred[i], least)
            radius = _largest_fitting(delta, r_hi, least, room_entry, share_out[i], design_i)
            if radius is None and _tangents(delta, least, design_i)[0] <= room_entry:
                radius = least                  # the entry fits: the next leg gets what is left
        if radius is not None:
            shape = turn_shape(delta, radius, design_i)
            t_in, _ = shape.tangent_lengths()
            chain.line_to_along(room_in - t_in)
            turn_start_s = chain.s
            for p in shape.pieces:
                chain.add(p)
            turns.append(TurnInfo(i, delta, radius, turn_start_s, chain.s, True))
        else:
            needed = (_largest_fitting(delta, least, 1.0, room_entry, share_out[i], design_i,
                                       use_out=False)
                      if abs(delta) <= MAX_TANGENT_TURN_RAD else None)
            warnings.append(TrackWarning(i, needed, least))
            # start as early as the leg allows (the tangent start is behind us), but never
            # more than a 150 deg turn's wheel-over before the corner (hairpins: t_in -> inf)
            cap = _tangents(math.copysign(min(abs(delta), OVERSHOOT_CAP_RAD), delta), least, design_i)[0]
            chain.line_to_along(room_in - min(max(room_entry, 0.0), cap))
            turn_start_s = chain.s
            for p in _overshoot_pieces(delta, (chain.n, chain.e, chain.theta), corner, thetas[i],
                                       least, design_i):
                chain.add(p)
            turns.append(TurnInfo(i, delta, least, turn_start_s, chain.s, False))
        # nearest approach after the previous turn ended (an overshooting previous turn may
        # have looped past this waypoint: its pass belongs to this turn, not that loop)
        waypoint_s.append(_nearest_s(chain, corner, max(prev_end_s, waypoint_s[-1])))
        prev_end_s = chain.s
    last = poly[-1]
    u = (math.cos(thetas[-1]), math.sin(thetas[-1]))
    room = (last[0] - chain.n) * u[0] + (last[1] - chain.e) * u[1]
    chain.line_to_along(room)
    end_s = chain.s if room > 0.0 else _nearest_s(chain, last, max(prev_end_s, waypoint_s[-1]))
    chain.line_to_along(runout_m)
    waypoint_s.append(end_s)
    return _sample(chain, tuple(waypoint_s), tuple(turns), tuple(warnings), design,
                   tuple(pts))


def _nearest_s(chain: _Chain, point: tuple[float, float], from_s: float) -> float:
    """Arc length of the chain's nearest point to `point`, at or after from_s (1 m sampling)."""
    best_s, best_d = from_s, math.inf
    for s0, n0, e0, th0, p in chain.pieces:
        if s0 + p.length_m < from_s:
            continue
        sig = np.linspace(0.0, p.length_m, max(int(p.length_m), 1) + 1)
        dn, de = piece_offsets(p, sig, th0)
        d = (n0 + dn - point[0]) ** 2 + (e0 + de - point[1]) ** 2
        d = np.where(s0 + sig >= from_s, d, np.inf)
        j = int(np.argmin(d))
        if d[j] < best_d:
            best_d, best_s = float(d[j]), float(s0 + sig[j])
    return best_s


def _sample(chain: _Chain, waypoint_s: tuple[float, ...], turns: tuple[TurnInfo, ...],
            warnings: tuple[TrackWarning, ...], design: TurnDesign,
            pts: tuple[tuple[float, float], ...]) -> PlannedTrack:
    """Nodes every ds (chord error <= 2 cm at the least radius, ds <= 5 m)."""
    kmax = max([abs(p.a_per_m) + abs(p.b_per_m) for *_, p in chain.pieces] + [1e-6])
    ds = float(min(5.0, max(0.2, math.sqrt(0.16 / kmax))))
    total = chain.s
    s = np.append(np.arange(0.0, total, ds), total)
    n = np.empty_like(s)
    e = np.empty_like(s)
    th = np.empty_like(s)
    kap = np.empty_like(s)
    dk = np.empty_like(s)
    for k, (s0, n0, e0, th0, p) in enumerate(chain.pieces):
        s1 = s0 + p.length_m
        last = k == len(chain.pieces) - 1
        sel = (s >= s0) & ((s <= s1) if last else (s < s1))
        sig = np.clip(s[sel] - s0, 0.0, p.length_m)
        dn, de = piece_offsets(p, sig, th0)
        n[sel], e[sel] = n0 + dn, e0 + de
        th[sel] = th0 + p.theta(sig)
        kap[sel] = p.kappa(sig)
        dk[sel] = p.dkappa(sig)
    return PlannedTrack(s, n, e, th, kap, dk, waypoint_s, turns, warnings, pts)
