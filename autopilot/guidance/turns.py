"""Turns a ship can sail: curvature profiles from the design Nomoto model.

The planned track (autopilot.guidance.track) joins straight legs with these turns.

**Nomoto in space.** The design model `T r' + r = K delta` (paper Eq. 3 without f) with
`r = U kappa` and the usual speed scaling of the Nomoto indices (K proportional to U, T to
1/U; the non-dimensional K' = K L/U and T' = T U/L stay constant) becomes, in distance
`sigma` along the track,

    T_s dkappa/dsigma + kappa = c delta,     T_s = T U_d [m],   c = K / U_d [1/(m rad)],

independent of the speed (U_d: the speed at which K and T were identified). So the
steady turning radius at rudder delta is `1 / (c delta)` whatever speed the ship keeps in
the turn; for the MMG Yupeng (K = 0.048 1/s, T = 92.3 s at 7.2 m/s) this gives 573 m at
15 deg, where the simulated turning test measures 574 m at 60 % of the approach speed
(docs/controller.md, "Planned track").

**Turn profile.** A turn of |Delta| with peak curvature kappa_m = 1/R (or less for a small
turn) is three pieces, each `kappa(sigma) = a + b exp(-sigma / T_s)`:

- entry: the design model's response to a rudder step to `rho delta_m` (delta_m = kappa_m/c),
  cut when the curvature reaches kappa_m, after `sigma_t = T_s ln(rho / (rho - 1))`;
- arc: kappa_m for `(|Delta| - kappa_m sigma_t) / kappa_m` (none for a small turn);
- exit: the response to a step to `-(rho - 1) delta_m`, cut at kappa = 0, again after sigma_t.

The rudder this asks of the design model, `delta = (T_s kappa' + kappa) / c`, never exceeds
`rho delta_m` (the peak rudder) and never jumps by more than `rho delta_m`; the curvature is
continuous. The two transitions turn the ship by `kappa_m sigma_t` together, so a turn
smaller than that has no arc and a lower kappa_m (`kappa_m = |Delta| / sigma_t`): a small turn
is gentle, not a bang-bang of the full peak rudder.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from autopilot.configio import ConfigError

MIN_TURN_RAD = 1e-4          # smaller course changes are sailed as a straight line


@dataclass(frozen=True)
class TurnDesign:
    """What the planner needs of the ship: the spatial Nomoto model and the rudder budget.

    Design: arcs at `arc_rudder_rad` of steady rudder with transitions that ask at most
    `peak_rudder_rad`. Least: the smallest radius the planner may use where legs are short
    (`least_arc_rudder_rad`, transitions up to `least_peak_rudder_rad`); between the two
    both rudders are interpolated in the arc rudder.
    """

    curvature_gain_per_m_rad: float      # c = K / U_d [1/(m rad)]
    length_constant_m: float             # T_s = T U_d [m]
    arc_rudder_rad: float
    peak_rudder_rad: float
    least_arc_rudder_rad: float
    least_peak_rudder_rad: float
    radius_override_m: float = 0.0       # > 0: design radius (WP_TURN_RADIUS), >= least

    def __post_init__(self) -> None:
        if self.curvature_gain_per_m_rad <= 0.0 or self.length_constant_m <= 0.0:
            raise ConfigError("turn design: curvature gain and length constant must be > 0")
        if not 0.0 < self.arc_rudder_rad < self.peak_rudder_rad:
            raise ConfigError("turn design: expected 0 < arc rudder < peak rudder")
        if not self.arc_rudder_rad <= self.least_arc_rudder_rad < self.least_peak_rudder_rad:
            raise ConfigError("turn design: expected arc <= least arc < least peak rudder")
        if self.least_peak_rudder_rad < self.peak_rudder_rad:
            raise ConfigError("turn design: least peak rudder must be >= the design peak")
        if self.radius_override_m < 0.0:
            raise ConfigError("turn design: radius override must be >= 0")

    @staticmethod
    def from_nomoto(gain_per_s: float, time_constant_s: float, speed_mps: float,
                    arc_rudder_rad: float, peak_rudder_rad: float, least_arc_rudder_rad: float,
                    least_peak_rudder_rad: float, radius_override_m: float = 0.0) -> "TurnDesign":
        """Build from the time-domain Nomoto K [1/s], T [s] identified at speed_mps [m/s]."""
        if speed_mps <= 0.0:
            raise ConfigError("turn design: design speed must be > 0")
        return TurnDesign(gain_per_s / speed_mps, time_constant_s * speed_mps, arc_rudder_rad,
                          peak_rudder_rad, least_arc_rudder_rad, least_peak_rudder_rad,
                          radius_override_m)

    def scaled(self, factor: float) -> "TurnDesign":
        """The same design with every rudder divided by factor (>= 1: gentler turns).

        Radii (design, least, an override) grow by the factor; the transitions keep their
        length (rho is unchanged), so every rudder the turn asks falls by the factor.
        """
        if not factor >= 1.0:
            raise ValueError(f"turn design scale {factor}: expected >= 1")
        return TurnDesign(self.curvature_gain_per_m_rad, self.length_constant_m,
                          self.arc_rudder_rad / factor, self.peak_rudder_rad / factor,
                          self.least_arc_rudder_rad / factor, self.least_peak_rudder_rad / factor,
                          self.radius_override_m * factor)

    def radius_at(self, arc_rudder_rad: float) -> float:
        """Steady turning radius [m] of the design model at a rudder angle [rad]."""
        return 1.0 / (self.curvature_gain_per_m_rad * arc_rudder_rad)

    @property
    def least_radius_m(self) -> float:
        return self.radius_at(self.least_arc_rudder_rad)

    @property
    def design_radius_m(self) -> float:
        """The design radius: the override when set (never below the least), else the rule."""
        if self.radius_override_m > 0.0:
            return max(self.radius_override_m, self.least_radius_m)
        return self.radius_at(self.arc_rudder_rad)

    def peak_ratio(self, radius_m: float) -> float:
        """rho = peak rudder / arc rudder for an arc of radius_m (>= least radius)."""
        arc = 1.0 / (self.curvature_gain_per_m_rad * radius_m)
        if arc <= self.arc_rudder_rad:
            return self.peak_rudder_rad / self.arc_rudder_rad
        span = self.least_arc_rudder_rad - self.arc_rudder_rad
        lam = 1.0 if span <= 0.0 else min((arc - self.arc_rudder_rad) / span, 1.0)
        peak = self.peak_rudder_rad + lam * (self.least_peak_rudder_rad - self.peak_rudder_rad)
        return peak / min(arc, self.least_arc_rudder_rad)

    def transition_m(self, radius_m: float) -> float:
        """Length of each curvature transition of a turn at radius_m [m]."""
        rho = self.peak_ratio(radius_m)
        return self.length_constant_m * math.log(rho / (rho - 1.0))


@dataclass(frozen=True)
class Piece:
    """A stretch of track with kappa(sigma) = a + b exp(-sigma / tau), sigma in [0, length].

    Signs: kappa > 0 turns to starboard (the direction theta, clockwise from north, grows).
    """

    length_m: float
    a_per_m: float = 0.0
    b_per_m: float = 0.0
    tau_m: float = 1.0

    def kappa(self, sigma: np.ndarray | float) -> np.ndarray | float:
        return self.a_per_m + self.b_per_m * np.exp(-np.asarray(sigma) / self.tau_m)

    def dkappa(self, sigma: np.ndarray | float) -> np.ndarray | float:
        """d kappa / d sigma [1/m^2]."""
        return -self.b_per_m / self.tau_m * np.exp(-np.asarray(sigma) / self.tau_m)

    def theta(self, sigma: np.ndarray | float) -> np.ndarray | float:
        """Direction change from the piece's start [rad]."""
        s = np.asarray(sigma)
        return self.a_per_m * s + self.b_per_m * self.tau_m * (1.0 - np.exp(-s / self.tau_m))

    @property
    def turn_rad(self) -> float:
        return float(self.theta(self.length_m))


