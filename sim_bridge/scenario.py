"""The simulator's sections of a scenario file, its sensors, and the simulator it builds.

One home for what both runners need: `hil run --lockstep` (hil/lockstep.py, one process)
and `sim-bridge sitl` (sim_bridge/sitl.py, the simulator process of a SITL run) read the
same scenario sections into these classes, build the ship with `build_simulator` and
draw the sensors with `sense`, so both see the same ship and the same noise sequence.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from autopilot.configio import ConfigError, from_mapping, load_yaml, replace_dotted
from autopilot.geo import LocalFrame
from autopilot.types import NavState
from autopilot.units import wrap_pi
from sim_bridge.mmg import ShipState
from sim_bridge.simulator import VesselSimulator
from sim_bridge.vessel import load_vessel

# Scenario keys owned by other parts (hil: mission, scoring; autopilot: controller).
FOREIGN_KEYS = ("name", "waypoints", "after_finish_s", "scoring", "controller")


@dataclass(frozen=True)
class InitialState:
    """Ship state at t = 0 (scenario section `initial:`)."""

    north_m: float = 0.0
    east_m: float = 0.0
    heading_deg: float = 0.0
    u_mps: float = 7.2
    v_mps: float = 0.0
    r_deg_s: float = 0.0
    rudder_deg: float = 0.0


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the simulated sensors' noise (scenario section `sensors:`)."""

    heading_deg: float = 0.0
    yaw_rate_deg_s: float = 0.0
    position_m: float = 0.0
    sog_mps: float = 0.0
    cog_deg: float = 0.0


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the local frame's origin (north 0, east 0), WGS-84 [deg].

    Default: in the Yellow Sea south-east of Dalian, where the paper's ship (Yupeng, the
    Dalian Maritime University training ship) sails; the paper mission stays at sea.
    """

    lat_deg: float = 38.60
    lon_deg: float = 121.90

    def __post_init__(self) -> None:
        LocalFrame(self.lat_deg, self.lon_deg)      # range check


@dataclass(frozen=True)
class SimScenario:
    """What the simulator reads from a scenario file (see module doc)."""

    vessel: str                                  # path, relative to the scenario file
    seed: int = 1
    duration_s: float = 5000.0                   # simulated; the loop ends here
    plant_step_s: float = 0.1
    controller_period_s: float = 0.1             # the sensors' sample period
    propeller_rps: float | None = None
    initial: InitialState = field(default_factory=InitialState)
    sensors: SensorNoise = field(default_factory=SensorNoise)
    environment: dict[str, Any] = field(default_factory=dict)
    origin: GeoOrigin = field(default_factory=GeoOrigin)
    base_dir: str = "."

    def __post_init__(self) -> None:
        if self.plant_step_s <= 0.0 or self.controller_period_s < self.plant_step_s:
            raise ConfigError("plant_step_s must be > 0 and controller_period_s >= plant_step_s")
        ratio = self.controller_period_s / self.plant_step_s
        if abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError("controller_period_s must be a whole multiple of plant_step_s")
        if self.duration_s <= 0.0:
            raise ConfigError(f"duration_s={self.duration_s}: expected > 0")

    @property
    def vessel_path(self) -> Path:
        return (Path(self.base_dir) / self.vessel).resolve()

    @property
    def substeps(self) -> int:
        """Plant steps per sensor sample."""
        return int(round(self.controller_period_s / self.plant_step_s))


def load_sim_scenario(path: str | Path, sets: list[tuple[str, Any]] | None = None) -> SimScenario:
    """Read the simulator's sections of a scenario file, with --set overrides.

    Raises:
        ConfigError: unknown key in the simulator's sections, wrong type, bad value.
    """
    p = Path(path)
    data = load_yaml(p)
    for key, value in sets or []:
        data = replace_dotted(data, key, value)
    for key in FOREIGN_KEYS:
        data.pop(key, None)
    data.setdefault("base_dir", str(p.parent))
    return from_mapping(SimScenario, data, f"{p}:")


# -- sensors and the simulated ship ---------------------------------------------------------

_last_noise: tuple = (None, None)       # (SensorNoise, its scales): sense's one-entry cache


def _noise_scales(noise: SensorNoise) -> np.ndarray | None:
    """Standard deviations of the sensors with noise, in the order `sense` draws them
    (north, east, heading, yaw rate, SOG, COG; position counts twice); None: no noise.

    Kept for the last SensorNoise object seen (frozen: the same object, the same scales),
    as hashing it for an lru_cache would cost more than the draw it serves.
    """
    global _last_noise
    last = _last_noise                  # read once: another thread may replace it
    if noise is last[0]:
        return last[1]
    scales = _scales_of(noise)
    _last_noise = (noise, scales)
    return scales


def _scales_of(noise: SensorNoise) -> np.ndarray | None:
    sds = [sd for sd, on in ((noise.position_m, noise.position_m > 0.0),
                             (noise.position_m, noise.position_m > 0.0),
                             (noise.heading_deg, noise.heading_deg > 0.0),
                             (noise.yaw_rate_deg_s, noise.yaw_rate_deg_s > 0.0),
                             (noise.sog_mps, noise.sog_mps > 0.0),
                             (noise.cog_deg, noise.cog_deg > 0.0)) if on]
    return np.array(sds, dtype=float) if sds else None


def sense(sim: VesselSimulator, stamp_s: float, noise: SensorNoise,
          rng: np.random.Generator) -> NavState:
    """Simulated sensors: position, heading, yaw rate, SOG/COG with seeded noise.

    Both runners (hil.lockstep and sim_bridge.sitl) call this one function with the
    scenario's generator, so a SITL run and a lockstep run see the same noise sequence.

    Args:
        sim: the simulator. stamp_s: sample time [s]. noise: standard deviations.
        rng: the scenario's generator (shared with the environment's gusts).
    Returns:
        The measured state (local frame; u/v not measured).
    """
    _, _, r, n_m, e_m, psi = sim.state_values
    vn, ve = sim.ground_velocity_ne()
    sog, cog = math.hypot(vn, ve), math.atan2(ve, vn)
    scales = _noise_scales(noise)
    if scales is not None:
        # one draw for all sensors: standard normals in the order below, scaled; the same
        # numbers as one rng.normal(0, sd) per sensor (tests/sim_bridge/test_scenario_sense.py)
        z = iter((rng.standard_normal(len(scales)) * scales).tolist())
        if noise.position_m > 0.0:
            n_m += next(z)
            e_m += next(z)
        if noise.heading_deg > 0.0:
            psi += math.radians(next(z))
        if noise.yaw_rate_deg_s > 0.0:
            r += math.radians(next(z))
        if noise.sog_mps > 0.0:
            sog = abs(sog + next(z))
        if noise.cog_deg > 0.0:
            cog += math.radians(next(z))
    return NavState(stamp_s, n_m, e_m, wrap_pi(psi), sog, wrap_pi(cog), yaw_rate_rad_s=r)


class SimulatorSpec(Protocol):
    """The fields build_simulator reads: SimScenario here, hil.scenario.Scenario in lockstep."""

    environment: dict[str, Any]
    initial: InitialState
    plant_step_s: float
    propeller_rps: float | None

    @property
    def vessel_path(self) -> Path: ...


def build_simulator(sc: SimulatorSpec, rng: np.random.Generator) -> VesselSimulator:
    """VesselSimulator of the scenario: vessel, environment (drawn from rng), initial state."""
    vessel = load_vessel(sc.vessel_path)
    env = None
    if sc.environment:
        from sim_bridge.environment import Environment, EnvironmentConfig
        env = Environment(from_mapping(EnvironmentConfig, sc.environment, "environment"), rng)
    ini = sc.initial
    state0 = ShipState(ini.u_mps, ini.v_mps, math.radians(ini.r_deg_s), ini.north_m, ini.east_m,
                       math.radians(ini.heading_deg))
    return VesselSimulator(vessel, env, state0, sc.plant_step_s,
                           rudder_rad=math.radians(ini.rudder_deg), propeller_rps=sc.propeller_rps)
