"""Ground-station parameters: one table of MAVLink name, dotted config path and unit scale.

A parameter is a view of one field of the frozen `AutopilotConfig`: reading it reads
the field (times `scale`), setting it builds a new config with `dataclasses.replace`
along the dotted path, so every range check of the config dataclasses applies. A
value the config refuses is not applied; the PARAM_VALUE echo then carries the old
value (what the protocol asks). Accepted values are persisted to a JSON file of
{NAME: value} overrides that is applied over the YAML at start-up.

A shipped name keeps its meaning: rename rather than re-purpose (STYLE.md §5).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Generic, TypeVar

from autopilot.configio import ConfigError
from autopilot.mission import atomic_write_text

log = logging.getLogger(__name__)

C = TypeVar("C")

PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One ground-station parameter."""

    name: str                 # MAVLink param_id, <= 16 ASCII chars, upper case
    path: str                 # dotted field path in AutopilotConfig
    scale: float = 1.0        # param value = config value * scale (unit conversion)
    is_int: bool = False      # INT32 on the wire (C-cast, ArduPilot style); bools are 0/1
    doc: str = ""
    # a word field of the config (YAML Literal): the parameter is the word's index here,
    # which is ArduPilot's number for the same choice where the parameter is ArduPilot's
    choices: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16 or not self.name.isascii():
            raise ConfigError(f"param name {self.name!r}: 1..16 ASCII characters")

    @property
    def param_type(self) -> int:
        return PARAM_TYPE_INT32 if self.is_int or self.choices else PARAM_TYPE_REAL32


