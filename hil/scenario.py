"""Scenario files (configs/scenarios/*.yaml): vessel, environment, mission, controller.

The simulator owns its sections (sim_bridge.scenario.SimScenario: vessel, seed, duration,
steps, initial state, sensors, environment, origin); a hil Scenario is that plus what only
the runners and the scoring read (name, waypoints, after_finish_s, scoring, controller:
sim_bridge.scenario.FOREIGN_KEYS). Both runners and the simulator process therefore read
one declaration of every simulator field.

Paper coordinates (x, y) are (north, east) in metres: x north, y east, as in the MMG
standard method (Yasukawa and Yoshimura, J. Mar. Sci. Technol. 20, 2015).
`--set dotted.key=value` edits the mapping before validation.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.configio import ConfigError, from_mapping, load_yaml, replace_dotted
# The simulator owns its sections; both runners read them through the same classes.
from sim_bridge.scenario import GeoOrigin, InitialState, SensorNoise, SimScenario  # noqa: F401


@dataclass(frozen=True)
class ScoringParams:
    acquire_m: float = 20.0           # a leg's straight starts when |y_e| first drops below this
    min_straight_m: float = 200.0     # legs with less straight than this are not scored


@dataclass(frozen=True, kw_only=True)
class Scenario(SimScenario):
    """A scenario file: the simulator's sections (SimScenario) + mission, scoring, controller."""

    name: str
    waypoints: tuple[tuple[float, float], ...]   # (north_m, east_m); the first is the path start
    after_finish_s: float = 120.0                # keep running this long after the last waypoint
    scoring: ScoringParams = field(default_factory=ScoringParams)
    controller: dict[str, Any] = field(default_factory=dict)    # autopilot ControllerConfig

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.waypoints) < 2:
            raise ConfigError("waypoints: need at least two")
        if self.after_finish_s < 0.0:
            raise ConfigError(f"after_finish_s={self.after_finish_s}: expected >= 0")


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
