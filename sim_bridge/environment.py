"""Wind, second-order wave drift and current, as functions of time (docs/vessels.md, "Environment").

Conventions (those of the MMG standard, sim_bridge/mmg.py): earth angles clockwise from
north; loads in body axes about midship, X forward, Y to starboard, N bow-to-starboard.

- Wind (paper Eq. 25) comes FROM `direction_from(t)`; coefficients from Blendermann
  (1994, J. Wind Eng. Ind. Aerodyn. 51, 339-351) as implemented in Fossen's Marine Systems
  Simulator (MSS, `GNC/blendermann94.m`), with the vessel's `windage:` row. The
  apparent wind uses the ship's velocity over ground.
- Waves (paper Eq. 26) with g and L^2 restored, so that it is dimensionally consistent
  (docs/vessels.md, "Environment"). The paper's "encounter angle" chi is read as mu = psi_wave_to - psi, the propagation direction relative
  to the heading (0 = following, 180 deg = head seas); with `reference: heading`
  (default, the paper's literal reading) chi(t) is that relative angle; with
  `reference: earth` chi(t) is the earth-fixed propagation direction and
  mu = chi - psi. Amplitude is a scenario choice (default 1.0 m, H = 2 m).
- Current flows TOWARDS `direction_to(t)`; it moves the ship through the kinematics
  (water-relative state, exact for a uniform current: Fossen 2011, "Handbook of Marine
  Craft Hydrodynamics and Motion Control").

Randomness: optional wind gusts, a first-order Gauss-Markov speed perturbation driven
by the `np.random.Generator` passed in (seed from the scenario), advanced once per step.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numba import njit

from autopilot.configio import ConfigError
from autopilot.units import G_MPS2
from sim_bridge.mmg import ExternalLoads, ShipState
from sim_bridge.vessel import VesselParams, Windage

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Sinusoid:
    """Angle schedule mean + amplitude sin(omega t) [deg, deg, rad/s] (the paper's form)."""

    mean_deg: float = 0.0
    amplitude_deg: float = 0.0
    omega_rad_s: float = 0.0

    def at(self, t_s: float) -> float:
        """Angle at time t_s [rad]."""
        return math.radians(self.mean_deg + self.amplitude_deg * math.sin(self.omega_rad_s * t_s))


@dataclass(frozen=True)
class WindConfig:
    """Paper: 10 m/s from 30 sin(0.02 t) + 45 deg."""

    enabled: bool = False
    speed_mps: float = 10.0
    direction_from: Sinusoid = field(default_factory=lambda: Sinusoid(45.0, 30.0, 0.02))
    gust_std_mps: float = 0.0        # 0 = no gusts (deterministic)
    gust_time_constant_s: float = 30.0

    def __post_init__(self) -> None:
        if self.speed_mps < 0.0 or self.gust_std_mps < 0.0 or self.gust_time_constant_s <= 0.0:
            raise ConfigError("wind: speed_mps, gust_std_mps >= 0 and gust_time_constant_s > 0")


@dataclass(frozen=True)
class WaveConfig:
    """Paper: lambda = 83 m, encounter angle 135 - 30 sin(0.02 t) deg; amplitude our choice."""

    enabled: bool = False
    length_m: float = 83.0
    amplitude_m: float = 1.0         # DECISION (paper gives none): H = 2 m, docs/vessels.md
    encounter_angle: Sinusoid = field(default_factory=lambda: Sinusoid(135.0, -30.0, 0.02))
    reference: Literal["heading", "earth"] = "heading"

    def __post_init__(self) -> None:
        if self.length_m <= 0.0 or self.amplitude_m < 0.0:
            raise ConfigError("waves: length_m > 0 and amplitude_m >= 0 expected")


@dataclass(frozen=True)
class CurrentConfig:
    """Paper: 1.0 m/s towards 10 sin(0.005 t) + 45 deg."""

    enabled: bool = False
    speed_mps: float = 1.0
    direction_to: Sinusoid = field(default_factory=lambda: Sinusoid(45.0, 10.0, 0.005))


@dataclass(frozen=True)
class EnvironmentConfig:
    """YAML section `environment:` of a scenario (all parts disabled by default: calm water)."""

    wind: WindConfig = field(default_factory=WindConfig)
    waves: WaveConfig = field(default_factory=WaveConfig)
    current: CurrentConfig = field(default_factory=CurrentConfig)


def relative_wind(speed_mps: float, from_rad: float, psi_rad: float,
                  u_ground_mps: float, v_ground_mps: float) -> tuple[float, float]:
    """Apparent wind speed and angle (from the ship's velocity over ground).

    Args:
        speed_mps: true wind speed. from_rad: direction the true wind comes FROM (earth).
        psi_rad: heading. u_ground_mps, v_ground_mps: ship velocity over ground, body axes.
    Returns:
        (V_A [m/s], gamma_A [rad]): gamma_A is where the apparent wind comes from relative
        to the bow, 0 = head wind, +pi/2 = from starboard.
    """
    ax = -speed_mps * math.cos(from_rad - psi_rad) - u_ground_mps
    ay = -speed_mps * math.sin(from_rad - psi_rad) - v_ground_mps
    return math.hypot(ax, ay), math.atan2(-ay, -ax)


def blendermann_coefficients(gamma_rad: float, w: Windage,
                             length_overall_m: float) -> tuple[float, float, float]:
    """Blendermann (1994) C_X, C_Y, C_N as in MSS (C_N with |gamma| so that it is odd).

    Args:
        gamma_rad: apparent wind angle (from), 0 = head wind, +pi/2 from starboard.
        w: windage row. length_overall_m: L_oa [m] (lever of C_N).
    Returns:
        (C_X, C_Y, C_N): C_X < 0 for head wind, C_Y < 0 for wind from starboard, C_N odd.
    """
    c_dl = w.c_dl_bow if abs(gamma_rad) <= 0.5 * math.pi else w.c_dl_stern
    c_dl_ratio = c_dl * w.frontal_area_m2 / w.lateral_area_m2 if w.lateral_area_m2 > 0 else 0.0
    s2 = math.sin(2.0 * gamma_rad) ** 2
    den = 1.0 - 0.5 * w.delta_b * (1.0 - c_dl_ratio / w.c_dt) * s2
    c_x = -c_dl * math.cos(gamma_rad) / den
    c_y = -w.c_dt * math.sin(gamma_rad) / den
    c_n = (w.centroid_forward_m / length_overall_m - 0.18 * (abs(gamma_rad) - 0.5 * math.pi)) * c_y
    return c_x, c_y, c_n


def wind_loads(v_a_mps: float, gamma_rad: float, params: VesselParams) -> tuple[float, float, float]:
    """Wind force and moment about midship (paper Eq. 25 with Blendermann coefficients).

    Returns:
        (X [N], Y [N], N [N m]).
    """
    w = params.windage
    l_oa = params.length_overall_m
    c_x, c_y, c_n = blendermann_coefficients(gamma_rad, w, l_oa)
    q = 0.5 * w.rho_air_kg_m3 * v_a_mps * v_a_mps
    return q * w.frontal_area_m2 * c_x, q * w.lateral_area_m2 * c_y, q * w.lateral_area_m2 * l_oa * c_n


def wave_drift_coefficients(lambda_over_l: float) -> tuple[float, float, float]:
    """Daidola et al. (1986) polynomials C_Xw, C_Yw, C_Nw (as used with the paper's Eq. 26), lam/L clipped to [0.2, 1.2]."""
    x = min(max(lambda_over_l, 0.2), 1.2)
    return (0.05 - 0.2 * x + 0.75 * x * x - 0.51 * x ** 3,
            0.46 + 6.83 * x - 15.65 * x * x + 8.44 * x ** 3,
            -0.11 + 0.68 * x - 0.79 * x * x + 0.21 * x ** 3)


def wave_drift_loads(amplitude_m: float, length_m: float, mu_rad: float,
                     params: VesselParams) -> tuple[float, float, float]:
    """Mean second-order wave drift (paper Eq. 26 with g and L^2 restored).

    Args:
        amplitude_m: wave amplitude a = H/2. length_m: wave length. mu_rad: propagation
            direction relative to the heading (0 following, pi head seas).
    Returns:
        (X [N], Y [N], N [N m]): head seas give X < 0, waves travelling to port
        (mu = -pi/2) give Y < 0.
    """
    L = params.principal.length_m
    cx, cy, cn = wave_drift_coefficients(length_m / L)
    q = 0.5 * params.principal.rho_kg_m3 * G_MPS2 * L * amplitude_m * amplitude_m
    return q * math.cos(mu_rad) * cx, q * math.sin(mu_rad) * cy, q * L * math.sin(mu_rad) * cn


class Environment:
    """Time-varying wind, waves and current for one scenario.

    Args:
        cfg: the scenario's `environment:` section. rng: seeded generator (gusts).
    """

    def __init__(self, cfg: EnvironmentConfig, rng: np.random.Generator | None = None) -> None:
        self.cfg = cfg
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.gust_mps = 0.0
        self._const_cache: tuple | None = None      # loads_of's constants (see _constants)

    def advance(self, t_s: float, dt: float) -> None:
        """Advance the random gust state by dt (exact discretisation of Gauss-Markov)."""
        w = self.cfg.wind
        if w.enabled and w.gust_std_mps > 0.0:
            a = math.exp(-dt / w.gust_time_constant_s)
            self.gust_mps = a * self.gust_mps + w.gust_std_mps * math.sqrt(1.0 - a * a) * float(
                self.rng.standard_normal())

    def current_ne(self, t_s: float) -> tuple[float, float]:
        """Current velocity (north, east) [m/s] at t_s."""
        c = self.cfg.current
        if not c.enabled:
            return 0.0, 0.0
        d = c.direction_to.at(t_s)
        return c.speed_mps * math.cos(d), c.speed_mps * math.sin(d)

    def wave_mu(self, t_s: float, psi_rad: float) -> float:
        """Wave propagation direction relative to the heading [rad] (see module doc)."""
        wv = self.cfg.waves
        chi = wv.encounter_angle.at(t_s)
        return chi if wv.reference == "heading" else chi - psi_rad

    def loads(self, t_s: float, state: ShipState, params: VesselParams) -> ExternalLoads:
        """Loads about midship and current at t_s for the given state (held over a step)."""
        return self.loads_of(t_s, state.u_mps, state.v_mps, state.psi_rad, params)

    def loads_of(self, t_s: float, u_mps: float, v_mps: float, psi_rad: float,
                 params: VesselParams) -> ExternalLoads:
        """`loads` from the state's numbers: water-relative u, v [m/s] and heading [rad].

        The simulator's per-step call: relative_wind, wind_loads (with
        blendermann_coefficients) and wave_drift_loads inlined in the compiled `_loads`,
        their constant factors computed once per (configuration, vessel) (`_constants`);
        every product is the functions' own, in their order, so the loads are the same
        numbers (tests/sim_bridge/test_environment.py).
        """
        x, y, n, cn, ce = _loads(self._constants(params), t_s, u_mps, v_mps, psi_rad,
                                 self.gust_mps)
        return ExternalLoads(x, y, n, cn, ce)

    def _constants(self, params: VesselParams) -> np.ndarray:
        """loads_of's constants for this configuration and vessel, computed again whenever
        either is another object than last time (both are frozen dataclasses)."""
        key = (self.cfg, params)
        cached = self._const_cache
        if cached is not None and cached[0][0] is key[0] and cached[0][1] is key[1]:
            return cached[1]
        cur, w, wv = self.cfg.current, self.cfg.wind, self.cfg.waves
        win = params.windage
        l_oa = params.length_overall_m

        def side(c_dl: float) -> tuple[float, float, float]:     # blendermann's c_dl terms
            ratio = c_dl * win.frontal_area_m2 / win.lateral_area_m2 if win.lateral_area_m2 > 0 else 0.0
            return -c_dl, -win.c_dt, 0.5 * win.delta_b * (1.0 - ratio / win.c_dt)

        wave = (0.0, 0.0, 0.0, 0.0, 0.0)
        if wv.enabled:                  # wave_drift_loads' factors
            L = params.principal.length_m
            cx, cy, cn = wave_drift_coefficients(wv.length_m / L)
            q = 0.5 * params.principal.rho_kg_m3 * G_MPS2 * L * wv.amplitude_m * wv.amplitude_m
            wave = (q, q * L, cx, cy, cn)
        sin3 = lambda a: (a.mean_deg, a.amplitude_deg, a.omega_rad_s)  # noqa: E731
        # in the order `_loads` unpacks them (flags as 1.0 / 0.0)
        value = np.array((float(cur.enabled), cur.speed_mps, *sin3(cur.direction_to),
                          float(w.enabled), w.speed_mps, *sin3(w.direction_from),
                          *side(win.c_dl_bow), *side(win.c_dl_stern),
                          win.frontal_area_m2, win.lateral_area_m2, l_oa, 0.5 * win.rho_air_kg_m3,
                          win.centroid_forward_m / l_oa,
                          float(wv.enabled), *sin3(wv.encounter_angle),
                          float(wv.reference == "heading"), *wave), dtype=float)
        self._const_cache = (key, value)
        return value


@njit("UniTuple(float64, 5)(float64[::1], float64, float64, float64, float64, float64)", cache=True)
def _loads(k: np.ndarray, t_s: float, u_mps: float, v_mps: float, psi_rad: float,
           gust_mps: float) -> tuple[float, float, float, float, float]:
    """Environment.loads_of's numbers (compiled, docs/architecture.md "Compiled kernels"):
    (X [N], Y [N], N [N m], current north, east [m/s]) from the constants k of `_constants`."""
    (cur_on, cur_speed, cd0, cd1, cd2, wind_on, wind_speed, wf0, wf1, wf2,
     bow_dl, bow_dt, bow_k, stern_dl, stern_dt, stern_k,
     frontal, lateral, l_oa, half_rho_air, xf_over_loa,
     waves_on, wd0, wd1, wd2, heading_ref, wq, wqL, wcx, wcy, wcn) = k
    if cur_on != 0.0:
        d = math.radians(cd0 + cd1 * math.sin(cd2 * t_s))
        cn, ce = cur_speed * math.cos(d), cur_speed * math.sin(d)
    else:
        cn = ce = 0.0
    psi = psi_rad
    c, s = math.cos(psi), math.sin(psi)
    x = y = n = 0.0
    if wind_on != 0.0:
        # ground velocity in body axes = water-relative + current
        ug = u_mps + cn * c + ce * s
        vg = v_mps - cn * s + ce * c
        # relative_wind
        speed = wind_speed + gust_mps
        rel = math.radians(wf0 + wf1 * math.sin(wf2 * t_s)) - psi
        ax = -speed * math.cos(rel) - ug
        ay = -speed * math.sin(rel) - vg
        va, gam = math.hypot(ax, ay), math.atan2(-ay, -ax)
        # blendermann_coefficients and wind_loads
        if abs(gam) <= 0.5 * math.pi:
            neg_c_dl, neg_c_dt, den_k = bow_dl, bow_dt, bow_k
        else:
            neg_c_dl, neg_c_dt, den_k = stern_dl, stern_dt, stern_k
        den = 1.0 - den_k * math.sin(2.0 * gam) ** 2
        c_y = neg_c_dt * math.sin(gam) / den
        c_n = (xf_over_loa - 0.18 * (abs(gam) - 0.5 * math.pi)) * c_y
        q = half_rho_air * va * va
        x, y, n = x + q * frontal * (neg_c_dl * math.cos(gam) / den), y + q * lateral * c_y, \
            n + q * lateral * l_oa * c_n
    if waves_on != 0.0:
        chi = math.radians(wd0 + wd1 * math.sin(wd2 * t_s))
        mu = chi if heading_ref != 0.0 else chi - psi
        sm = math.sin(mu)
        x, y, n = x + wq * math.cos(mu) * wcx, y + wq * sm * wcy, n + wqL * sm * wcn
    return x, y, n, cn, ce