# The table. Units: config fields carry their unit in the name; `scale` converts.
PARAM_TABLE: tuple[ParamSpec, ...] = (
    # guidance (paper Eq. 8, 11, 12)
    ParamSpec("GUID_AMP_DEG", "controller.guidance.amplitude_deg", doc="Eq.12 amplitude c1 [deg]"),
    ParamSpec("GUID_GAIN_KM", "controller.guidance.gain_per_m", 1000.0, doc="Eq.12 gain c0 [1/km]"),
    ParamSpec("GUID_W_PRES", "controller.guidance.weight_present", doc="Eq.11 P"),
    ParamSpec("GUID_W_FUT", "controller.guidance.weight_future", doc="Eq.11 Q"),
    ParamSpec("GUID_PRED_N", "controller.guidance.prediction_steps", is_int=True, doc="Eq.8 n"),
    ParamSpec("GUID_PRED_DT", "controller.guidance.prediction_step_s", doc="Eq.8 T1 [s]"),
    ParamSpec("WP_RADIUS", "controller.guidance.acceptance_radius_m", doc="acceptance circle [m] (polyline)"),
    # the radius of a turn in both guidance tracks (docs/controller.md, "Planned track")
    ParamSpec("WP_TURN_RADIUS", "controller.guidance.wheel_over_turn_radius_m",
              doc="turn radius [m]: planned arcs (0 = design rule); polyline: wheel-over R tan(turn/2)"),
    ParamSpec("GUID_BETA_TC", "controller.guidance.sideslip_filter_s", doc="sideslip filter [s]"),
    ParamSpec("GUID_USE_BETA", "controller.guidance.use_sideslip", is_int=True, doc="0/1"),
    ParamSpec("GUID_BETA_DRFT", "controller.guidance.sideslip_drift_from", choices=("plan", "yaw_rate"),
              doc="turn drift cleared from the sideslip filter: 0 plan, 1 yaw rate"),
    ParamSpec("GUID_TRN_RSV", "controller.guidance.turn_reserve", is_int=True,
              doc="rudder reserve: re-plan a turn gentler where the sea takes the rudder, 0/1"),
    ParamSpec("GUID_TRN_RSVF", "controller.guidance.turn_reserve_turn_factor",
              doc="rudder reserve: what the sea takes in a turn per what it takes on a straight"),
    ParamSpec("ILOS_LOOKAHD", "controller.guidance.ilos_lookahead_m", doc="ILOS Delta [m]"),
    ParamSpec("ILOS_SIGMA", "controller.guidance.ilos_integral_gain", doc="ILOS sigma"),
    # heading control (ADRC, paper Eq. 13, 14, 23, 24)
    ParamSpec("ADRC_ESO_BW", "controller.heading.observer_bandwidth_rad_s", doc="ESO w0 [rad/s]"),
    ParamSpec("ADRC_ESO_K1", "controller.heading.k1_per_s", doc="ESO k1 [1/s]"),
    ParamSpec("ADRC_ESO_K2", "controller.heading.k2_per_s2", doc="ESO k2 [1/s^2]"),
    ParamSpec("ADRC_ESO_K3", "controller.heading.k3_per_s3", doc="ESO k3 [1/s^3]"),
    ParamSpec("ADRC_PESO_PWR", "controller.heading.peso_power", doc="Eq.14 exponent"),
    ParamSpec("ADRC_NOMOTO_K", "controller.heading.nomoto_gain_per_s", doc="K [1/s]"),
    ParamSpec("ADRC_NOMOTO_T", "controller.heading.nomoto_time_constant_s", doc="T [s]"),
    ParamSpec("ADRC_KP", "controller.heading.kp_per_s2", doc="Eq.23 Kp [1/s^2]"),
    ParamSpec("ADRC_KD", "controller.heading.kd_per_s", doc="Eq.23 Kd [1/s]"),
    ParamSpec("ADRC_DIST_COMP", "controller.heading.disturbance_compensation", is_int=True,
              doc="Eq.24 subtract f_hat, 0/1"),
    ParamSpec("ADRC_CMD_TC", "controller.heading.command_filter_s", doc="rudder demand filter [s]"),
    ParamSpec("ADRC_TD_RUD", "controller.heading.reference_rudder_deg",
              doc="arranged transient: rudder for its yaw acceleration [deg] (0 = off)"),
    ParamSpec("PID_KP", "controller.heading.pid_kp", doc="PID baseline kp"),
    ParamSpec("PID_KI", "controller.heading.pid_ki_per_s", doc="PID baseline ki [1/s]"),
    ParamSpec("PID_KD", "controller.heading.pid_kd_s", doc="PID baseline kd [s]"),
    # rudder limits (autopilot's copy)
    ParamSpec("RUD_MAX_DEG", "controller.rudder.angle_max_deg", doc="rudder limit [deg]"),
    ParamSpec("RUD_RATE_DEG", "controller.rudder.rate_max_deg_s", doc="rudder rate [deg/s]"),
    # modes
    ParamSpec("GUID_ARRIVE_M", "modes.guided_arrive_m", doc="GUIDED arrival radius [m]"),
    ParamSpec("RTL_ARRIVE_M", "modes.rtl_arrive_m", doc="RTL arrival radius [m]"),
    ParamSpec("CRUISE_SPEED", "modes.cruise_speed_mps", doc="nominal speed [m/s]"),
    ParamSpec("MAN_RUD_DEG", "modes.manual_rudder_max_deg", doc="MANUAL full-stick rudder [deg]"),
    ParamSpec("AUTO_HEAVY", "modes.heavy_sea", choices=("warn", "set"),
              doc="rudder at its stop in AUTO: 0 name heavy_weather's parameters, 1 set them"),
    # failsafes (autopilot/failsafe.py; ArduPilot Rover's names and numbers where it has them)
    ParamSpec("FS_NAV_TIMEOUT", "nav.stale_after_s", doc="position stale after [s]"),
    ParamSpec("FS_EKF_ACTION", "failsafe.nav_action", choices=("disabled", "hold", "report"),
              doc="nav lost in AUTO/GUIDED/RTL: 0 disabled, 1 HOLD, 2 report only"),
    ParamSpec("FS_NAV_RUDDER", "failsafe.nav_rudder", choices=("amidships", "hold"),
              doc="rudder in the nav-loss HOLD: 0 amidships, 1 held where it is"),
    ParamSpec("FS_NAV_RESUME", "failsafe.nav_resume", choices=("when_asked", "automatic"),
              doc="after nav loss: 0 stay in HOLD, 1 back to the mode left"),
    ParamSpec("FS_NAV_RES_S", "failsafe.nav_resume_delay_s", doc="nav back this long before resuming [s]"),
    ParamSpec("FS_GCS_ENABLE", "failsafe.gcs_enable", choices=("disabled", "enabled", "continue_auto"),
              doc="GCS loss: 0 continue, 1 FS_ACTION, 2 FS_ACTION but continue in AUTO"),
    ParamSpec("FS_GCS_TIMEOUT", "failsafe.gcs_timeout_s", doc="GCS lost after [s]"),
    ParamSpec("FS_ACTION", "failsafe.action", choices=("none", "rtl", "hold"),
              doc="GCS-loss action: 0 nothing, 1 RTL (HOLD if refused), 2 HOLD"),
    ParamSpec("FS_SERVO_TMO", "can_servo.feedback_timeout_s", doc="servo feedback lost after [s]"),
    ParamSpec("FS_TIMEOUT", "failsafe.timeout_s", doc="a servo fault this long -> HOLD [s, wall]"),
)


# FS_NAV_TIMEOUT is "position stale after [s]" for every source: the field that says it
NAV_TIMEOUT_PATH = {"mavlink": "nav.stale_after_s", "nmea": "nav.nmea.position_max_age_s"}


def param_table(nav_source: str) -> tuple[ParamSpec, ...]:
    """The table for a configuration: FS_NAV_TIMEOUT names the nav source's own staleness field.

    Args:
        nav_source: `nav.source` ("mavlink" or "nmea").
    """
    path = NAV_TIMEOUT_PATH.get(nav_source, NAV_TIMEOUT_PATH["mavlink"])
    return tuple(dataclasses.replace(s, path=path) if s.name == "FS_NAV_TIMEOUT" else s
                 for s in PARAM_TABLE)


