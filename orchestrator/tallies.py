"""The counts of a run, from its records: one computation for a live run and for a log scan.

`Tally` takes `agent.records` records one by one, from the agents' reports as a run goes or from
a log read back, and `Tally.result` gives the object ``count --json`` prints: per agent the
triggers by condition (the paper's Tables 1 and 2; the initial sample at t = 0 is not a trigger),
the messages sent and received by kind with their bytes, the mean and minimum inter-event times;
the totals; the settling times of D(t). Under a network (only then, so that a run without one
keeps its counts as they were) also the messages delivered, lost and re-sent, and the age of the
neighbour values used at the events (mean and max, in seconds).
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Iterable

import numpy as np

from agent.records import (COND_INIT, FATE_DELIVERED, NS, EventRecord, FormationRecord, MessageRecord,
                            Record)

from .metrics import settling_report


class _AgentCounts:
    __slots__ = ("triggers", "sent", "received", "bytes_sent", "bytes_received", "sample_times",
                 "delivered", "lost", "resent", "ages", "unheard")

    def __init__(self) -> None:
        self.triggers: Counter = Counter()
        self.sent: Counter = Counter()
        self.received: Counter = Counter()
        self.bytes_sent = 0
        self.bytes_received = 0
        self.sample_times: list[int] = []
        self.delivered = 0       # of the messages it sent (under a network)
        self.lost = 0
        self.resent = 0
        self.ages: list[int] = []   # ns, of each neighbour value used at its events
        self.unheard = 0            # neighbour values it had never received when it used them


class Tally:
    """Counts of agents 1..``n_agents`` (more appear if a record names them)."""

    def __init__(self, n_agents: int, conditions: Iterable[str]) -> None:
        self.conditions = tuple(conditions)
        self._agents: dict[int, _AgentCounts] = {i: _AgentCounts() for i in range(1, n_agents + 1)}
        self._t: list[float] = []
        self._D: list[float] = []
        self.last_ns = 0
        self.network = False       # a record of the run carried a network's fate or ages
        # messages without a fate as they come: (sender, receiver, kind) -> [count, bytes],
        # folded into the agents' counts when these are read (`_fold`): one look-up a message
        self._pairs: dict[tuple[int, int, str], list[int]] = {}
        # messages with a fate, likewise: (sender, receiver, kind, delivered, resent) -> [count, bytes]
        self._fated: dict[tuple[int, int, str, bool, bool], list[int]] = {}

    def _of(self, i: int) -> _AgentCounts:
        a = self._agents.get(i)
        if a is None:
            a = self._agents[i] = _AgentCounts()
        return a

    def add(self, rec: Record) -> None:
        """Count one record (state and error records count nothing)."""
        if type(rec) is MessageRecord:
            self.message(rec)
        elif type(rec) is EventRecord:
            self.event(rec)
        elif type(rec) is FormationRecord:
            self.formation(rec)
        self.last_ns = max(self.last_ns, rec.t_ns)

    def event(self, ev: EventRecord) -> None:
        a = self._of(ev.agent)
        if ev.condition != COND_INIT:
            a.triggers[ev.condition] += 1
        a.sample_times.append(ev.t_ns)
        if ev.t_sample_ns >= 0:
            self.network = True
            for _, age in ev.ages_ns:
                if age >= 0:
                    a.ages.append(age)
                else:
                    a.unheard += 1

    def event_sample(self, agent: int, t_ns: int, condition: str) -> None:
        """`event` of an event record without a network, from its fields."""
        a = self._agents.get(agent) or self._of(agent)
        if condition != COND_INIT:
            a.triggers[condition] += 1
        a.sample_times.append(t_ns)

    def message_sent(self, sender: int, receiver: int, kind: str, nbytes: int) -> None:
        """`message` of a message record without a fate (delivered as sent), from its fields."""
        key = (sender, receiver, kind)
        c = self._pairs.get(key)
        if c is None:
            c = self._pairs[key] = [0, 0]
        c[0] += 1
        c[1] += nbytes

    def _fold(self) -> None:
        """Move the counts of `message_sent` and `message` into the agents' counts."""
        pairs, self._pairs = self._pairs, {}
        for (sender, receiver, kind), (count, nbytes) in pairs.items():
            s, d = self._of(sender), self._of(receiver)
            s.sent[kind] += count
            s.bytes_sent += nbytes
            d.received[kind] += count
            d.bytes_received += nbytes
        fated, self._fated = self._fated, {}
        for (sender, receiver, kind, delivered, resent), (count, nbytes) in fated.items():
            s, d = self._of(sender), self._of(receiver)
            s.sent[kind] += count
            s.bytes_sent += nbytes
            if resent:
                s.resent += count
            if not delivered:
                s.lost += count
                continue
            s.delivered += count
            d.received[kind] += count
            d.bytes_received += nbytes

    def message(self, m: MessageRecord) -> None:
        if not m.fate:
            self.message_sent(m.sender, m.receiver, m.kind, m.nbytes)
            return
        self.network = True
        key = (m.sender, m.receiver, m.kind, m.fate == FATE_DELIVERED, bool(m.resent))
        c = self._fated.get(key)
        if c is None:
            c = self._fated[key] = [0, 0]
        c[0] += 1
        c[1] += m.nbytes

    def formation(self, f: FormationRecord) -> None:
        self._t.append(f.t_ns / NS)
        self._D.append(f.D)

    @property
    def formation_series(self) -> tuple[np.ndarray, np.ndarray]:
        """(t in s, D) on the recording grid, as counted so far."""
        return np.array(self._t), np.array(self._D)

    def agent_rows(self) -> list[dict]:
        self._fold()
        rows = []
        for i in sorted(self._agents):
            a = self._agents[i]
            by_cond = {c: int(a.triggers.get(c, 0)) for c in self.conditions}
            for c, k in sorted(a.triggers.items()):
                by_cond.setdefault(c, int(k))
            times = a.sample_times
            gaps = np.diff(np.array(times, dtype=np.int64)) if len(times) > 1 else None
            row: dict[str, Any] = {
                "id": i,
                "triggers": {"total": sum(by_cond.values()), "by_condition": by_cond},
                "messages": {
                    "sent": int(sum(a.sent.values())), "received": int(sum(a.received.values())),
                    "bytes_sent": a.bytes_sent, "bytes_received": a.bytes_received,
                    "sent_by_kind": dict(sorted(a.sent.items())),
                    "received_by_kind": dict(sorted(a.received.items())),
                },
                "inter_event": {
                    "mean_s": float(gaps.mean() / NS) if gaps is not None else None,
                    "min_s": float(gaps.min() / NS) if gaps is not None else None,
                },
            }
            if self.network:
                m = row["messages"]
                m["delivered"], m["lost"], m["resent"] = a.delivered, a.lost, a.resent
                ages = np.array(a.ages, dtype=np.float64) / NS
                row["age_of_information"] = {
                    "mean_s": float(ages.mean()) if ages.size else None,
                    "max_s": float(ages.max()) if ages.size else None,
                    "uses": int(ages.size), "never_heard": a.unheard,
                }
            rows.append(row)
        return rows

    def result(self, rule: str | None, horizon: float | None) -> dict[str, Any]:
        """The object ``count --json`` prints. ``strategy`` repeats ``rule`` for older readers."""
        rows = self.agent_rows()
        mins = [r["inter_event"]["min_s"] for r in rows if r["inter_event"]["min_s"] is not None]
        t, D = self.formation_series
        out = {
            "rule": rule,
            "strategy": rule,
            "conditions": list(self.conditions),
            "agents": rows,
            "totals": {"triggers": sum(r["triggers"]["total"] for r in rows),
                       "messages": sum(r["messages"]["sent"] for r in rows),
                       "bytes": sum(r["messages"]["bytes_sent"] for r in rows)},
            "settling": settling_report(t, D),
            "min_inter_event_s": min(mins) if mins else None,
            "horizon": horizon,
        }
        if self.network:
            tot = out["totals"]
            for k in ("delivered", "lost", "resent"):
                tot[k] = sum(r["messages"][k] for r in rows)
            ages = np.concatenate([np.array(self._of(r["id"]).ages, dtype=np.float64) for r in rows]
                                  or [np.zeros(0)]) / NS
            tot["age_of_information"] = {"mean_s": float(ages.mean()) if ages.size else None,
                                         "max_s": float(ages.max()) if ages.size else None}
        return out

