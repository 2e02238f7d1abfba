"""hil.sitl.processes: a child with its log, an unexpected end named with the log, clean stop."""
import signal
import sys
import time

import pytest

from hil.sitl.errors import SitlError
from hil.sitl.processes import ManagedProcess

# The child installs its SIGINT handler itself, as the autopilot and the simulator do: a child of
# a background job (nohup, CI runners) starts with SIGINT ignored and would never see it.
SLEEPER = ("import signal, time; signal.signal(signal.SIGINT, signal.default_int_handler); "
           "print('up', flush=True); time.sleep(30)")


def wait_dead(p: ManagedProcess, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while p.alive() and time.monotonic() < end:
        time.sleep(0.02)


def test_stop_ends_a_running_child_with_sigint_and_keeps_its_log(tmp_path):
    p = ManagedProcess("sleeper", [sys.executable, "-c", SLEEPER], tmp_path / "s.log").start()
    end = time.monotonic() + 10.0
    while "up" not in p.tail() and time.monotonic() < end:
        time.sleep(0.02)
    assert p.alive() and p.check() is None
    cpu = p.cpu_s()
    assert cpu is not None and 0.0 <= cpu < 10.0
    rc = p.stop(timeout_s=5.0)
    assert rc == -signal.SIGINT or rc == 1                 # KeyboardInterrupt in the child
    assert not p.alive() and p.stop() == rc                # idempotent
    assert p.tail().startswith("up") and p.cpu_s() is None
    p.check()                                              # stopped by us: not an error


def test_an_unexpected_exit_is_an_error_naming_the_log(tmp_path):
    p = ManagedProcess("simulator", [sys.executable, "-c", "import sys; print('bad key'); sys.exit(2)"],
                       tmp_path / "sim.log").start()
    wait_dead(p)
    with pytest.raises(SitlError, match=r"simulator exited with code 2 .*sim\.log: bad key"):
        p.check()
    p.stop()


def test_a_normal_end_is_fine_when_allowed_and_stdout_goes_to_its_own_file(tmp_path):
    p = ManagedProcess("simulator", [sys.executable, "-c", "import sys; print('{}'); sys.stderr.write('log')"],
                       tmp_path / "sim.log", stdout_path=tmp_path / "summary.json", may_finish=True).start()
    wait_dead(p)
    p.check()
    assert p.stop() == 0
    assert (tmp_path / "summary.json").read_text().strip() == "{}" and p.tail() == "log"
