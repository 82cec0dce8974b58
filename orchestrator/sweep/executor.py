"""What runs a sweep's cells: the interface every executor keeps (a local pool, a Dask cluster).

An executor takes the planned cells and yields one `Outcome` per cell *as the runs finish* (not in
cell order): the study records each finished cell at once (a campaign keeps it even if the sweep
is stopped later) and puts the table in cell order itself. ``on_start(index)`` is called when a
cell's run starts (progress shows the runs in flight). Closing the iterator early (an error,
Ctrl-C, a lost scheduler) stops the runs in flight and leaves no partial log at a cell's path:
a cell's log is either complete at ``cell.path`` or absent.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator, Protocol, Sequence

from .plan import Cell
from .results import SweepRow


@dataclass(frozen=True)
class Outcome:
    """How the run of cell ``index`` (its place in the planned list) ended: its ``row``, or what
    went wrong as one line of text (``error``); ``where`` names what ran it (``local``, a worker's
    address)."""

    index: int
    row: SweepRow | None = None
    error: str | None = None
    where: str = "local"

    @property
    def ok(self) -> bool:
        return self.error is None


class Executor(Protocol):
    """Runs cells; see the module's docstring for the contract."""

    #: What it is, as progress and the sweep's table show it (``local pool of 2``, ``dask at ...``).
    name: str

    def run(self, cells: Sequence[Cell],
            on_start: Callable[[int], None] | None = None) -> Iterator[Outcome]:
        """One `Outcome` per cell, in the order the runs finish."""
        ...
