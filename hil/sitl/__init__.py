"""Cross-process SITL (docs/sitl.md): `run_sitl` and what its callers need.

    setup.py      ports and CAN group, the autopilot's config, the scenario file, the mission
    processes.py  the child processes (start, check, stop, CPU time)
    telemetry.py  what the run records from the vehicle
    merge.py      the vehicle's telemetry laid onto the simulator's truth: the track
    run.py        the orchestrator (run_sitl)
    live.py       `hil sitl`: both processes kept running for a ground station of one's own
The ground station is hil.gcs.GroundStation, the project's one client.
"""
from hil.sitl.errors import SitlError
from hil.sitl.run import DEFAULT_SPEED, Progress, SitlRunResult, run_sitl
from hil.sitl.setup import SitlPorts, allocate_ports

__all__ = ["DEFAULT_SPEED", "Progress", "SitlError", "SitlPorts", "SitlRunResult", "allocate_ports", "run_sitl"]
