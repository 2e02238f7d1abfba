"""MAVLink 2 and the dialect, chosen in one place (docs/mavlink.md, "Dialect").

Every MAVLink user of the project (the vehicle, the position input, the simulator's sensor
output, the ground-station client, tools and tests) imports `mavutil` and `dialect` from here
instead of from pymavlink, so the wire version and the dialect are decided once.

pymavlink picks the wire version from the environment: `mavutil.set_dialect()` reads
`MAVLINK20` when it is called (and once when `mavutil` is first imported). This module sets it
and calls `set_dialect()` again, so the choice holds whatever imported pymavlink first, and
child processes we start (MAVProxy in the tests) inherit it. This is the project's only
environment write and its only import-time work with pymavlink; it is a leaf module (imports
pymavlink and the standard library only), so `sim_bridge` and `hil` may use it.
"""
from __future__ import annotations

import os

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as dialect

DIALECT_NAME = "ardupilotmega"      # ArduPilot's dialect: Rover modes, MAV_AUTOPILOT_ARDUPILOTMEGA
WIRE_VERSION = 2

os.environ["MAVLINK20"] = "1"
mavutil.set_dialect(DIALECT_NAME)

__all__ = ["DIALECT_NAME", "WIRE_VERSION", "dialect", "mavutil"]
