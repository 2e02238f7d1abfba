"""Heading controllers: ADRC (paper Eq. 13/14 observer, Eq. 23 PD law, Eq. 24
compensation) and the PID baseline. Both limit the rudder demand to the servo's angle
and rate and are fed the rudder actually applied, so nothing winds up."""
from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.control.eso import (EsoEnvelope, EsoGains, HeadingObserver, auto_linear_zone, check_observer,
                                   physical_envelope)
from autopilot.control.params import HeadingParams
from autopilot.guidance.frozen import fast_init
from autopilot.types import ServoLimits
from autopilot.units import clamp, rate_limited_step, wrap_pi


@fast_init
@dataclass(frozen=True)
class HeadingOutput:
    rudder_cmd_rad: float
    r_hat_rad_s: float          # observer's yaw rate (PID: filtered measurement)
    f_hat_rad_s2: float         # observer's total disturbance (PID: 0)
    saturated: bool             # the demand was cut by the angle or rate limit


def eso_gains(params: HeadingParams, sample_s: float) -> EsoGains:
    """Observer gains from the heading configuration (bandwidth or explicit)."""
    k1, k2, k3 = params.observer_gains
    power = 1.0 if params.observer == "leso" else params.peso_power
    zone = params.peso_linear_zone_rad
    if zone is None:
        zone = auto_linear_zone(k1, sample_s)
    return EsoGains(k1, k2, k3, params.b0_per_s2, params.nomoto_time_constant_s, power, zone)


def fhan(x1: float, x2: float, r: float, h: float) -> float:
    """Han's discrete time-optimal synthesis function (Han 2009, IEEE TIE 56(3), Eq. 7).

    The acceleration (at most r) that brings the error x1 with rate x2 to rest at 0 in the
    least time of a double integrator sampled at h, linear near the end (no chattering).
    """
    d = r * h
    d0 = h * d
    y = x1 + h * x2
    if abs(y) > d0:
        a = x2 + 0.5 * (math.sqrt(d * d + 8.0 * r * abs(y)) - d) * math.copysign(1.0, y)
    else:
        a = x2 + y / h
    if abs(a) > d:
        return -r * math.copysign(1.0, a)
    return -r * a / d


class TransientProfile:
    """The arranged transient of ADRC: a reference heading, rate and acceleration.

    A tracking differentiator (Han's TD) in the coordinates of the planned motion: the
    reference follows psi_d with the planned turn's r_d, r_d' fed through, and the rest (the
    guidance's correction, a start step) at most at `accel_rad_s2`.
    """

    def __init__(self, accel_rad_s2: float, filter_s: float) -> None:
        self.accel = accel_rad_s2
        self.filter_s = filter_s
        self.heading_rad = 0.0
        self.rate_rad_s = 0.0

    def reset(self, heading_rad: float, rate_rad_s: float) -> None:
        self.heading_rad = heading_rad
        self.rate_rad_s = rate_rad_s

    def step(self, psi_d_rad: float, rate_ff: float, accel_ff: float, dt: float) -> tuple[float, float, float]:
        """Advance by dt toward psi_d; returns (heading, rate, acceleration) of the reference.

        A non-finite input holds the reference where it is (it never enters the state).
        """
        if not math.isfinite(psi_d_rad):
            psi_d_rad = self.heading_rad
        if not (math.isfinite(rate_ff) and math.isfinite(accel_ff)):
            rate_ff = accel_ff = 0.0
        # the reference moves to this sample's time on its rate, then is steered toward
        # this sample's psi_d (a planned motion that matches the feed-forward stays exact)
        self.heading_rad = wrap_pi(self.heading_rad + dt * self.rate_rad_s)
        z1 = wrap_pi(self.heading_rad - psi_d_rad)
        accel = accel_ff + fhan(z1, self.rate_rad_s - rate_ff, self.accel, self.filter_s)
        self.rate_rad_s += dt * accel
        return self.heading_rad, self.rate_rad_s, accel


