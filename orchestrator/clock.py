"""The virtual clock of a run: integer nanoseconds and a queue of what is due when.

A heap of ``(time, priority, seq, item)`` (SimPy's `Environment` keeps the same): items due at
one instant come out by priority, then in the order they were scheduled, so ties never depend on
anything but the model. Time never goes back: `pop_due` refuses an item earlier than the current
instant, and `schedule` one earlier than now.
"""

from __future__ import annotations

import heapq
import itertools
from typing import Any, Callable

from .errors import RunError

from agent.units import NS, to_ns  # noqa: F401  (re-exported for older imports)


class ClockError(RunError):
    """The virtual clock was asked to go back in time."""


class Clock:
    """Virtual time of one run, from 0 to ``horizon_ns``; ``on_advance(now)`` hears each step."""

    def __init__(self, horizon_ns: int, on_advance: Callable[[int], None] | None = None) -> None:
        self.horizon_ns = horizon_ns
        self.now = 0
        self._queue: list[tuple[int, int, int, Any]] = []
        self._seq = itertools.count()
        self._on_advance = on_advance

    def schedule(self, t_ns: int, item: Any, priority: int = 0) -> None:
        """Make ``item`` due at ``t_ns`` (>= now); lower ``priority`` first among equal times."""
        if t_ns < self.now:
            raise ClockError(f"virtual clock: {item!r} scheduled at t = {t_ns} ns, before the "
                             f"current instant {self.now} ns; expected a time >= {self.now} ns")
        heapq.heappush(self._queue, (t_ns, priority, next(self._seq), item))

    def pending(self) -> bool:
        """Whether an item is due before the horizon."""
        return bool(self._queue) and self._queue[0][0] < self.horizon_ns

    def pop_due(self) -> tuple[int, list[Any]]:
        """Advance to the next instant and take every item due then, in (priority, seq) order."""
        if not self._queue:
            raise ClockError("virtual clock: nothing is scheduled")
        t = self._queue[0][0]
        self.advance(t)
        items = []
        while self._queue and self._queue[0][0] == t:
            items.append(heapq.heappop(self._queue)[3])
        return t, items

    def pop_group(self) -> tuple[int, int, list[Any]]:
        """Advance to the next instant and take the items due then with the lowest priority,
        in the order they were scheduled: (time, priority, items)."""
        if not self._queue:
            raise ClockError("virtual clock: nothing is scheduled")
        t, prio = self._queue[0][0], self._queue[0][1]
        self.advance(t)
        items = []
        while self._queue and self._queue[0][0] == t and self._queue[0][1] == prio:
            items.append(heapq.heappop(self._queue)[3])
        return t, prio, items

    def advance(self, t_ns: int) -> None:
        """Move the clock to ``t_ns`` (capped at the horizon); never back."""
        t = min(t_ns, self.horizon_ns)
        if t < self.now:
            raise ClockError(f"virtual clock would go back from {self.now} ns to {t} ns")
        if t > self.now:
            self.now = t
            if self._on_advance is not None:
                self._on_advance(t)