def piece_offsets(piece: Piece, sigmas: np.ndarray, theta0_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions along a piece relative to its start, for a start direction theta0.

    Lines and arcs are exact; exponential transitions are integrated with the trapezoid
    rule on a grid of at most 0.5 m (position error well below 1 mm per kilometre).

    Args:
        piece: the piece. sigmas: distances from its start [m], in [0, length].
        theta0_rad: direction at the start.
    Returns:
        (north offsets, east offsets) [m].
    """
    sigmas = np.asarray(sigmas, dtype=float)
    if piece.b_per_m == 0.0:
        k = piece.a_per_m
        if abs(k) * piece.length_m < 1e-9:
            return sigmas * math.cos(theta0_rad), sigmas * math.sin(theta0_rad)
        th = theta0_rad + k * sigmas
        return ((np.sin(th) - math.sin(theta0_rad)) / k, (math.cos(theta0_rad) - np.cos(th)) / k)
    steps = max(int(math.ceil(piece.length_m / 0.5)), 8)
    grid = np.linspace(0.0, piece.length_m, steps + 1)
    th = theta0_rad + piece.theta(grid)
    h = grid[1] - grid[0]
    cn = np.concatenate(([0.0], np.cumsum(0.5 * h * (np.cos(th[1:]) + np.cos(th[:-1])))))
    ce = np.concatenate(([0.0], np.cumsum(0.5 * h * (np.sin(th[1:]) + np.sin(th[:-1])))))
    return np.interp(sigmas, grid, cn), np.interp(sigmas, grid, ce)


@lru_cache(maxsize=4096)
def _end_local(piece: Piece) -> tuple[float, float]:
    """The piece's end relative to its start for a start direction 0 (north) [m]."""
    dn, de = piece_offsets(piece, np.array([piece.length_m]), 0.0)
    return float(dn[0]), float(de[0])


def piece_end(piece: Piece, theta0_rad: float) -> tuple[float, float]:
    """The piece's end relative to its start for a start direction theta0 [m] (cached)."""
    x, y = _end_local(piece)
    c, s = math.cos(theta0_rad), math.sin(theta0_rad)
    return x * c - y * s, x * s + y * c


def pieces_end(pieces: list[Piece], theta0_rad: float) -> tuple[float, float, float]:
    """End of a chain of pieces from (0, 0) with start direction theta0: (n, e, theta)."""
    n = e = 0.0
    th = theta0_rad
    for p in pieces:
        dn, de = piece_end(p, th)
        n += dn
        e += de
        th += p.turn_rad
    return n, e, th


@dataclass(frozen=True)
class TurnShape:
    """One planned turn in its own frame: entry at the origin heading along +x (north)."""

    turn_rad: float                 # signed course change (positive to starboard)
    radius_m: float                 # arc radius asked for
    peak_curvature_per_m: float     # kappa_m actually reached (< 1/R for a small turn)
    peak_ratio: float               # rho
    pieces: tuple[Piece, ...]
    end_n_m: float                  # displacement from entry to exit, along the entry direction
    end_e_m: float                  # ... and to its right

    @property
    def length_m(self) -> float:
        return sum(p.length_m for p in self.pieces)

    def tangent_lengths(self) -> tuple[float, float]:
        """(t_in, t_out): distances from the corner of the two tangent lines to entry and exit.

        inf when the turn cannot join two lines through one corner (|turn| near 180 deg).
        """
        if abs(self.turn_rad) < MIN_TURN_RAD:
            return 0.0, 0.0
        s = math.sin(self.turn_rad)
        if abs(s) < 1e-6:
            return math.inf, math.inf
        t_out = self.end_e_m / s
        t_in = self.end_n_m - t_out * math.cos(self.turn_rad)
        return t_in, t_out


def turn_shape(turn_rad: float, radius_m: float, design: TurnDesign) -> TurnShape:
    """The turn of turn_rad on an arc of radius_m with the design's transitions.

    Args:
        turn_rad: signed course change [rad], |turn| <= 2 pi (more than pi: a loop).
        radius_m: arc radius [m], > 0.
        design: the turn design (transition length constant, peak ratio).
    Returns:
        The shape; for |turn| < MIN_TURN_RAD no pieces.
    """
    a = abs(turn_rad)
    if a < MIN_TURN_RAD:
        return TurnShape(turn_rad, radius_m, 0.0, 0.0, (), 0.0, 0.0)
    sgn = 1.0 if turn_rad > 0.0 else -1.0
    rho = design.peak_ratio(radius_m)
    tau = design.length_constant_m
    sig_t = tau * math.log(rho / (rho - 1.0))
    k_m = min(1.0 / radius_m, a / sig_t)
    arc_len = max(a - k_m * sig_t, 0.0) / k_m
    pieces = [Piece(sig_t, sgn * rho * k_m, -sgn * rho * k_m, tau)]
    if arc_len > 1e-9:
        pieces.append(Piece(arc_len, sgn * k_m))
    pieces.append(Piece(sig_t, -sgn * (rho - 1.0) * k_m, sgn * rho * k_m, tau))
    n, e, _ = pieces_end(pieces, 0.0)
    return TurnShape(turn_rad, radius_m, k_m, rho, tuple(pieces), n, e)


def rudder_profile(pieces: tuple[Piece, ...] | list[Piece], design: TurnDesign,
                   step_m: float = 1.0) -> np.ndarray:
    """Rudder [rad] the design model needs along the pieces: (T_s kappa' + kappa) / c."""
    out = []
    for p in pieces:
        sig = np.arange(0.0, p.length_m, step_m)
        out.append((design.length_constant_m * p.dkappa(sig) + p.kappa(sig))
                   / design.curvature_gain_per_m_rad)
    return np.concatenate(out) if out else np.zeros(0)
