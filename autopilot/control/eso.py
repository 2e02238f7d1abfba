"""Extended state observer for heading: LESO (paper Eq. 13) or PESO (Eq. 14).

States: psi_hat, r_hat, f_hat with the design model r' = -r/T + b0 delta + f.
With e = psi_hat - psi (wrapped) and phi(e) = e (LESO) or the signed power
|e|^alpha sign(e) with a linear zone |e| < dz (PESO):
    psi_hat' = r_hat - k1 phi(e)
    r_hat'   = f_hat - k2 phi(e) + b0 delta - r_hat / T   (the paper prints f for f_hat)
    f_hat'   = -k3 phi(e)
Discretised with explicit Euler at the controller's sample time.

The estimates are kept inside a physical envelope (`EsoEnvelope`): a yaw rate or a total
disturbance no ship of the design model can have, or a non-finite one (a forged rudder
feedback drove r_hat to 7,000 deg/s, issue 9 defect 4), re-seeds the observer from the
measured heading at the rudder applied, and is counted in `envelope_resets`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.configio import ConfigError
from autopilot.guidance.frozen import fast_init
from autopilot.units import clamp, wrap_pi


@dataclass(frozen=True)
class EsoGains:
    """Observer gains and the design model constants it needs."""

    k1_per_s: float
    k2_per_s2: float
    k3_per_s3: float
    b0_per_s2: float                 # K/T
    time_constant_s: float           # T
    power: float = 1.0               # 1 = LESO; 1/3 = PESO of the paper
    linear_zone_rad: float = 0.0     # PESO: below |e| < dz the function is linear


@dataclass(frozen=True)
class EsoEnvelope:
    """Largest estimates the observer may hold (beyond: re-seed); inf = unbounded."""

    yaw_rate_max_rad_s: float = math.inf
    disturbance_max_rad_s2: float = math.inf
    rudder_max_rad: float = math.inf       # a re-seed takes the rudder applied clamped to this


ENVELOPE_FACTOR = 4.0        # margin over the design model's own extremes (docs/controller.md)
ENVELOPE_MIN_YAW_RATE_RAD_S = 0.05


def physical_envelope(gains: EsoGains, rudder_max_rad: float, factor: float = ENVELOPE_FACTOR) -> EsoEnvelope:
    """The envelope from the design model r' = -r/T + b0 delta + f and the rudder limit.

    The steady yaw rate at full rudder is K delta_max = b0 T delta_max; the envelope allows
    `factor` times that (at least ENVELOPE_MIN_YAW_RATE_RAD_S) as r_max, and a disturbance of
    `factor` times |r'| + |r|/T + |b0 delta| at their largest within it (|r'| <= r_max / T:
    the model's own time scale), i.e. factor (2 r_max / T + b0 delta_max). With the shipped
    presets the largest estimates on the paper's two missions stay below a tenth of either
    bound (docs/controller.md).

    Args:
        gains: observer gains (b0, T). rudder_max_rad: rudder angle limit [rad]. factor: margin.
    """
    b0_delta = abs(gains.b0_per_s2) * rudder_max_rad
    r_max = max(factor * b0_delta * gains.time_constant_s, ENVELOPE_MIN_YAW_RATE_RAD_S)
    f_max = factor * (2.0 * r_max / gains.time_constant_s + b0_delta)
    return EsoEnvelope(r_max, f_max, rudder_max_rad)


@fast_init
@dataclass(frozen=True)
class EsoEstimate:
    heading_rad: float
    yaw_rate_rad_s: float
    disturbance_rad_s2: float


def routh_stable(k1: float, k2: float, k3: float, time_constant_s: float) -> bool:
    """Routh-Hurwitz test of the LESO error dynamics.

    Characteristic polynomial s^3 + (k1 + 1/T) s^2 + (k2 + k1/T) s + k3; stable iff all
    coefficients are positive and (k1 + 1/T)(k2 + k1/T) > k3 (for T -> inf: k1 k2 > k3).
    """
    a2 = k1 + 1.0 / time_constant_s
    a1 = k2 + k1 / time_constant_s
    return a2 > 0.0 and a1 > 0.0 and k3 > 0.0 and a2 * a1 > k3


def auto_linear_zone(k1_per_s: float, sample_s: float) -> float:
    """Linear-zone width so the power law does not chatter: h k1 dz^(-2/3) = 1/2^(2/3)."""
    return 2.0 * (sample_s * k1_per_s) ** 1.5


def signed_power(e: float, power: float, zone: float) -> float:
    """|e|^power sign(e), linear (continuous, equal at |e| = zone) inside |e| < zone."""
    if power == 1.0:
        return e
    ae = abs(e)
    if ae < zone:
        return e * zone ** (power - 1.0)
    return math.copysign(ae ** power, e)


def check_observer(gains: EsoGains, allow_unstable: bool) -> None:
    """Refuse an observer whose linear error dynamics are unstable, unless forced.

    Raises:
        ConfigError: Routh test fails and allow_unstable is False.
    """
    if not routh_stable(gains.k1_per_s, gains.k2_per_s2, gains.k3_per_s3, gains.time_constant_s):
        if not allow_unstable:
            raise ConfigError(
                f"observer gains k1={gains.k1_per_s}, k2={gains.k2_per_s2}, k3={gains.k3_per_s3} are "
                f"unstable (Routh: (k1 + 1/T)(k2 + k1/T) > k3 fails); set "
                f"controller.heading.allow_unstable_observer: true to run them anyway")


class HeadingObserver:
    """LESO or PESO, per gains.power; one explicit Euler step per update."""

    def __init__(self, gains: EsoGains, envelope: EsoEnvelope = EsoEnvelope()) -> None:
        self.gains = gains
        self.envelope = envelope
        self.envelope_resets = 0          # re-seeds because an estimate left the envelope
        self.estimate = EsoEstimate(0.0, 0.0, 0.0)
        self.reset(0.0)

    def reset(self, heading_rad: float, yaw_rate_rad_s: float = 0.0,
              rudder_rad: float = 0.0) -> None:
        """Seed from the measurement (bumpless): f_hat at the steady state of Eq. 3."""
        g = self.gains
        f0 = yaw_rate_rad_s / g.time_constant_s - g.b0_per_s2 * rudder_rad
        self.estimate = EsoEstimate(heading_rad, yaw_rate_rad_s, f0)

    def update(self, heading_meas_rad: float, rudder_applied_rad: float, dt: float) -> EsoEstimate:
        """Advance the observer by dt [s] with the measured heading and the applied rudder."""
        g = self.gains
        z1, z2, z3 = self.estimate.heading_rad, self.estimate.yaw_rate_rad_s, self.estimate.disturbance_rad_s2
        e = wrap_pi(z1 - heading_meas_rad)
        phi = signed_power(e, g.power, g.linear_zone_rad)
        z1n = z1 + dt * (z2 - g.k1_per_s * phi)
        z2n = z2 + dt * (z3 - g.k2_per_s2 * phi + g.b0_per_s2 * rudder_applied_rad - z2 / g.time_constant_s)
        z3n = z3 + dt * (-g.k3_per_s3 * phi)
        env = self.envelope
        if not (abs(z2n) <= env.yaw_rate_max_rad_s and abs(z3n) <= env.disturbance_max_rad_s2
                and math.isfinite(z1n)):                 # NaN fails every comparison
            self.envelope_resets += 1
            lim = env.rudder_max_rad
            self.reset(heading_meas_rad, 0.0, clamp(rudder_applied_rad, -lim, lim) if lim < math.inf else 0.0)
            return self.estimate
        self.estimate = EsoEstimate(wrap_pi(z1n), z2n, z3n)
        return self.estimate
