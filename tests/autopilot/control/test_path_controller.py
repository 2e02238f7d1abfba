"""The controller facade's circles of acceptance (what hil's scoring takes from it)."""
import math

import pytest

from autopilot.control.path_controller import acceptance_radii_m, controller_config
from autopilot.types import Waypoint

# a 90 deg starboard turn at waypoint 1, a 135 deg port turn at waypoint 2
WPS = [Waypoint(0.0, 0.0), Waypoint(1000.0, 0.0), Waypoint(1000.0, 1000.0), Waypoint(2000.0, 0.0)]


@pytest.mark.parametrize("turn_radius_m, expected", [
    # R tan(|turn| / 2), at least the acceptance radius, the ends keep the fixed circle
    (0.0, (100.0, 100.0, 100.0, 100.0)),
    (500.0, (100.0, 500.0, 500.0 * math.tan(math.radians(135.0) / 2), 100.0)),
    (50.0, (100.0, 100.0, 50.0 * math.tan(math.radians(135.0) / 2), 100.0)),    # 50 m < 100 m at wp 1
])
def test_radii_follow_the_wheel_over_rule(turn_radius_m, expected):
    cfg = controller_config({"guidance": {"acceptance_radius_m": 100.0,
                                          "wheel_over_turn_radius_m": turn_radius_m}})
    assert acceptance_radii_m(cfg, WPS) == pytest.approx(expected)


def test_a_waypoints_own_radius_wins():
    cfg = controller_config({"guidance": {"acceptance_radius_m": 100.0, "wheel_over_turn_radius_m": 500.0}})
    wps = [WPS[0], Waypoint(1000.0, 0.0, acceptance_m=30.0), *WPS[2:]]
    assert acceptance_radii_m(cfg, wps)[1] == 30.0
