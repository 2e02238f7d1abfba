"""The autopilot as a MAVLink vehicle (docs/mavlink.md): the package's public facade.

`app.py` builds one `MavlinkVehicle` from the `mavlink:` section (`MavlinkConfig`) and
calls `service()` from its loop; `vehicle.py` lists the files of the protocol services.
"""
from autopilot.links.mavlink.link import LinkStats, MavlinkConfig
from autopilot.links.mavlink.vehicle import MavlinkVehicle, NavProvider, RudderState

__all__ = ["LinkStats", "MavlinkConfig", "MavlinkVehicle", "NavProvider", "RudderState"]
