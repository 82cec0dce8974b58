"""Running the cells of a sweep here: `LocalPool`, one by one or in a pool of forked processes.

`LocalPool` keeps the `orchestrator.sweep.executor.Executor` contract: it yields one `Outcome`
per cell as the runs finish. With ``jobs`` > 1 it forks one worker per cell, up to ``jobs`` at a
time, from this process: the worker inherits the planned cells (scenarios hold compiled
expressions, which do not pickle) and the imports already made, so it starts at once; it sends
back its row, or what went wrong as text, through a pipe.

A cell's log is written as ``<log>.partial`` and renamed to the cell's path only when its run
has finished and its row is read: a log at a cell's path is always a finished run. A run that
fails, or is interrupted, keeps its log (finished, with its error record) as
``<stem>.failed.mcap`` or ``<stem>.interrupted.mcap`` beside it, for `count` and `replay`.
"""

from __future__ import annotations

import dataclasses
import itertools
import multiprocessing
import os
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from .executor import Outcome
from .plan import Cell
from .results import SweepRow, violations_13


def partial_path(path: Path) -> Path:
    """Where a cell's log is written while its run is under way: ``<log>.partial``."""
    return path.with_name(path.name + ".partial")


def failed_path(path: Path, interrupted: bool = False) -> Path:
    """Where the log of a failed (``<stem>.failed.mcap``) or interrupted
    (``<stem>.interrupted.mcap``) run is kept."""
    return path.with_name(f"{path.stem}.{'interrupted' if interrupted else 'failed'}{path.suffix}")


def run_cell(cell: Cell) -> SweepRow:
    """Run one cell in-process (or over Zenoh, as its transport says) and read its row back.

    The log is written at `partial_path` and renamed to ``cell.path`` once the row is read; a
    log already at ``cell.path`` (an earlier sweep's, replaced) is removed first. A run that
    raises leaves its log at `failed_path` and nothing at ``cell.path``."""
    from .. import simulation

    path = Path(cell.path)
    tmp = partial_path(path)
    for stale in (path, failed_path(path), failed_path(path, True)):
        stale.unlink(missing_ok=True)
    t0 = time.perf_counter()
    try:
        swarm = simulation.make_swarm(cell.transport, cell.scenario.n_agents)
        res = simulation.run(cell.scenario, cell.design, cell.rule, swarm,
                             simulation.RunOptions(path=tmp, progress=False))
        wall = time.perf_counter() - t0
        counted = violations_13(tmp, float(cell.design.mu_e), cell.scenario.n_agents)
        row = SweepRow.of_run(cell.rule, cell.seed, cell.params, tmp, res, wall, counted)
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp.exists():
            os.replace(tmp, failed_path(path, not isinstance(exc, Exception)))
        raise
    return dataclasses.replace(row, log=str(path))


def fork_available() -> bool:
    """Whether this platform can fork workers (a parallel sweep needs it)."""
    return "fork" in multiprocessing.get_all_start_methods()


def describe_failure(exc: BaseException) -> str:
    """What went wrong in a run, as one line: ``RunError: ...`` (``interrupted`` for Ctrl-C)."""
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted"
    return f"{type(exc).__name__}: {exc}"


#: The cells of the runs under way in forked workers, by slot: set before a worker forks, read by
#: it (a cell is not pickled: it holds compiled expressions).
_CELLS: dict[int, Cell] = {}
_SLOTS = itertools.count()


def _worker(slot: int, conn: Any) -> None:
    """A forked worker: run the cell of ``slot``, send its row (or what went wrong, as text) and
    exit."""
    send_row(_CELLS[slot], conn)


def send_row(cell: Cell, conn: Any) -> None:
    """Run ``cell`` in a forked worker and send ("row", its row) or ("error", what went wrong,
    as text) over ``conn``, then close it: what every sweep's worker does."""
    try:
        conn.send(("row", run_cell(cell)))
    except BaseException as exc:  # noqa: BLE001 - reported by the parent
        conn.send(("error", describe_failure(exc)))
    finally:
        conn.close()


