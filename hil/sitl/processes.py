"""The child processes of a SITL run: start with a log file, check, stop cleanly, CPU time."""
from __future__ import annotations

import logging
import os
import signal
import subprocess
from pathlib import Path
from typing import Any

from hil.sitl.errors import SitlError
from hil.sitl.setup import REPO

log = logging.getLogger(__name__)


def process_cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far [s] (Linux /proc, 10 ms ticks).

    Raises:
        OSError, ValueError, IndexError: no such process, or no /proc here.
    """
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class ManagedProcess:
    """One child process with its log file; stop() is SIGINT, wait, SIGTERM, kill."""

    def __init__(self, name: str, argv: list[str], log_path: Path, stdout_path: Path | None = None,
                 cwd: Path = REPO, may_finish: bool = False) -> None:
        self.name = name
        self.may_finish = may_finish      # exit code 0 on its own is a normal end (simulator)
        self.argv = argv
        self.log_path = log_path
        self.stdout_path = stdout_path
        self.cwd = cwd
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None
        self.stopped_by_us = False
        self._files: list[Any] = []

    def start(self) -> "ManagedProcess":
        env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
        err = self.log_path.open("wb")
        out = self.stdout_path.open("wb") if self.stdout_path else err
        self._files = [err] + ([out] if out is not err else [])
        self.proc = subprocess.Popen(self.argv, cwd=self.cwd, env=env, stdout=out,
                                     stderr=subprocess.STDOUT if out is err else err)
        log.info("started %s (pid %d): %s", self.name, self.proc.pid, " ".join(self.argv))
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def check(self) -> None:
        """Raise SitlError if the process has ended on its own (but for a normal end)."""
        if self.proc is None or self.stopped_by_us or self.proc.poll() is None:
            return
        if not (self.may_finish and self.proc.returncode == 0):
            raise SitlError(f"{self.name} exited with code {self.proc.returncode} during the run; "
                            f"see {self.log_path}: {self.tail()}")

    def signal(self, sig: int) -> None:
        if self.alive():
            assert self.proc is not None
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """End the process cleanly if it still runs; returns its exit code (idempotent)."""
        if self.proc is None:
            return None
        self.stopped_by_us = True
        if self.proc.poll() is None:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.proc.send_signal(sig)
                try:
                    self.proc.wait(timeout_s)
                    break
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop on signal %d within %.0f s", self.name, sig, timeout_s)
            else:
                self.proc.kill()
                self.proc.wait(5.0)
        self.returncode = self.proc.returncode
        for f in self._files:
            f.close()
        self._files = []
        return self.returncode

    def cpu_s(self) -> float | None:
        """User + system CPU time used so far [s] (Linux /proc; None elsewhere or after exit)."""
        if not self.alive():
            return None
        assert self.proc is not None
        try:
            return process_cpu_s(self.proc.pid)
        except (OSError, ValueError, IndexError):
            return None

    def tail(self, n: int = 600) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:].strip()
        except OSError:
            return "(no log)"
