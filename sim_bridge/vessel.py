"""Vessel files: MMG coefficients, servo limits and windage, validated into frozen dataclasses.

A vessel file (`configs/vessels/*.yaml`) has the top-level sections

- `name`, `principal`, `added_mass`, `hull`, `propeller`, `rudder`, `windage`, `servo`.

Non-dimensional coefficients (keys ending in `_nd`, or the hull/added-mass derivative
names) are MMG primes as defined by the MMG standard (Yasukawa & Yoshimura 2015,
sim_bridge/mmg.py) and docs/vessels.md (forces by 0.5 rho L d U^2, moments by 0.5 rho L^2 d U^2, masses by 0.5 rho L^2 d,
inertias by 0.5 rho L^4 d). Everything else carries its unit in its name.

The `servo:` section has exactly the shape of `autopilot.types.ServoLimits`
(`angle_max_deg`, `rate_max_deg_s`), so other parts can load it on its own with
`load_dataclass(ServoLimits, path, "servo")`.

Self-propulsion: unless `propeller.revolutions_rps` is given, n_P is solved so that
X_H + X_P = 0 at u = service speed, v = r = 0, delta = 0 (the MMG standard keeps n_P
constant during a manoeuvre, at the self-propulsion point; K_T is quadratic in J, so the balance is a quadratic in n_P with a closed-form root).
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from autopilot.configio import ConfigError, from_mapping, load_yaml
from autopilot.types import ServoLimits

log = logging.getLogger(__name__)

SEA_WATER_RHO_KG_M3 = 1025.0     # sea water density (the vessels' default)
AIR_RHO_KG_M3 = 1.225            # air density at sea level, 15 C (ISA)


@dataclass(frozen=True)
class Principal:
    """Main particulars; x_G about midship, positive forward."""

    length_m: float = 7.0            # L_pp
    beam_m: float = 1.27
    draft_m: float = 0.46
    volume_m3: float = 3.27          # displaced volume; m = rho * volume
    x_g_m: float = 0.25              # centre of gravity forward of midship
    block_coefficient: float = 0.81  # C_b, used only by estimation formulas
    rho_kg_m3: float = SEA_WATER_RHO_KG_M3   # water density
    k_zz_over_l: float = 0.25        # yaw radius of gyration / L_pp (I_zG = m k_zz^2)
    service_speed_mps: float = 1.179  # U_0: approach speed, self-propulsion point
    length_overall_m: float | None = None  # for windage; defaults to length_m

    def __post_init__(self) -> None:
        for name in ("length_m", "beam_m", "draft_m", "volume_m3", "rho_kg_m3",
                     "k_zz_over_l", "service_speed_mps"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"principal.{name}={getattr(self, name)}: expected > 0")


@dataclass(frozen=True)
class AddedMass:
    """Added masses, MMG primes (m_x' = m_x / (0.5 rho L^2 d), J_z' = J_z / (0.5 rho L^4 d))."""

    m_x: float = 0.022
    m_y: float = 0.223
    j_z: float = 0.011


@dataclass(frozen=True)
class Hull:
    """Hull force derivatives, MMG primes about midship (the MMG standard's hull polynomials).

    Cubic MMG polynomial plus optional |.| terms (coefficients of v'|v'| and r'|r'|) of
    the drift-angle form of Kijima, Katsuno, Nakiri & Furukawa (1990), "On the manoeuvring
    performance of a ship with the parameter of loading condition", J. Soc. Nav. Archit.
    Jpn. 168, 141-148; zero |.| terms give the MMG standard form.
    """

    r_0: float = 0.022               # straight-running resistance coefficient R_0'
    x_vv: float = -0.040
    x_vr: float = 0.002
    x_rr: float = 0.011
    x_vvvv: float = 0.771
    y_v: float = -0.315
    y_r: float = 0.083
    y_vvv: float = -1.607
    y_vvr: float = 0.379
    y_vrr: float = -0.391
    y_rrr: float = 0.008
    y_vabsv: float = 0.0             # Kijima Y_v|v|'
    y_rabsr: float = 0.0             # Kijima Y_r|r|'
    n_v: float = -0.137
    n_r: float = -0.049
    n_vvv: float = -0.030
    n_vvr: float = -0.294
    n_vrr: float = 0.055
    n_rrr: float = -0.013
    n_vabsv: float = 0.0             # Kijima N_v|v|'
    n_rabsr: float = 0.0             # Kijima N_r|r|'


@dataclass(frozen=True)
class Propeller:
    """Propeller and its wake (the MMG standard; wake law `c1c2` or `exp`, docs/vessels.md)."""

    diameter_m: float = 0.216
    t_p: float = 0.220               # thrust deduction
    w_p0: float = 0.40               # wake fraction in straight running
    k_0: float = 0.2931              # K_T = k_0 + k_1 J + k_2 J^2
    k_1: float = -0.2753
    k_2: float = -0.1385
    x_p_nd: float = -0.48            # x_P' (position / L)
    wake_model: Literal["c1c2", "exp"] = "c1c2"   # c1c2: MMG standard; exp: w_P0 exp(-4 beta_P^2)
    c_1: float = 2.0
    c_2_pos: float = 1.6             # C_2 for beta_P > 0
    c_2_neg: float = 1.1             # C_2 for beta_P <= 0
    revolutions_rps: float | None = None  # n_P; None = solve self-propulsion at service speed

    def __post_init__(self) -> None:
        if not self.diameter_m > 0.0:
            raise ConfigError(f"propeller.diameter_m={self.diameter_m}: expected > 0")
        if self.revolutions_rps is not None and not self.revolutions_rps > 0.0:
            raise ConfigError(f"propeller.revolutions_rps={self.revolutions_rps}: expected > 0")


@dataclass(frozen=True)
class Rudder:
    """Rudder and hull-rudder interaction (the MMG standard's rudder model)."""

    area_m2: float = 0.0539          # A_R
    span_m: float = 0.345            # H_R; eta = D_P / H_R
    t_r: float = 0.387
    a_h: float = 0.312
    x_h_nd: float = -0.464           # x_H'
    x_r_nd: float = -0.5             # x_R'
    gamma_r_neg: float = 0.395       # gamma_R for beta_R < 0
    gamma_r_pos: float = 0.640       # gamma_R for beta_R >= 0
    l_r_nd: float = -0.710           # l_R'
    epsilon: float = 1.09            # (1 - w_R) / (1 - w_P)
    kappa: float = 0.50
    f_alpha: float = 2.747           # normal-force lift gradient

    def __post_init__(self) -> None:
        if not (self.area_m2 > 0.0 and self.span_m > 0.0):
            raise ConfigError("rudder.area_m2 and rudder.span_m must be > 0")


@dataclass(frozen=True)
class Windage:
    """Above-water areas and the Blendermann (1994) coefficients (sim_bridge/environment.py).

    Default row: "cargo vessel, loaded" of Blendermann's table as given in MSS.
    """

    frontal_area_m2: float = 0.0     # A_F
    lateral_area_m2: float = 0.0     # A_L
    centroid_forward_m: float = 0.0  # s_L: centroid of A_L forward of midship
    c_dt: float = 0.85               # transverse drag coefficient
    c_dl_bow: float = 0.65           # longitudinal, wind from ahead (|gamma| <= 90 deg)
    c_dl_stern: float = 0.55         # longitudinal, wind from astern
    delta_b: float = 0.40            # cross-force parameter
    rho_air_kg_m3: float = AIR_RHO_KG_M3


@dataclass(frozen=True)
class VesselParams:
    """Everything the MMG simulator needs for one ship (see module doc for the YAML shape)."""

    name: str = "vessel"
    principal: Principal = field(default_factory=Principal)
    added_mass: AddedMass = field(default_factory=AddedMass)
    hull: Hull = field(default_factory=Hull)
    propeller: Propeller = field(default_factory=Propeller)
    rudder: Rudder = field(default_factory=Rudder)
    windage: Windage = field(default_factory=Windage)
    servo: ServoLimits = field(default_factory=ServoLimits)
    notes: str = ""                  # free text: provenance, decisions (see docs/vessels.md)

    @property
    def mass_kg(self) -> float:
        return self.principal.rho_kg_m3 * self.principal.volume_m3

    @property
    def propeller_rps(self) -> float:
        """n_P [rev/s]: the configured value, else the self-propulsion solution."""
        if self.propeller.revolutions_rps is not None:
            return self.propeller.revolutions_rps
        return self_propulsion_rps(self, self.principal.service_speed_mps)

    @property
    def length_overall_m(self) -> float:
        lo = self.principal.length_overall_m
        return self.principal.length_m if lo is None else lo


def self_propulsion_rps(params: VesselParams, speed_mps: float) -> float:
    """Propeller revolutions for X_H + X_P = 0 in straight running at speed_mps (self-propulsion).

    With J = u (1 - w_P0) / (n D) the thrust (1 - t_P) rho D^4 (k_0 n^2 + k_1 a n / D
    + k_2 a^2 / D^2), a = u (1 - w_P0), must equal the resistance 0.5 rho L d u^2 R_0':
    a quadratic in n whose positive root is returned.

    Args:
        params: vessel. speed_mps: straight-running speed [m/s], > 0.
    Returns:
        n_P [rev/s].
    Raises:
        ConfigError: no positive root (e.g. k_0 <= 0 or negative resistance).
    """
    pr, pp, hull = params.principal, params.propeller, params.hull
    rho, dia = pr.rho_kg_m3, pp.diameter_m
    resistance_n = 0.5 * rho * pr.length_m * pr.draft_m * speed_mps ** 2 * hull.r_0
    a_over_d = speed_mps * (1.0 - pp.w_p0) / dia
    qa = pp.k_0
    qb = pp.k_1 * a_over_d
    qc = pp.k_2 * a_over_d ** 2 - resistance_n / ((1.0 - pp.t_p) * rho * dia ** 4)
    disc = qb * qb - 4.0 * qa * qc
    if qa <= 0.0 or disc < 0.0:
        raise ConfigError(f"{params.name}: no self-propulsion solution at {speed_mps} m/s")
    n = (-qb + math.sqrt(disc)) / (2.0 * qa)
    if n <= 0.0:
        raise ConfigError(f"{params.name}: self-propulsion gives n_P={n} <= 0")
    return n


def load_vessel(path: str | Path) -> VesselParams:
    """Load and validate a vessel file.

    Args:
        path: YAML file (see module doc).
    Returns:
        The frozen VesselParams.
    Raises:
        ConfigError: unreadable file, unknown key (message names file and dotted key),
            wrong type or out-of-range value.
    """
    data = load_yaml(path)
    params = from_mapping(VesselParams, data, f"{path}: vessel")
    log.debug("loaded vessel %s from %s, n_P = %.4f rps", params.name, path, params.propeller_rps)
    return params


def with_changes(params: VesselParams, **sections: dict[str, float]) -> VesselParams:
    """Return a copy with some fields of some sections replaced (calibration, tests).

    Example: `with_changes(p, hull={"n_r": -0.05}, principal={"service_speed_mps": 3.7})`.
    """
    kw = {name: dataclasses.replace(getattr(params, name), **changes)
          for name, changes in sections.items()}
    return dataclasses.replace(params, **kw)
