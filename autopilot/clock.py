"""One clock abstraction for the whole product.

Core code never reads a clock: it receives `dt` or `stamp_s` as arguments. Only the
loop in `app.py`, the HIL runner and link adapters (for receipt stamps and timeouts)
hold a Clock.
"""
from __future__ import annotations

import selectors
import time
from typing import Protocol

Ready = list[tuple[selectors.SelectorKey, int]]


class Clock(Protocol):
    """Seconds, monotonic, never going back."""

    def now(self) -> float: ...

    def sleep_until(self, t_s: float) -> None: ...


class ManualClock:
    """Time that moves only when told to: tests and in-process lockstep."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t_s = t0_s

    def now(self) -> float:
        return self._t_s

    def sleep_until(self, t_s: float) -> None:
        self._t_s = max(self._t_s, t_s)

    def advance(self, dt: float) -> float:
        """Move time forward by dt [s] (>= 0) and return the new time."""
        self._t_s += max(dt, 0.0)
        return self._t_s

    def wait_readable(self, selector: selectors.BaseSelector, t_s: float) -> Ready:
        """Look at the selector without waiting; when nothing is ready, move to t_s."""
        ready = selector.select(0)
        if not ready:
            self.sleep_until(t_s)
        return ready


class MonotonicClock:
    """The boat's clock: time.monotonic()."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t_s: float) -> None:
        delay = t_s - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)

    def wait_readable(self, selector: selectors.BaseSelector, t_s: float) -> Ready:
        """Block until a descriptor the selector watches is readable, or until t_s [s]."""
        return selector.select(max(t_s - time.monotonic(), 0.0))


class SimFollowerClock:
    """SITL clock that follows the simulator's time carried in its sensor frames.

    `observe(sim_time_s)` is called by the input adapter for each frame; `now()`
    returns the newest simulator time seen, never going back. `sleep_until` waits
    on the wall clock only briefly, since time advances when frames arrive.
    """

    def __init__(self, poll_s: float = 0.0005) -> None:
        self._t_s = 0.0
        self._poll_s = poll_s
        self.frames = 0
        self.out_of_order = 0

    def observe(self, sim_time_s: float) -> None:
        self.frames += 1
        if sim_time_s < self._t_s:
            self.out_of_order += 1
            return
        self._t_s = sim_time_s

    def now(self) -> float:
        return self._t_s

    def sleep_until(self, t_s: float) -> None:
        if t_s > self._t_s:
            time.sleep(self._poll_s)
