"""hil.sitl.run without processes: the autopilot's counters from its log, argument checks.
(The whole run: tests/integration/test_sitl.py.)"""
import pytest

from autopilot.configio import ConfigError
from hil.scenario import load_scenario
from hil.sitl import run_sitl
from hil.sitl.run import parse_control_stats
from hil.sitl.setup import REPO

LOG = """INFO autopilot.app: started
INFO autopilot.app: control task: {"steps": 100, "late": 0, "max_dt_s": 0.1}
INFO autopilot.app: control task: {"steps": 4835, "late": 3, "max_dt_s": 0.2}
INFO autopilot.app: stopped
"""


def test_the_last_control_task_line_is_parsed():
    assert parse_control_stats(LOG) == {"steps": 4835, "late": 3, "max_dt_s": 0.2}
    assert parse_control_stats("INFO x: control task: {broken") is None
    assert parse_control_stats("nothing here") is None


@pytest.mark.parametrize("speed", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_speed_is_refused_before_anything_starts(tmp_path, speed):
    sc = load_scenario(REPO / "configs" / "scenarios" / "paper_prediction.yaml")
    with pytest.raises(ConfigError, match="speed"):
        run_sitl(sc, tmp_path / "out", speed=speed)
    assert not (tmp_path / "out").exists()
