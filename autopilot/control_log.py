"""The control log: one CSV row per control step of a mode that steers.

The boat's own record of what its controller did at each step (what ArduPilot keeps in its
dataflash log), at the control rate and on the control clock, where telemetry is sampled at
its stream rate: `hil run` over the links scores TEER/TEEF from it (docs/sitl.md). Off by
default (`control_log: true` writes `logs_dir/control-YYYYmmdd-HHMMSS.csv`, one per start). Rows only for steps that ran
the path controller (AUTO, GUIDED, RTL): HOLD and MANUAL steps have no controller output.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

COLUMNS = ("t_s", "mode", "psi_d_deg", "r_hat_deg_s", "f_hat_rad_s2", "cross_track_m", "track_error_m",
           "active_index", "saturated", "rudder_cmd_deg")


class ControlLog:
    """Appends rows to a CSV file (written through a buffer; `close` flushes)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._fh = path.open("w", newline="")
        self._writer = csv.writer(self._fh)
        self._writer.writerow(COLUMNS)
        self._last: Any = None
        self.rows = 0

    def record(self, t_s: float, mode: str, out: Any, command_rad: float) -> None:
        """One row for the controller output `out` (a ControlOutput) unless it was logged."""
        if out is None or out is self._last or self._fh.closed:
            return
        self._last = out
        self._writer.writerow((repr(t_s), mode, repr(math.degrees(out.psi_d_rad)),
                               repr(math.degrees(out.r_hat_rad_s)), repr(out.f_hat_rad_s2),
                               repr(out.cross_track_m), repr(out.track_error_m), out.active_index,
                               int(out.saturated), repr(math.degrees(command_rad))))
        self.rows += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def read_control_log(path: Path) -> dict[str, list[Any]]:
    """The log's columns (numbers as floats, mode as text); empty lists for an empty log.

    A row that does not parse (the last one of a process that was killed mid-write) is
    left out.
    """
    out: dict[str, list[Any]] = {c: [] for c in COLUMNS}
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            try:
                row = {c: (r[c] if c == "mode" else float(r[c])) for c in COLUMNS}
            except (TypeError, ValueError, KeyError):
                continue
            for c in COLUMNS:
                out[c].append(row[c])
    return out