class _RudderShaper:
    """Low-pass, then angle and rate limit a rudder demand (shared by both laws)."""

    def __init__(self, limits: ServoLimits, filter_s: float) -> None:
        self.limits = limits
        self.filter_s = filter_s
        self.filtered_rad = 0.0
        self.last_cmd_rad = 0.0

    def reset(self, rudder_rad: float) -> None:
        self.filtered_rad = self.last_cmd_rad = rudder_rad

    def shape(self, demand_rad: float, dt: float) -> tuple[float, bool]:
        a_max = self.limits.angle_max_rad
        if self.filter_s > 0.0:
            # anti-windup: the filter state never leaves the angle limits, so coming out
            # of saturation does not first have to unwind a demand beyond the stop
            demand = clamp(demand_rad, -a_max, a_max)
            self.filtered_rad += min(dt / self.filter_s, 1.0) * (demand - self.filtered_rad)
            demand = self.filtered_rad
            saturated_by_angle = abs(demand_rad) > a_max
        else:
            demand = clamp(demand_rad, -4.0 * a_max, 4.0 * a_max)
            saturated_by_angle = False
        cmd = rate_limited_step(self.last_cmd_rad, demand, a_max, self.limits.rate_max_rad_s, dt)
        at_stop = saturated_by_angle and abs(cmd) >= a_max - 1e-9
        saturated = abs(cmd - demand) > 1e-9 or at_stop
        self.last_cmd_rad = cmd
        return cmd, saturated


class AdrcHeadingController:
    """ADRC heading control: ESO (LESO or PESO), PD law, disturbance compensation.

    Args:
        params: heading configuration. limits: rudder angle and rate limits.
        sample_s: controller sample time [s] (sizes the PESO linear zone).
    Raises:
        ConfigError: unstable observer gains and allow_unstable_observer is false.
    """

    def __init__(self, params: HeadingParams, limits: ServoLimits, sample_s: float) -> None:
        self.params = params
        gains = eso_gains(params, sample_s)
        check_observer(gains, params.allow_unstable_observer)
        # allow_unstable_observer is for research (the paper's printed gains): there a
        # divergence must show as one, so the envelope is lifted too (docs/controller.md)
        envelope = EsoEnvelope() if params.allow_unstable_observer else \
            physical_envelope(gains, limits.angle_max_rad)
        self.observer = HeadingObserver(gains, envelope)
        self._shaper = _RudderShaper(limits, params.command_filter_s)
        self._psi_d_prev: float | None = None
        self._psi_d_rate = 0.0
        self._profile = (TransientProfile(params.b0_per_s2 * math.radians(params.reference_rudder_deg),
                                          params.reference_filter_s)
                         if params.reference_rudder_deg > 0.0 else None)

    def reset(self, heading_rad: float, yaw_rate_rad_s: float, rudder_rad: float) -> None:
        """Bumpless re-seed: observer from the measurement, filters at the present rudder."""
        self.observer.reset(heading_rad, yaw_rate_rad_s, rudder_rad)
        if self._profile is not None:
            self._profile.reset(heading_rad, yaw_rate_rad_s)
        self._shaper.reset(rudder_rad)
        self._psi_d_prev = None
        self._psi_d_rate = 0.0

    def setpoint_jump(self) -> None:
        """psi_d is about to jump (a waypoint switch): do not differentiate across it."""
        self._psi_d_prev = None

    def update(self, psi_d_rad: float, heading_meas_rad: float, rudder_applied_rad: float,
               dt: float, yaw_rate_meas_rad_s: float | None = None, rate_ff_rad_s: float = 0.0,
               accel_ff_rad_s2: float = 0.0) -> HeadingOutput:
        """One control step (Eq. 13/14, 23, 24).

        Args:
            psi_d_rad: desired heading. heading_meas_rad: measured heading.
            rudder_applied_rad: the servo's actual angle (feedback). dt: sample time [s].
            yaw_rate_meas_rad_s: unused: the observer estimates the yaw rate from the
                heading (same signature as the PID law, which uses a measured rate).
            rate_ff_rad_s, accel_ff_rad_s2: the planned turn's yaw rate U kappa and its
                rate U^2 kappa' (0 on a polyline). With turn_feedforward they are the known
                part of psi_d' (only the rest is differentiated and filtered) and add the
                design model's u1 for them, r_d' + r_d / T.
        """
        p = self.params
        est = self.observer.update(heading_meas_rad, rudder_applied_rad, dt)
        if not p.turn_feedforward:
            rate_ff_rad_s = accel_ff_rad_s2 = 0.0
        if self._profile is not None:
            # the law on the arranged transient: u1 = r_ref' + r_ref / T + PD (design model)
            psi_ref, r_ref, a_ref = self._profile.step(psi_d_rad, rate_ff_rad_s, accel_ff_rad_s2, dt)
            e = wrap_pi(est.heading_rad - psi_ref)
            u1 = (-p.kp_per_s2 * e - p.kd_per_s * (est.yaw_rate_rad_s - r_ref)
                  + a_ref + r_ref / p.nomoto_time_constant_s)
            if p.disturbance_compensation:
                u1 -= est.disturbance_rad_s2
            cmd, sat = self._shaper.shape(u1 / p.b0_per_s2, dt)
            return HeadingOutput(cmd, est.yaw_rate_rad_s, est.disturbance_rad_s2, sat)
        if p.use_psi_d_rate and self._psi_d_prev is not None and dt > 0.0:
            raw = wrap_pi(psi_d_rad - self._psi_d_prev) / dt - rate_ff_rad_s
            a = 1.0 if p.psi_d_rate_filter_s <= 0.0 else min(dt / p.psi_d_rate_filter_s, 1.0)
            self._psi_d_rate += a * (raw - self._psi_d_rate)
        self._psi_d_prev = psi_d_rad
        e = wrap_pi(est.heading_rad - psi_d_rad)
        psi_d_rate = self._psi_d_rate + rate_ff_rad_s
        u1 = (-p.kp_per_s2 * e - p.kd_per_s * (est.yaw_rate_rad_s - psi_d_rate)
              + accel_ff_rad_s2 + rate_ff_rad_s / p.nomoto_time_constant_s)
        if p.disturbance_compensation:
            u1 -= est.disturbance_rad_s2
        demand = u1 / p.b0_per_s2          # Eq. 24: delta = (T/K)(u1 - f_hat)
        cmd, sat = self._shaper.shape(demand, dt)
        return HeadingOutput(cmd, est.yaw_rate_rad_s, est.disturbance_rad_s2, sat)


