"""tools/mission.py: .plan <-> .waypoints conversion, and upload/download to the running process."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import REPO, VehicleProcess, mission_items, write_plan  # noqa: E402

sys.path.insert(0, str(REPO / "tools"))
import mission as tool  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def test_convert_round_trip_keeps_everything(tmp_path):
    plan = write_plan(tmp_path / "a.plan", mission_items(6))
    a = tool.load(plan)
    assert len(a) == 7 and math.isnan(a[1].param4)
    tool.save(tmp_path / "b.waypoints", a)
    b = tool.load(tmp_path / "b.waypoints")
    tool.save(tmp_path / "c.plan", b)
    c = tool.load(tmp_path / "c.plan")
    assert all(x.same_as(y) for x, y in zip(a, b)) and all(x.same_as(y) for x, y in zip(a, c))
    assert (tmp_path / "b.waypoints").read_text().startswith("QGC WPL 110\n0\t1\t0\t16")


def test_cli_upload_then_download(tmp_path):
    v = VehicleProcess(tmp_path).start()
    try:
        plan = write_plan(tmp_path / "six.plan", mission_items(6))
        run = [sys.executable, str(REPO / "tools" / "mission.py")]
        up = subprocess.run(run + ["upload", str(plan), "--to", f"udpin:127.0.0.1:{v.gcs_port}"],
                            capture_output=True, text=True, timeout=30)
        assert up.returncode == 0, up.stderr + up.stdout
        out = tmp_path / "back.waypoints"
        down = subprocess.run(run + ["download", str(out), "--from", f"udpin:127.0.0.1:{v.gcs_port}"],
                              capture_output=True, text=True, timeout=30)
        assert down.returncode == 0, down.stderr + down.stdout
        got, sent = tool.load(out), tool.load(plan)
        assert len(got) == 7
        assert all(x.same_as(y) for x, y in zip(got[1:], sent[1:]))
    finally:
        rc = v.stop()
    assert rc == 0
