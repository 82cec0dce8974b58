"""What a run produced: its log, its counts and how it went (`RunResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class RunResult:
    """What a run produced: the log and its counts (``tallies``, what ``count --json`` prints)."""

    rule: str
    transport: str
    path: Path
    run_id: str
    tallies: dict = field(repr=False)
    wall_time_s: float
    horizon: float
    diverged: dict | None = None    # {"t": s, "D": value or None} when the formation diverged
    grants: dict | None = None      # how instants were granted: {"order": ..., "rounds": ...}

    @property
    def conditions(self) -> tuple[str, ...]:
        return tuple(self.tallies["conditions"])

    @property
    def agents(self) -> list[dict]:
        return self.tallies["agents"]

    @property
    def settling(self) -> dict:
        return self.tallies["settling"]

    @property
    def total_triggers(self) -> int:
        return self.tallies["totals"]["triggers"]

    @property
    def total_messages(self) -> int:
        return self.tallies["totals"]["messages"]

    @property
    def min_inter_event_s(self) -> float | None:
        return self.tallies["min_inter_event_s"]
