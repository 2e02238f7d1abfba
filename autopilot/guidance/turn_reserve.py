"""Rudder reserve for planned turns: how much gentler a turn must be in this sea (pure code).

The turn design (autopilot.guidance.turns) budgets the rudder a turn asks on top of what
the disturbance takes. In a heavy sea that is not enough on one side: with 1.5 m/s of
current and 15 m/s of wind the Yupeng holds some headings with 18-19 deg of starboard
rudder on average and waves swing it by +-8 deg (docs/results.md, "Rudder on a straight
line"), so a starboard turn that asks its 9 deg peak meets the 35 deg stop. What is left
toward the turn's side, measured before the turn,

    reserve = limit - margin - sigmas * std - (rudder taken toward the turn's side),

is compared with the most the turn's design asks (its least-radius peak). The steady part
comes from the heading observer (the rudder that holds a course against f_hat), by
heading, over the headings the turn sweeps; the spread from the applied rudder
(ReserveEstimate). A shortfall
becomes a scale k = peak / reserve (1 <= k <= max_scale) by which every rudder of the
turn's design is divided: radius and least radius k times larger, the same transitions'
length (autopilot.guidance.turns.TurnDesign.scaled). PathController re-plans the turn
with it ahead of the ship (docs/controller.md, "Rudder reserve").

Units: radians and seconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


BINS = 12                     # heading bins of 30 deg
BIN_MEMORY_S = 1800.0         # a bin forgets what it saw with this time constant
OVERSHOOT_EXTRA_RAD = math.radians(45.0)   # an overshooting turn sweeps this past its leg


@dataclass
class ReserveEstimate:
    """What the sea takes of the rudder, by heading, and the waves' spread.

    - taken, by heading: the rudder that holds a course against the disturbance,
      -f_hat / b0 of the heading observer (it leaves out the turn's own rudder, so turns
      count too), averaged in 30 deg heading bins (forgetting over BIN_MEMORY_S), from
      `settle_s` on (the observer's start-up is left out). A turn sweeps headings the ship
      may not have held yet; on another heading the sea may take 15 deg more (the harder
      set, docs/results.md "Rudder on a straight line"), so a turn is budgeted against the
      worst bin it sweeps, or, where it sweeps no bin seen yet, the worst seen on its side;
    - spread: the applied rudder's wave part, its deviation from a `fast_s` low-pass,
      root-mean-square with time constant `tau_s`.

    `weight_s` is the time followed.
    """

    tau_s: float
    settle_s: float = 120.0
    fast_s: float = 20.0
    weight_s: float = 0.0
    _var: float = 0.0
    _fast: float = math.nan
    _sum: list[float] = field(default_factory=lambda: [0.0] * BINS)
    _w: list[float] = field(default_factory=lambda: [0.0] * BINS)

    def update(self, heading_rad: float, hold_rad: float, rudder_rad: float, dt_s: float) -> None:
        if not (math.isfinite(heading_rad) and math.isfinite(hold_rad) and math.isfinite(rudder_rad)
                and dt_s > 0.0):
            return
        if self.weight_s == 0.0:
            self._fast = rudder_rad
        self.weight_s += dt_s
        self._fast += min(dt_s / self.fast_s, 1.0) * (rudder_rad - self._fast)
        self._var += min(dt_s / self.tau_s, 1.0) * ((rudder_rad - self._fast) ** 2 - self._var)
        if self.weight_s < self.settle_s:
            return
        k = _bin(heading_rad)
        keep = math.exp(-dt_s / BIN_MEMORY_S)
        self._sum[k] = self._sum[k] * keep + hold_rad * dt_s
        self._w[k] = self._w[k] * keep + dt_s

    @property
    def std_rad(self) -> float:
        return math.sqrt(max(self._var, 0.0))

    def bin_mean_rad(self, heading_rad: float) -> float | None:
        """The mean hold rudder of heading's bin, None before it was seen (60 s)."""
        k = _bin(heading_rad)
        return self._sum[k] / self._w[k] if self._w[k] >= 60.0 else None

    def taken_rad(self, side: float, from_rad: float, sweep_rad: float) -> float:
        """The most the sea takes toward side over headings from_rad .. from_rad + sweep_rad.

        Bins the sweep has not seen count as the worst seen toward side (0 if none).
        """
        seen = [side * self._sum[k] / self._w[k] for k in range(BINS) if self._w[k] >= 60.0]
        worst = max(seen, default=0.0)
        steps = max(int(abs(sweep_rad) / math.radians(10.0)), 1)
        most = -math.inf
        for j in range(steps + 1):
            m = self.bin_mean_rad(from_rad + sweep_rad * j / steps)
            most = max(most, side * m if m is not None else worst)
        return most


def _bin(heading_rad: float) -> int:
    return int((heading_rad % (2.0 * math.pi)) / (2.0 * math.pi) * BINS) % BINS


def turn_taken_rad(est: ReserveEstimate, entry_rad: float, turn_rad: float, fitted: bool) -> float:
    """The rudder the sea takes against a turn: over its sweep on its side; an overshooting
    turn also sweeps OVERSHOOT_EXTRA_RAD past its leg and rejoins with a turn the other way."""
    side = 1.0 if turn_rad > 0.0 else -1.0
    if fitted:
        return est.taken_rad(side, entry_rad, turn_rad)
    main = est.taken_rad(side, entry_rad, turn_rad + side * OVERSHOOT_EXTRA_RAD)
    back = est.taken_rad(-side, entry_rad + turn_rad + side * OVERSHOOT_EXTRA_RAD, -side * OVERSHOOT_EXTRA_RAD)
    return max(main, back)


def in_turn_rad(taken_rad: float, factor: float, from_rad: float = 0.0) -> float:
    """What the sea takes in a turn from what the straights showed (taken_rad, > 0 toward the
    turn's side): `taken + (factor - 1) max(taken - from_rad, 0)`; from_rad 0 multiplies all
    of it (guidance.turn_reserve_turn_factor, turn_reserve_factor_from_deg)."""
    if taken_rad <= from_rad:
        return taken_rad
    return from_rad + factor * (taken_rad - from_rad)      # from_rad 0: exactly taken * factor


def turn_scale(turn_rad: float, taken_rad: float, std_rad: float, limit_rad: float,
               peak_rad: float, sigmas: float, margin_rad: float, max_scale: float) -> float:
    """The factor (>= 1) by which a turn's rudders must fall to fit the reserve (module doc).

    Args:
        turn_rad: the turn's signed course change (> 0 starboard, as rudder > 0).
        taken_rad: the rudder the sea takes toward the turn's side (> 0: on that side;
            ReserveEstimate.most_rad). std_rad: the waves' spread of the applied rudder.
        limit_rad: the rudder's angle limit. peak_rad: the most the turn's design asks.
        sigmas: spread multiples kept free. margin_rad: fixed margin to the limit.
        max_scale: the largest factor returned.
    """
    reserve = limit_rad - margin_rad - sigmas * std_rad - taken_rad
    if reserve >= peak_rad:
        return 1.0
    if reserve <= peak_rad / max_scale:
        return max_scale
    return peak_rad / reserve