def get_path(obj: Any, path: str) -> Any:
    """Read a dotted attribute path (`controller.heading.kp_per_s2`)."""
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def replace_path(obj: C, path: str, value: Any) -> C:
    """Return a copy of a nested frozen dataclass with the dotted field set.

    Raises:
        ConfigError: the field does not exist or a dataclass refused the value.
    """
    head, _, rest = path.partition(".")
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        raise ConfigError(f"{path}: no such config field")
    if rest:
        value = replace_path(getattr(obj, head), rest, value)
    try:
        return dataclasses.replace(obj, **{head: value})  # type: ignore[type-var]
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{path}: {err}") from err


@dataclass
class ParamStats:
    sets_accepted: int = 0
    sets_refused: int = 0
    unknown_names: int = 0
    load_errors: int = 0
    save_errors: int = 0


class ParamStore(Generic[C]):
    """The parameter view of a config, with persistence of accepted changes.

    Args:
        config: the running configuration (a frozen dataclass).
        path: JSON file of persisted overrides, or None (memory only).
        specs: the table; every path must exist in config (checked here).
        on_change: called with the new config before a PARAM_SET is committed; it applies
            it to the running parts or raises ConfigError to refuse it.
    Raises:
        ConfigError: a spec names a missing field.
    """

    def __init__(self, config: C, path: Path | str | None = None,
                 specs: tuple[ParamSpec, ...] = PARAM_TABLE,
                 on_change: Callable[[C], None] | None = None) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ConfigError("duplicate parameter names in the table")
        for s in specs:
            try:
                get_path(config, s.path)
            except AttributeError as err:
                raise ConfigError(f"param {s.name}: {s.path}: no such config field") from err
        self.specs = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        self.config = config
        self._path = Path(path) if path is not None else None
        self._overrides: dict[str, float] = {}
        self.on_change = on_change
        self.stats = ParamStats()

    @property
    def count(self) -> int:
        return len(self.specs)

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def value(self, index: int) -> float:
        """Parameter value as it travels (float; ints C-cast). NaN for an unset optional."""
        spec = self.specs[index]
        v = get_path(self.config, spec.path)
        if v is None:
            return math.nan
        if spec.choices:
            return float(spec.choices.index(v))
        return float(v) * spec.scale

    def _config_value(self, spec: ParamSpec, value: float, current: Any) -> Any:
        if not math.isfinite(value):
            raise ConfigError(f"{spec.name}: not a finite number")
        if spec.choices:
            if value != round(value) or not 0 <= value < len(spec.choices):
                raise ConfigError(f"{spec.name}: expected 0..{len(spec.choices) - 1}")
            return spec.choices[int(round(value))]
        v = value / spec.scale
        if isinstance(current, bool):
            if v not in (0.0, 1.0):
                raise ConfigError(f"{spec.name}: expected 0 or 1")
            return bool(v)
        if isinstance(current, int):
            if v != round(v):
                raise ConfigError(f"{spec.name}: expected an integer")
            return int(round(v))
        return float(v)

    def set(self, name: str, value: float, persist: bool = True) -> tuple[int | None, bool]:
        """Apply a PARAM_SET.

        Returns:
            (index or None for an unknown name, accepted). Refusals are counted and logged.
        """
        index = self._index.get(name)
        if index is None:
            self.stats.unknown_names += 1
            return None, False
        spec = self.specs[index]
        try:
            new_value = self._config_value(spec, value, get_path(self.config, spec.path))
            new_config = replace_path(self.config, spec.path, new_value)
        except ConfigError as err:
            self.stats.sets_refused += 1
            log.warning("PARAM_SET %s=%r refused: %s", name, value, err)
            return index, False
        if self.on_change is not None:
            try:
                self.on_change(new_config)      # the running parts may still refuse it
            except ConfigError as err:
                self.stats.sets_refused += 1
                log.warning("PARAM_SET %s=%r refused by the running system: %s", name, value, err)
                return index, False
        self.config = new_config
        self._overrides[name] = self.value(index)
        self.stats.sets_accepted += 1
        if persist:
            self.save()
        return index, True

    def save(self) -> None:
        if self._path is None:
            return
        try:
            atomic_write_text(self._path, json.dumps(self._overrides, indent=1, sort_keys=True))
        except OSError as err:
            self.stats.save_errors += 1
            log.error("params: cannot save %s: %s", self._path, err)

    def load(self) -> int:
        """Apply persisted overrides to the config (no on_change call); returns how many."""
        if self._path is None or not self._path.exists():
            return 0
        try:
            data = json.loads(self._path.read_text())
            if not isinstance(data, dict):
                raise ValueError("top level is not an object")
        except (OSError, ValueError) as err:
            self.stats.load_errors += 1
            log.error("params: cannot load %s: %s", self._path, err)
            return 0
        applied = 0
        callback, self.on_change = self.on_change, None    # start-up: the caller builds with it
        for name, value in data.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                self.stats.load_errors += 1
                continue
            _index, ok = self.set(str(name), float(value), persist=False)
            if ok:
                applied += 1
            else:
                self.stats.load_errors += 1
        self.on_change = callback
        self.stats.sets_accepted -= applied      # start-up loads are not GCS sets
        return applied
