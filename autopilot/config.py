"""The autopilot's configuration: one YAML file, composed of the sections of its parts.

    mavlink:    links to ground stations, sysid, .tlog      (autopilot.links.mavlink)
    nav:        position/heading source and control clock    (NavSection here: shared fields
                autopilot.links.nav, MAVLink's autopilot.links.mavlink_nav, `nav.nmea:`
                autopilot.links.nmea)
    can:        the CAN bus, one line                        (autopilot.links.can_bus)
    can_servo:  the DroneCAN rudder servo link               (autopilot.links.can_servo)
    controller: guidance + heading control, over a preset    (autopilot.control.path_controller)
    modes:      mode settings                                (autopilot.modes.base)
    failsafe:   failsafe settings                            (here)
    state_dir:  mission and parameter files (relative paths: to the working directory)
    logs_dir:   .tlog files

An unknown key anywhere is an error naming the file and the key; a missing key takes
the default. No environment variables, no home-directory files.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.configio import ConfigError, from_mapping
from autopilot.control.path_controller import ControllerConfig, controller_config
from autopilot.links.can_bus import CanBusConfig
from autopilot.links.can_servo import CanServoConfig
from autopilot.links.mavlink_nav import MavlinkNavConfig
from autopilot.links.mavlink import MavlinkConfig
from autopilot.links.nmea import NmeaConfig
from autopilot.modes.base import ModesConfig


@dataclass(frozen=True)
class FailsafeConfig:
    """YAML section `failsafe:` (the reliability issue wires the actions)."""

    gcs_enable: bool = False         # act on GCS heartbeat loss
    gcs_timeout_s: float = 5.0       # no GCS heartbeat this long: GCS lost
    servo_timeout_s: float = 1.0     # no servo feedback this long: rudder link lost

    def __post_init__(self) -> None:
        if self.gcs_timeout_s <= 0.0 or self.servo_timeout_s <= 0.0:
            raise ConfigError("failsafe timeouts must be > 0")


@dataclass(frozen=True)
class NavSection(MavlinkNavConfig):
    """YAML section `nav:`: the shared fields (`autopilot.links.nav.NavConfig`), the MAVLink
    source's fields (flat in `nav:`, as shipped) and the NMEA source's in `nav.nmea:`."""

    nmea: NmeaConfig = field(default_factory=NmeaConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.source == "nmea" and self.clock == "sim":
            raise ConfigError("nav.clock: sim needs nav.source: mavlink (NMEA carries no simulator "
                              "time); use nav.clock: monotonic with nav.source: nmea")


@dataclass(frozen=True)
class AutopilotConfig:
    """The whole autopilot configuration (frozen; PARAM_SET makes a new one)."""

    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    nav: NavSection = field(default_factory=NavSection)
    can: CanBusConfig = field(default_factory=CanBusConfig)
    can_servo: CanServoConfig = field(default_factory=CanServoConfig)
    controller: ControllerConfig = field(default_factory=controller_config)
    modes: ModesConfig = field(default_factory=ModesConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    state_dir: str = "state"
    logs_dir: str = "logs"

    @property
    def mission_path(self) -> Path:
        return Path(self.state_dir) / "mission.json"

    @property
    def params_path(self) -> Path:
        return Path(self.state_dir) / "params.json"


def config_from_mapping(data: dict[str, Any], where: str = "") -> AutopilotConfig:
    """Build the AutopilotConfig from a parsed YAML mapping.

    The `controller:` section is laid over its preset (controller_config); every other
    section goes through the strict loader.

    Raises:
        ConfigError: unknown key, wrong type or out-of-range value (message names the key).
    """
    data = dict(data)
    ctl = data.pop("controller", None)
    prefix = f"{where}: " if where else ""
    if ctl is not None and not isinstance(ctl, dict):
        raise ConfigError(f"{prefix}controller: expected a mapping")
    controller = controller_config(ctl, f"{prefix}controller")
    _check_moved_nav_keys(data.get("nav"), prefix)
    cfg = from_mapping(AutopilotConfig, data, where)
    return AutopilotConfig(**{**{f: getattr(cfg, f) for f in cfg.__dataclass_fields__},
                              "controller": controller})


def _check_moved_nav_keys(nav: Any, prefix: str) -> None:
    """Name the new place of the `nav.nmea_*` keys (now `nav.nmea.*`) instead of only "unknown"."""
    if not isinstance(nav, dict):
        return
    for key in nav:
        if isinstance(key, str) and key.startswith("nmea_"):
            raise ConfigError(f"{prefix}nav.{key}: unknown key; the NMEA settings moved to the "
                              f"sub-section nav.nmea: (nav.nmea.{key[5:]})")

