"""The autopilot's configuration: one YAML file, composed of the sections of its parts.

    mavlink:    links to ground stations, sysid, .tlog      (autopilot.links.mavlink)
    nav:        position/heading source and control clock    (NavSection here: shared fields
                autopilot.links.nav, MAVLink's autopilot.links.mavlink_nav, `nav.nmea:`
                autopilot.links.nmea)
    can:        the CAN bus, one line                        (autopilot.links.can_bus)
    can_servo:  the DroneCAN rudder servo link               (autopilot.links.can_servo)
    controller: guidance + heading control, over a preset    (autopilot.control.path_controller)
    modes:      mode settings                                (autopilot.modes.base)
    failsafe:   what the failsafes do                        (autopilot.failsafe)
    state_dir:  mission, parameter and signing-timestamp files (relative paths: to the
                working directory)
    logs_dir:   .tlog files (and the control log)
    control_log: one CSV row per control step, logs_dir/control-*.csv (autopilot.control_log)

An unknown key anywhere is an error naming the file and the key; a missing key takes
the default. No environment variables, no home-directory files.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.configio import ConfigError, from_mapping
from autopilot.control.path_controller import ControllerConfig, controller_config
from autopilot.failsafe import FailsafeConfig
from autopilot.links.can_bus import CanBusConfig
from autopilot.links.can_servo import CanServoConfig
from autopilot.links.mavlink_nav import MavlinkNavConfig
from autopilot.links.mavlink import MavlinkConfig
from autopilot.links.nmea import NmeaConfig
from autopilot.modes.base import ModesConfig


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
    control_log: bool = False

    @property
    def mission_path(self) -> Path:
        return Path(self.state_dir) / "mission.json"

    @property
    def params_path(self) -> Path:
        return Path(self.state_dir) / "params.json"

    @property
    def signing_state_path(self) -> Path:
        """MAVLink 2 signing timestamps (autopilot/links/mavlink/signing.py), beside the mission."""
        return Path(self.state_dir) / "signing.json"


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
    _check_moved_failsafe_keys(data.get("failsafe"), prefix)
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



# keys of `failsafe:` that acted on nothing and were removed: where their meaning lives now
_MOVED_FAILSAFE_KEYS = {
    "servo_timeout_s": "can_servo.feedback_timeout_s (parameter FS_SERVO_TMO): the CAN link's "
                       "feedback timeout raises the servo fault the failsafe acts on",
}


def _check_moved_failsafe_keys(section: Any, prefix: str) -> None:
    """Name the new place of a removed `failsafe.*` key instead of only "unknown"."""
    if not isinstance(section, dict):
        return
    for key in section:
        if key in _MOVED_FAILSAFE_KEYS:
            raise ConfigError(f"{prefix}failsafe.{key}: removed; use {_MOVED_FAILSAFE_KEYS[key]}")
        if key == "gcs_enable" and isinstance(section[key], bool):
            word = "enabled" if section[key] else "disabled"
            raise ConfigError(f"{prefix}failsafe.gcs_enable: {section[key]!r} is now a word "
                              f"(FS_GCS_ENABLE): write gcs_enable: {word} (or continue_auto)")
