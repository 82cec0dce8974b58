"""What a boundary search finds (`orchestrator.sweep.boundary`): the parameters it can vary
(`SEARCHABLE`), the predicate on a run (`settles`), one run of a search (`Probe`) and the
boundary of one (rule, seed, fixed parameters) (`Boundary`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["DIVERGED", "OUTAGE_PERIOD_S", "SEARCHABLE", "SETTLES", "UNSETTLED", "Boundary", "Probe",
           "Searchable", "outcome_of", "settles"]

#: Outcomes of a probe: it settled (the predicate holds), it ran to the end without settling, or
#: its formation diverged (the run stopped there).
SETTLES, UNSETTLED, DIVERGED = "settles", "unsettled", "diverged"

#: The period of the outages ``network.outage_duty`` makes (seconds): every link is down for the
#: first ``duty`` fraction of each period, from t = 0.
OUTAGE_PERIOD_S = 0.1


@dataclass(frozen=True)
class Searchable:
    """A parameter the boundary search can vary: its default range, which end is bad, its unit,
    and what it means."""

    lo: float
    hi: float
    worse: str            # "up": runs fail as it grows; "down": as it shrinks
    unit: str             # "s", "" (a fraction), "B/s", "messages"
    help: str


#: Parameters `find_boundary` can search (the sweep's network parameters, and two derived ones).
SEARCHABLE: dict[str, Searchable] = {
    "network.delay": Searchable(1e-4, 0.1, "up", "s", "one-way delay of every message (s)"),
    "network.loss": Searchable(1e-3, 0.9, "up", "", "probability that a message is lost"),
    "network.bandwidth": Searchable(1e3, 1e6, "down", "B/s",
                                    "bytes/s per link (a message takes size / bandwidth to send)"),
    "network.burst": Searchable(1.0, 100.0, "up", "messages",
                                "mean length of a loss burst, in messages of a link: a "
                                "Gilbert-Elliott chain (all lost in the bad state, none in the "
                                "good one) with the long-run loss of network.loss (needed, "
                                "e.g. --param network.loss=0.05)"),
    "network.outage_duty": Searchable(0.01, 0.9, "up", "",
                                      f"fraction of each {OUTAGE_PERIOD_S * 1e3:g} ms during which "
                                      "every link is down (from its start)"),
}


def settles(row: Any) -> bool:
    """The predicate of a boundary search, on a sweep row (`SweepRow`): the run did not diverge
    and its D(t) stayed within 5 % of D(0) from some grid instant to the horizon (``settle5%D0``
    is a time). It depends on the horizon."""
    return row.diverged_at is None and row.settling_5pct_D0 is not None


def outcome_of(row: Any) -> str:
    """`SETTLES`, `DIVERGED` or `UNSETTLED` for a sweep row."""
    if settles(row):
        return SETTLES
    return DIVERGED if row.diverged_at is not None else UNSETTLED


@dataclass(frozen=True)
class Probe:
    """One run of a search: the parameter's value and what the run did."""

    value: float
    outcome: str                         # SETTLES, UNSETTLED or DIVERGED
    settling_s: float | None = None      # settle5%D0
    D_final: float | None = None
    diverged_at: float | None = None
    log: str = ""
    wall_time_s: float = 0.0

    @property
    def settled(self) -> bool:
        return self.outcome == SETTLES

    @classmethod
    def of_row(cls, value: float, row: Any) -> "Probe":
        """The probe of a finished sweep row."""
        return cls(value, outcome_of(row), row.settling_5pct_D0, row.D_final, row.diverged_at,
                   row.log, row.wall_time_s)


@dataclass(frozen=True)
class Boundary:
    """Where one (rule, seed, fixed parameters) stops settling along ``parameter``.

    ``status``: `FOUND` (``settled_at`` and ``failed_at`` bracket it), `BELOW` (the boundary is
    below ``lo``: the run fails there already, or for ``worse = "down"`` settles there), `ABOVE`
    (it is above ``hi``). ``probes`` are in the order they were run.
    """

    rule: str
    seed: int | None
    parameter: str
    params: dict
    lo: float
    hi: float
    rel_tol: float
    horizon: float
    status: str
    settled_at: float | None
    failed_at: float | None
    non_monotone: bool
    probes: tuple[Probe, ...]
    guaranteed: float | None = None      # the certificate's value for the parameter, if any
    certified: dict | None = None        # the certificate's h_max and tau_star (s), if any
    reply_timeout_s: float | None = None  # ST's reply timeout at the fixed parameters (s)

    @property
    def runs(self) -> int:
        return len(self.probes)

    @property
    def bracket(self) -> tuple[float, float] | None:
        """(low, high) values around the boundary, or None when it is out of the range."""
        if self.settled_at is None or self.failed_at is None:
            return None
        return (min(self.settled_at, self.failed_at), max(self.settled_at, self.failed_at))

    @property
    def value(self) -> float | None:
        """The bracket's midpoint (the boundary to +-rel_tol), or None out of the range."""
        b = self.bracket
        return None if b is None else (b[0] + b[1]) / 2

    @property
    def ratio(self) -> float | None:
        """The boundary over the certificate's guaranteed value, when both exist."""
        v = self.value
        return None if v is None or not self.guaranteed else v / self.guaranteed

    @property
    def failure(self) -> str | None:
        """What the first failing probe next to the boundary did (`UNSETTLED` or `DIVERGED`);
        out of the range, what the probe at the good end did when it failed."""
        if self.failed_at is None:
            first = self.probes[0] if self.probes else None
            return first.outcome if first is not None and not first.settled else None
        for p in self.probes:
            if self.failed_at is not None and p.value == self.failed_at:
                return p.outcome
        return None

    def to_json(self) -> dict:
        """The boundary as a JSON object."""
        return {"rule": self.rule, "seed": self.seed, "parameter": self.parameter,
                "params": dict(self.params), "range": [self.lo, self.hi], "rel_tol": self.rel_tol,
                "horizon": self.horizon, "status": self.status, "value": self.value,
                "bracket": list(self.bracket) if self.bracket else None,
                "settled_at": self.settled_at, "failed_at": self.failed_at,
                "non_monotone": self.non_monotone, "runs": self.runs,
                "guaranteed": self.guaranteed, "ratio": self.ratio, "certificate": self.certified,
                "reply_timeout_s": self.reply_timeout_s,
                "probes": [{"value": p.value, "outcome": p.outcome, "settling_s": p.settling_s,
                            "D_final": p.D_final, "diverged_at": p.diverged_at, "log": p.log,
                            "wall_time_s": p.wall_time_s} for p in self.probes]}

