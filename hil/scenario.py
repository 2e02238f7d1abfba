"""Scenario files (configs/scenarios/*.yaml): vessel, environment, mission, controller.

Paper coordinates (x, y) are (north, east) in metres: x north, y east, as in the MMG
convention (mmg.md 1.1). `--set dotted.key=value` edits the mapping before validation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.configio import ConfigError, from_mapping, load_yaml, replace_dotted
# The simulator owns its sections; both runners read them through the same classes.
from sim_bridge.scenario import GeoOrigin, InitialState, SensorNoise  # noqa: F401


@dataclass(frozen=True)
class ScoringParams:
    acquire_m: float = 20.0           # a leg's straight starts when |y_e| first drops below this
    min_straight_m: float = 200.0     # legs with less straight than this are not scored


@dataclass(frozen=True)
class Scenario:
    name: str
    vessel: str                                  # path, relative to the scenario file
    waypoints: tuple[tuple[float, float], ...]   # (north_m, east_m); the first is the path start
    seed: int = 1
    duration_s: float = 5000.0                   # upper bound; the run ends after the mission
    after_finish_s: float = 120.0                # keep running this long after the last waypoint
    plant_step_s: float = 0.1
    controller_period_s: float = 0.1
    propeller_rps: float | None = None           # None: the vessel's self-propulsion value
    initial: InitialState = field(default_factory=InitialState)
    sensors: SensorNoise = field(default_factory=SensorNoise)
    scoring: ScoringParams = field(default_factory=ScoringParams)
    environment: dict[str, Any] = field(default_factory=dict)   # sim_bridge EnvironmentConfig
    controller: dict[str, Any] = field(default_factory=dict)    # autopilot ControllerConfig
    origin: GeoOrigin = field(default_factory=GeoOrigin)         # local frame <-> lat/lon (SITL)
    base_dir: str = "."

    def __post_init__(self) -> None:
        if len(self.waypoints) < 2:
            raise ConfigError("waypoints: need at least two")
        if self.plant_step_s <= 0.0 or self.controller_period_s < self.plant_step_s:
            raise ConfigError("plant_step_s must be > 0 and controller_period_s >= plant_step_s")
        ratio = self.controller_period_s / self.plant_step_s
        if abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError("controller_period_s must be a whole multiple of plant_step_s")

    @property
    def vessel_path(self) -> Path:
        return (Path(self.base_dir) / self.vessel).resolve()

    @property
    def heading0_rad(self) -> float:
        return math.radians(self.initial.heading_deg)


def load_scenario(path: str | Path, sets: list[tuple[str, Any]] | None = None) -> Scenario:
    """Load a scenario file, apply --set overrides, validate.

    Raises:
        ConfigError: unknown key (named with the file), wrong type, bad value.
    """
    p = Path(path)
    data = load_yaml(p)
    for key, value in sets or []:
        data = replace_dotted(data, key, value)
    data.setdefault("base_dir", str(p.parent))
    if "name" not in data:
        data["name"] = p.stem
    return from_mapping(Scenario, data, f"{p}:")
