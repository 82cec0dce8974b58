"""Progress of a long job on stderr: a tqdm bar on a terminal, else one short line per 10 %.

One class for `run` (virtual seconds of a run) and `sweep` (runs of a sweep). On a terminal it
is a tqdm bar that clears itself when closed. Anywhere else (a CI log, a file, a pipe) a bar
would be a stream of carriage returns, and no output at all leaves a log silent for minutes:
there it writes one line each time another tenth of the total is reached, e.g.

    st (zenoh): 30% (0.450/1.500 s virtual, 12.3 s wall)
    sweep: 50% (6/12 runs, 40.1 s wall)

and nothing else (no line at creation or at `close`). The interface is that of the tqdm bar it
replaces: ``Progress(total, desc)``, ``update(delta)``, ``n``, ``set_postfix_str``, ``close``,
and ``update_to(value)`` for callers that know where they are rather than how far they moved.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

__all__ = ["Progress"]

#: The bar of a run (virtual seconds) on a terminal.
RUN_BAR_FORMAT = ("{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} s virtual "
                  "[{elapsed}<{remaining}]")


class Progress:
    """Progress towards ``total`` (virtual seconds with ``unit = "s"``, else a count of
    ``unit``), shown on ``stream`` (default: sys.stderr at creation).

    ``tty``: draw a tqdm bar (default: when ``stream`` is a terminal); otherwise one line per
    ``steps``-th of the total (10 %, 20 %, ... 100 %), however the updates fall: a jump over
    several steps gives one line, for the last step reached. ``monitor``: False stops tqdm's
    monitor thread (before forking workers). Also a context manager (closes on exit).
    """

    def __init__(self, total: float, desc: str, *, unit: str = "s", stream: IO[str] | None = None,
                 tty: bool | None = None, steps: int = 10, bar_format: str | None = None,
                 monitor: bool = True) -> None:
        self.total = float(total)
        self.desc = desc
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        if tty is None:
            isatty = getattr(self.stream, "isatty", None)
            tty = bool(isatty()) if callable(isatty) else False
        self.tty = tty
        self.steps = max(1, int(steps))
        self._n = 0.0
        self._shown = 0  # steps already written (lines mode)
        self._t0 = time.perf_counter()
        self._closed = False
        self._bar: Any = None
        if tty:
            from tqdm import tqdm

            if not monitor:
                tqdm.monitor_interval = 0
            if bar_format is None and unit == "s":
                bar_format = RUN_BAR_FORMAT
            kw = {"bar_format": bar_format} if bar_format is not None else {}
            self._bar = tqdm(total=self.total, unit=unit, desc=desc, leave=False,
                             file=self.stream, **kw)

    # -- the tqdm interface
    @property
    def n(self) -> float:
        """How far it is (the sum of the updates)."""
        return self._n

    def update(self, delta: float = 1) -> None:
        """Move on by ``delta``."""
        self.update_to(self._n + delta)

    def update_to(self, value: float) -> None:
        """Now at ``value`` (virtual seconds, runs, ...); a value below the last one is ignored."""
        if self._closed or value <= self._n:
            return
        delta = value - self._n
        self._n = float(value)
        if self._bar is not None:
            self._bar.update(delta)
            return
        if self.total <= 0:
            return
        reached = min(self.steps, int(self._n / self.total * self.steps + 1e-9))
        if reached > self._shown:
            self._shown = reached
            self._line(reached)

    def set_postfix_str(self, text: str) -> None:
        """What is being done now, shown after the bar (on a terminal only)."""
        if self._bar is not None and not self._closed:
            self._bar.set_postfix_str(text)

    def close(self) -> None:
        """Clear the bar (terminal); write nothing more. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- lines
    def _line(self, step: int) -> None:
        # the percentage reached (a jump from 0 to 1 of 4 runs shows 25%, not 20%)
        pct = max(100 * step // self.steps, min(100, int(100 * self._n / self.total + 1e-9)))
        wall = time.perf_counter() - self._t0
        if self.unit == "s":
            where = f"{self._n:.3f}/{self.total:.3f} s virtual"
        else:
            where = f"{self._n:g}/{self.total:g} {self.unit}s"
        try:
            print(f"{self.desc}: {pct}% ({where}, {wall:.1f} s wall)", file=self.stream, flush=True)
        except (OSError, ValueError):  # a closed or broken stderr must not stop the job
            pass