class LocalPool:
    """The `Executor` of this machine: ``jobs`` = 1 runs the cells one after the other in this
    process; more forks up to ``jobs`` workers at a time (one process per run; no Zenoh session
    or other thread may be open here when they fork).

    Closing the iterator early (an error, Ctrl-C) sends SIGINT to the runs in flight, which
    finish their logs as interrupted (at `failed_path`), and waits for them; no further run
    starts. A run that raises an ``Exception`` is an `Outcome` with its ``error``; Ctrl-C in
    the one-by-one path propagates (after the run's log is finished)."""

    def __init__(self, jobs: int = 1) -> None:
        self.jobs = max(1, int(jobs))
        self.name = "this process" if self.jobs == 1 else f"a local pool of {self.jobs}"

    def run(self, cells: Sequence[Cell],
            on_start: Callable[[int], None] | None = None) -> Iterator[Outcome]:
        """One `Outcome` per cell, in the order the runs finish."""
        if self.jobs > 1 and len(cells) > 1:
            return self._parallel(list(cells), on_start)
        return self._one_by_one(cells, on_start)

    @staticmethod
    def _one_by_one(cells: Sequence[Cell],
                    on_start: Callable[[int], None] | None) -> Iterator[Outcome]:
        for k, cell in enumerate(cells):
            if on_start is not None:
                on_start(k)
            try:
                row = run_cell(cell)
            except Exception as exc:  # noqa: BLE001 - the study decides what a failure does
                yield Outcome(k, error=describe_failure(exc))
                continue
            yield Outcome(k, row=row)

    def _parallel(self, cells: list[Cell],
                  on_start: Callable[[int], None] | None) -> Iterator[Outcome]:
        pending = iter(enumerate(cells))
        runs = fork_runs(lambda: next(((cell, k) for k, cell in pending), None), self.jobs, on_start)
        try:
            for k, kind, value in runs:
                yield Outcome(k, row=value) if kind == "row" else Outcome(k, error=value)
        finally:
            runs.close()


def fork_runs(take: Callable[[], tuple[Cell, Any] | None], jobs: int,
              on_start: Callable[[Any], None] | None = None) -> Iterator[tuple[Any, str, Any]]:
    """Run cells in up to ``jobs`` forked workers, one process per run: whenever a worker is
    free, ``take()`` gives the next ``(cell, tag)`` to start (None: none for now; it is asked
    again after each run ends, so what the caller adds meanwhile starts then). Yields
    ``(tag, "row", row)`` or ``(tag, "error", what went wrong)`` as each run ends, in the order
    they end; ends when no run is under way and ``take()`` gives none. ``on_start(tag)`` is told
    of each run as it starts.

    Closing the iterator early (an error, Ctrl-C) sends SIGINT to the runs in flight, which
    finish their logs as interrupted (at `failed_path`), and waits for them (a worker that does
    not end in 10 s is killed, and its partial log removed); no further run starts. No Zenoh
    session or other thread may be open here when the workers fork."""
    import signal
    from multiprocessing.connection import wait

    # a run's imports made once here, before the forks, rather than again in every worker
    # (importing opens no session and starts no thread)
    from .. import simulation  # noqa: F401

    ctx = multiprocessing.get_context("fork")
    running: dict[int, tuple[Any, Any, Any]] = {}
    try:
        while True:
            while len(running) < jobs:
                nxt = take()
                if nxt is None:
                    break
                cell, tag = nxt
                slot = next(_SLOTS)
                _CELLS[slot] = cell
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_worker, args=(slot, send), daemon=True)
                proc.start()
                send.close()
                running[slot] = (proc, recv, tag)
                if on_start is not None:
                    on_start(tag)
            if not running:
                return
            ready = wait([recv for _, recv, _ in running.values()])
            for slot, (proc, recv, tag) in sorted(running.items()):
                if recv not in ready:
                    continue
                try:
                    kind, value = recv.recv()
                except EOFError:
                    proc.join()
                    kind, value = "error", f"its worker process ended with exit code {proc.exitcode}"
                proc.join()
                recv.close()
                del running[slot]
                del _CELLS[slot]
                yield tag, kind, value
    finally:
        for proc, _, _ in running.values():
            try:
                os.kill(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        for slot, (proc, recv, _) in running.items():
            proc.join(10.0)
            if proc.is_alive():  # killed: its log was never finished; none is left
                proc.kill()
                proc.join()
                partial_path(Path(_CELLS[slot].path)).unlink(missing_ok=True)
            recv.close()
            _CELLS.pop(slot, None)
