"""sim_bridge.sitl without processes: scenario sections, sensors, servo node in the loop."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from autopilot import dronecan_wire as wire
from autopilot.configio import ConfigError
from autopilot.links.can_servo import CanServoConfig
from hil import scenario as hil_scenario
from sim_bridge import sitl
from sim_bridge.scenario import InitialState, SensorNoise
from sim_bridge.can_servo_node import CanServoNode, CanServoNodeConfig

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "configs" / "scenarios" / "paper_prediction.yaml"


def test_reads_the_paper_scenario_and_refuses_typos():
    sc = sitl.load_sim_scenario(PAPER)
    assert sc.sensors.heading_deg == 0.05 and sc.initial.east_m == 100.0 and sc.substeps == 1
    assert sc.vessel_path.name == "yupeng.yaml"
    with pytest.raises(ConfigError, match="sensor: unknown key"):
        sitl.load_sim_scenario(PAPER, [("sensor.heading_deg", 1.0)])


def test_sensors_are_exact_without_noise_and_draw_the_configured_sigma():
    """The one sensor model of both runners (sim_bridge.scenario.sense)."""
    sc = sitl.load_sim_scenario(PAPER)
    sim = sitl.build_simulator(sc, np.random.default_rng(1))
    for _ in range(50):
        sim.step(0.1)
    s = sim.state
    exact = sitl.sense(sim, sim.t_s, SensorNoise(), np.random.default_rng(7))
    assert (exact.north_m, exact.east_m, exact.yaw_rate_rad_s) == (s.north_m, s.east_m, s.r_rad_s)
    assert exact.sog_mps == sim.sog_mps and exact.cog_rad == pytest.approx(sim.cog_rad)
    rng = np.random.default_rng(7)
    noisy = [sitl.sense(sim, sim.t_s, SensorNoise(heading_deg=0.5, position_m=2.0), rng)
             for _ in range(4000)]
    dpsi = np.degrees([(n.heading_rad - exact.heading_rad + math.pi) % (2 * math.pi) - math.pi
                       for n in noisy])
    assert np.std(dpsi) == pytest.approx(0.5, rel=0.05)
    assert np.std([n.north_m - s.north_m for n in noisy]) == pytest.approx(2.0, rel=0.05)
    # hil's lockstep runner reads the same sections into the same classes
    assert hil_scenario.SensorNoise is SensorNoise and hil_scenario.InitialState is InitialState


def _node(channel: str) -> CanServoNode:
    bus = wire.open_can_bus("virtual", channel)
    from autopilot.types import ServoLimits
    return CanServoNode(bus, CanServoNodeConfig(), ServoLimits(35.0, 5.0))


def test_rudder_is_the_node_angle_and_holds_without_commands():
    sc = sitl.load_sim_scenario(PAPER, [("initial.rudder_deg", 4.0)])
    node = _node("sitl-test-hold")
    ship = sitl.SitlShip(sc, node)
    assert math.degrees(node.angle_rad) == pytest.approx(4.0)
    sender = wire.open_can_bus("virtual", "sitl-test-hold")
    tids = wire.TransferIdCounter()

    def command(unitless: float) -> None:
        msg = wire.make_array_command([(0, wire.COMMAND_TYPE_UNITLESS, unitless)])
        for f in wire.encode_transfer(msg, 10, tids.next("cmd"), 8):
            sender.send(f)

    wall = 0.0
    command(1.0)                         # full starboard: 35 deg at 5 deg/s of ship time
    for _ in range(30):                  # 3 s of ship time in 0.3 s of wall time
        wall += 0.01
        ship.step(wall)
        assert ship.sim.rudder_angle_rad == pytest.approx(node.angle_rad, abs=1e-12)
    assert math.degrees(node.angle_rad) == pytest.approx(4.0 + 15.0, abs=1e-6)
    for _ in range(100):                 # silence for 1 s of wall time: the node holds
        wall += 0.01
        ship.step(wall)
    assert node.timed_out
    held = node.angle_rad
    for _ in range(10):
        wall += 0.01
        ship.step(wall)
    assert node.angle_rad == held and ship.sim.rudder_angle_rad == pytest.approx(held, abs=1e-12)
    for f in [wire.encode_transfer(wire.make_array_command([(0, wire.COMMAND_TYPE_POSITION, 1e9)]),
                                   10, tids.next("cmd"), 8)[0]]:
        sender.send(f)                   # garbage command: refused, counted, no crash
    ship.step(wall + 0.01)
    assert node.stats.commands_rejected >= 1 and ship.node_errors == 0
    assert abs(math.degrees(ship.sim.rudder_angle_rad)) <= 35.0
    sender.close()
    node.close()


def test_link_defaults_are_those_of_the_sitl_autopilot_config():
    """`sim-bridge sitl` with no link options talks to `autopilot --config configs/autopilot/sitl.yaml`."""
    ap = yaml.safe_load((REPO / "configs/autopilot/sitl.yaml").read_text())
    args = sitl.add_sitl_arguments(argparse.ArgumentParser()).parse_args(["--scenario", "x.yaml"])
    assert args.nav_url.replace("udpout:", "udpin:") == ap["nav"]["url"]
    assert (args.can_interface, args.can_channel, args.can_port, args.can_hop_limit) == (
        ap["can"]["interface"], ap["can"]["channel"], ap["can"]["port"], ap["can"]["hop_limit"])
    servo = ap.get("can_servo", {})
    assert args.node_id == servo.get("servo_node_id", CanServoConfig().servo_node_id)
    assert args.autopilot_node_id == servo.get("node_id", CanServoConfig().node_id)
