"""Rudder servo against closed forms: rate-limited ramp, angle stop, plant sees the actual angle."""
from __future__ import annotations

import math

import pytest

from autopilot.types import ServoLimits
from sim_bridge.mmg import ShipState
from sim_bridge.servo import RudderServo
from sim_bridge.simulator import VesselSimulator
from sim_bridge.vessel import VesselParams


@pytest.mark.parametrize("t_s, expected_deg", [(0.5, 2.5), (1.0, 5.0), (4.0, 20.0), (6.0, 20.0)])
def test_servo_step_closed_form(t_s, expected_deg):
    """20 deg step at 5 deg/s: angle = min(5 t, 20) deg."""
    servo = RudderServo(ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0))
    servo.command(math.radians(20.0))
    for _ in range(round(t_s / 0.1)):
        servo.step(0.1)
    assert math.degrees(servo.angle_rad) == pytest.approx(expected_deg, abs=1e-9)


def test_servo_angle_limit():
    servo = RudderServo(ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0))
    servo.command(math.radians(-50.0))
    for _ in range(200):
        servo.step(0.1)
    assert math.degrees(servo.angle_rad) == pytest.approx(-35.0, abs=1e-9)


def test_simulator_feeds_actual_angle():
    """After 1 s at 5 deg/s from 0 the simulator reports 5 deg, not the 30 deg command."""
    p = VesselParams()
    sim = VesselSimulator(p, None, ShipState(u_mps=p.principal.service_speed_mps), 0.1)
    for _ in range(10):
        sim.step(math.radians(30.0))
    assert math.degrees(sim.rudder_angle_rad) == pytest.approx(5.0, abs=1e-9)
    assert math.degrees(sim.rudder_command_rad) == pytest.approx(30.0, abs=1e-9)
    assert sim.t_s == pytest.approx(1.0, abs=1e-12)


def test_ramp_returns_start_and_rate():
    servo = RudderServo(ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0))
    servo.command(math.radians(10.0))
    start, rate = servo.ramp(0.5)
    assert start == 0.0
    assert math.degrees(rate) == pytest.approx(5.0, abs=1e-9)


def test_servo_follows_new_limits():
    """The limits are converted to radians once; replacing them must take effect."""
    servo = RudderServo(ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0))
    servo.command(math.radians(30.0))
    servo.step(1.0)
    assert math.degrees(servo.angle_rad) == pytest.approx(5.0)
    servo.limits = ServoLimits(angle_max_deg=8.0, rate_max_deg_s=2.0)
    servo.step(1.0)
    assert math.degrees(servo.angle_rad) == pytest.approx(7.0)
    servo.step(1.0)
    assert math.degrees(servo.angle_rad) == pytest.approx(8.0)
