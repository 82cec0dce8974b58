"""Progress of a long job on stderr: a tqdm bar on a terminal, else one short line per 10 %.

`Progress` counts the virtual seconds of a run (`run`), or anything else in a unit of its own;
`CellProgress`, below, the cells of a study (`sweep`). On a terminal it
is a tqdm bar that clears itself when closed. Anywhere else (a CI log, a file, a pipe) a bar
would be a stream of carriage returns, and no output at all leaves a log silent for minutes:
there it writes one line each time another tenth of the total is reached, e.g.

    st (zenoh): 30% (0.450/1.500 s virtual, 12.3 s wall)
    copies: 50% (6/12 files, 40.1 s wall)

and nothing else (no line at creation or at `close`). The interface is that of the tqdm bar it
replaces: ``Progress(total, desc)``, ``update(delta)``, ``n``, ``set_postfix_str``, ``close``,
and ``update_to(value)`` for callers that know where they are rather than how far they moved.

`CellProgress` is that of a study's cells (`sweep`, a campaign): how many are done, running,
failed and skipped (finished by an earlier run of the campaign), and the time left at the pace
so far, after the bar on a terminal and in each line elsewhere (the time left is that of 10 s per
cell ended so far):

    sweep: 50% (6/12 runs: 5 done, 1 failed, 2 running, 3 skipped; 60.0 s wall, about 1 min 00 s left)
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any, Callable

__all__ = ["CellProgress", "Progress"]

#: The bar of a run (virtual seconds) on a terminal.
RUN_BAR_FORMAT = ("{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} s virtual "
                  "[{elapsed}<{remaining}]")
#: The bar of a study's cells on a terminal (the counts and time left are its postfix).
CELL_BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} runs [{elapsed}{postfix}]"


class Progress:
    """Progress towards ``total`` (virtual seconds with ``unit = "s"``, else a count of
    ``unit``), shown on ``stream`` (default: sys.stderr at creation).

    ``tty``: draw a tqdm bar (default: when ``stream`` is a terminal); otherwise one line per
    ``steps``-th of the total (10 %, 20 %, ... 100 %), however the updates fall: a jump over
    several steps gives one line, for the last step reached. ``monitor``: False stops tqdm's
    monitor thread (before forking workers). ``clock``: the wall clock of the lines (tests).
    Also a context manager (closes on exit).
    """

    def __init__(self, total: float, desc: str, *, unit: str = "s", stream: IO[str] | None = None,
                 tty: bool | None = None, steps: int = 10, bar_format: str | None = None,
                 monitor: bool = True, clock: Callable[[], float] = time.perf_counter) -> None:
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
        self._clock = clock
        self._t0 = clock()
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
        wall = self._clock() - self._t0
        if self.unit == "s":
            where = f"{self._n:.3f}/{self.total:.3f} s virtual"
        else:
            where = f"{self._n:g}/{self.total:g} {self.unit}s"
        self._write(f"{self.desc}: {pct}% ({where}, {wall:.1f} s wall)")

    def _write(self, line: str) -> None:
        try:
            print(line, file=self.stream, flush=True)
        except (OSError, ValueError):  # a closed or broken stderr must not stop the job
            pass


def duration_text(s: float) -> str:
    """A time left as people say it: ``40 s``, ``3 min 20 s``, ``1 h 05 min``."""
    s = max(0, int(round(s)))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class CellProgress(Progress):
    """Progress of the ``total`` cells a study runs now, ``skipped`` more having finished before
    (a campaign run again): `started` when a run starts, `finished` when it ends. The time left
    is the wall time so far per cell ended, times the cells still to end (it counts in the
    runs at once of a pool). A study with skipped cells says so in one line at the start.
    The other arguments are `Progress`'s."""

    def __init__(self, total: int, desc: str = "sweep", *, skipped: int = 0,
                 stream: IO[str] | None = None, tty: bool | None = None, steps: int = 10,
                 monitor: bool = True, clock: Callable[[], float] = time.perf_counter) -> None:
        self.skipped = int(skipped)
        self.done = self.failed = self.running = 0
        self.stream = stream if stream is not None else sys.stderr
        if self.skipped:  # before the bar, on a line of its own
            self._write(f"{desc}: {self.skipped} of {self.skipped + int(total)} cells finished "
                        f"before, skipped; {int(total)} to run")
        super().__init__(total, desc, unit="run", stream=self.stream, tty=tty, steps=steps,
                         bar_format=CELL_BAR_FORMAT, monitor=monitor, clock=clock)
        self._postfix()

    def started(self) -> None:
        """A cell's run started."""
        self.running += 1
        self._postfix()

    def finished(self, ok: bool = True) -> None:
        """A cell's run ended: done (``ok``) or failed."""
        self.running = max(0, self.running - 1)
        if ok:
            self.done += 1
        else:
            self.failed += 1
        self._postfix()
        self.update(1)

    def counts_text(self) -> str:
        """``5 done, 1 failed, 2 running, 3 skipped``."""
        return (f"{self.done} done, {self.failed} failed, {self.running} running, "
                f"{self.skipped} skipped")

    def left_s(self) -> float | None:
        """The wall time left at the pace so far (None before a cell has ended)."""
        ended = self.done + self.failed
        if ended == 0:
            return None
        return (self._clock() - self._t0) / ended * max(0.0, self.total - ended)

    def left_text(self) -> str:
        left = self.left_s()
        return "time left not known yet" if left is None else f"about {duration_text(left)} left"

    def _postfix(self) -> None:
        self.set_postfix_str(f"{self.counts_text()}, {self.left_text()}")

    def _line(self, step: int) -> None:
        pct = max(100 * step // self.steps, min(100, int(100 * self._n / self.total + 1e-9)))
        wall = self._clock() - self._t0
        self._write(f"{self.desc}: {pct}% ({self._n:g}/{self.total:g} runs: {self.counts_text()}; "
                    f"{wall:.1f} s wall, {self.left_text()})")