class PidHeadingController:
    """PID heading baseline with conditional-integration anti-windup.

    delta = -(kp e + ki int(e) + kd r), e = wrap(psi - psi_d). The yaw rate is the
    measured one when given, else a filtered difference of the heading.
    """

    def __init__(self, params: HeadingParams, limits: ServoLimits, sample_s: float) -> None:
        self.params = params
        self._shaper = _RudderShaper(limits, params.command_filter_s)
        self._integral = 0.0
        self._psi_prev: float | None = None
        self._r_f = 0.0

    def reset(self, heading_rad: float, yaw_rate_rad_s: float, rudder_rad: float) -> None:
        self._shaper.reset(rudder_rad)
        ki = self.params.pid_ki_per_s
        self._integral = -rudder_rad / ki if ki > 0.0 else 0.0
        self._psi_prev = heading_rad
        self._r_f = yaw_rate_rad_s

    def setpoint_jump(self) -> None:
        """No derivative of the setpoint in this law: nothing to do."""

    def update(self, psi_d_rad: float, heading_meas_rad: float, rudder_applied_rad: float,
               dt: float, yaw_rate_meas_rad_s: float | None = None, rate_ff_rad_s: float = 0.0,
               accel_ff_rad_s2: float = 0.0) -> HeadingOutput:
        """One step; the feed-forward (see AdrcHeadingController.update) adds the design
        model's rudder (T r_d' + r_d) / K and damps the rate error r - r_d instead of r."""
        p = self.params
        if not p.turn_feedforward:
            rate_ff_rad_s = accel_ff_rad_s2 = 0.0
        if yaw_rate_meas_rad_s is not None and math.isfinite(yaw_rate_meas_rad_s):
            self._r_f = yaw_rate_meas_rad_s
        elif self._psi_prev is not None and dt > 0.0:
            raw = wrap_pi(heading_meas_rad - self._psi_prev) / dt
            self._r_f += min(dt / 5.0, 1.0) * (raw - self._r_f)
        self._psi_prev = heading_meas_rad
        e = wrap_pi(heading_meas_rad - psi_d_rad)
        demand = (-(p.pid_kp * e + p.pid_ki_per_s * self._integral + p.pid_kd_s * (self._r_f - rate_ff_rad_s))
                  + (p.nomoto_time_constant_s * accel_ff_rad_s2 + rate_ff_rad_s) / p.nomoto_gain_per_s)
        cmd, sat = self._shaper.shape(demand, dt)
        # integrate only while unsaturated or when integrating unwinds the saturation
        if not sat or (e * cmd > 0.0):
            self._integral += e * dt
        return HeadingOutput(cmd, self._r_f, 0.0, sat)
