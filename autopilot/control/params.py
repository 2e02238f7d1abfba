"""Heading-control configuration (YAML section `controller.heading`)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from autopilot.configio import ConfigError


@dataclass(frozen=True)
class HeadingParams:
    """ADRC (paper Eq. 13, 14, 23, 24) or PID heading control; docs/controller.md."""

    law: Literal["adrc", "pid"] = "adrc"
    observer: Literal["leso", "peso"] = "leso"
    # Observer gains: by bandwidth w0 (k1 = 3 w0, k2 = 3 w0^2, k3 = w0^3) when
    # observer_bandwidth_rad_s is set, else the explicit k1, k2, k3.
    observer_bandwidth_rad_s: float | None = 0.4
    k1_per_s: float = 1.2
    k2_per_s2: float = 0.48
    k3_per_s3: float = 0.064
    allow_unstable_observer: bool = False     # the paper's k3 = 0.64 needs this
    peso_power: float = 1.0 / 3.0             # exponent of the signed power in Eq. 14
    # Linear zone of the power function [rad]; None: sized to the sample time,
    # dz = 2 (h k1)^(3/2) so that h k1 dz^(-2/3) < 1 (docs/controller.md).
    peso_linear_zone_rad: float | None = None
    # Design model (Eq. 3): only b0 = K/T enters the control law; T enters the observer.
    nomoto_gain_per_s: float = 0.38           # K
    nomoto_time_constant_s: float = 297.75    # T
    kp_per_s2: float = 0.1                    # Kp of Eq. 23: u1 [rad/s^2] per rad of error
    kd_per_s: float = 5.0                     # Kd of Eq. 23: u1 per rad/s of rate error
    use_psi_d_rate: bool = True               # include psi_d' in Eq. 23 (filtered)
    psi_d_rate_filter_s: float = 10.0         # low-pass of the psi_d derivative
    disturbance_compensation: bool = True     # subtract f_hat (Eq. 24)
    command_filter_s: float = 0.0             # low-pass of the rudder demand (0 = off)
    # Feed the planned track's turn forward: desired yaw rate r_d = U kappa and its rate
    # r_d' = U^2 kappa' into Eq. 23 (psi_d' terms) plus the design model's rudder for
    # them, (T r_d' + r_d) / K (ADRC: u1 += r_d' + r_d/T). No effect on a polyline.
    turn_feedforward: bool = True
    # Arranged transient (Han's tracking differentiator, the TD of ADRC): the PD law follows
    # a reference heading that moves toward psi_d at most at the yaw acceleration this much
    # rudder gives in the design model, b0 * reference_rudder_deg, on top of the planned
    # turn's own r_d, r_d' (fed through). A step in psi_d (a start off the track, a start
    # inside a turn, a go-to) then asks for a turn the ship can make, not the stop.
    # 0 = off: Eq. 23 on psi_d and its filtered derivative, as the paper.
    reference_rudder_deg: float = 0.0
    reference_filter_s: float = 1.0           # h0 of fhan: its linear zone (smoothing) [s]
    # PID baseline: delta = -(kp e + ki int e + kd r) [rad of rudder per rad, rad s, rad/s]
    pid_kp: float = 2.0
    pid_ki_per_s: float = 0.01
    pid_kd_s: float = 60.0

    def __post_init__(self) -> None:
        if self.observer_bandwidth_rad_s is not None and self.observer_bandwidth_rad_s <= 0.0:
            raise ConfigError("observer_bandwidth_rad_s must be > 0 (or null for explicit gains)")
        if min(self.k1_per_s, self.k2_per_s2, self.k3_per_s3) <= 0.0:
            raise ConfigError("observer gains k1, k2, k3 must be > 0")
        if not 0.0 < self.peso_power <= 1.0:
            raise ConfigError(f"peso_power={self.peso_power}: expected (0, 1]")
        if self.peso_linear_zone_rad is not None and self.peso_linear_zone_rad <= 0.0:
            raise ConfigError("peso_linear_zone_rad must be > 0 (or null for automatic)")
        if self.nomoto_gain_per_s <= 0.0 or self.nomoto_time_constant_s <= 0.0:
            raise ConfigError("nomoto_gain_per_s and nomoto_time_constant_s must be > 0")
        if self.kp_per_s2 < 0.0 or self.kd_per_s < 0.0:
            raise ConfigError("kp_per_s2 and kd_per_s must be >= 0")
        if self.psi_d_rate_filter_s < 0.0 or self.command_filter_s < 0.0:
            raise ConfigError("filter time constants must be >= 0")
        if self.reference_rudder_deg < 0.0 or self.reference_filter_s <= 0.0:
            raise ConfigError("reference_rudder_deg must be >= 0 (0 = off), reference_filter_s > 0")
        if min(self.pid_kp, self.pid_ki_per_s, self.pid_kd_s) < 0.0:
            raise ConfigError("PID gains must be >= 0")

    @property
    def b0_per_s2(self) -> float:
        """K/T: the rudder gain of the design model."""
        return self.nomoto_gain_per_s / self.nomoto_time_constant_s

    @property
    def observer_gains(self) -> tuple[float, float, float]:
        """(k1, k2, k3) from the bandwidth when set, else the explicit values."""
        w0 = self.observer_bandwidth_rad_s
        if w0 is not None:
            return 3.0 * w0, 3.0 * w0 * w0, w0 ** 3
        return self.k1_per_s, self.k2_per_s2, self.k3_per_s3
