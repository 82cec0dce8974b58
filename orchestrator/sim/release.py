"""Release policies: which of the pending events may be handled now.

An event's `Footprint` names the agents whose state it writes and those it reads (a query reads
its target; a grant writes its agent and reads its neighbours). Two footprints conflict when one
writes an agent the other reads or writes. The one readiness rule, used by every protocol:

    an event may be handled once no event before it (in (time, phase, sequence) order) that is
    still pending or in flight conflicts with it,

and events of one instant and phase that conflict with each other are handled together (the
same-instant rule: neighbours due at one instant sample together, then plan together). The rule
holds a protocol to one duty: the work of an event (its handler, and the continuation of its
commands) may make only events within its footprint, so that nothing it makes can reach an agent
that other work has already taken past that instant (the environment checks it). A protocol
whose work can reach every agent at the same instant (a predictive rule's pushes, with no
lookahead) declares footprints that take every agent, and runs one group at a time.

`Sequential` hands over one instant and phase at a time and waits for every command it causes
(one instant at a time). `ConservativeParallel` hands over every group that the rule allows,
while commands are in flight (conservative synchronisation, as Chandy and Misra's, and as ns-3's
distributed scheduler grants windows): events of different agents whose order cannot change the
result run at the same time. The events, their order per agent, and every record are those of
the sequential order; only the number of hand-offs and the wall time change.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from typing import Callable, Iterable, Protocol

from .events import Event

Item = tuple[int, int, int, Event]     # (t_ns, phase, sequence, event): the queue's order


@dataclass(frozen=True, slots=True)
class Footprint:
    """The agents an event (or a command in flight) writes and reads."""

    writes: frozenset[int]
    reads: frozenset[int] = frozenset()

    def __or__(self, other: "Footprint") -> "Footprint":
        return Footprint(self.writes | other.writes, self.reads | other.reads)


def union(fps: Iterable[Footprint]) -> Footprint:
    """What all of ``fps`` write and read (at least one)."""
    it = iter(fps)
    fp = next(it)
    for other in it:
        fp = fp | other
    return fp


Group = tuple[list[Item], "Footprint | None"]   # events handed over together, and their footprint


class Release(Protocol):
    """How the environment takes events off its queue."""

    name: str
    waits: bool       # every command is answered before the next event is handled

    def select(self, queue: list[Item], horizon_ns: int, footprint: Callable[[Event], Footprint],
               busy_writes: set[int], busy_reads: set[int], n_agents: int) -> list[Group]: ...


class Sequential:
    """One instant and phase at a time: the earliest group, whole."""

    name = "sequential"
    waits = True

    def select(self, queue: list[Item], horizon_ns: int, footprint: Callable[[Event], Footprint],
               busy_writes: set[int], busy_reads: set[int], n_agents: int) -> list[Group]:
        if not queue or queue[0][0] >= horizon_ns:
            return []
        t, ph = queue[0][0], queue[0][1]
        group = []
        while queue and queue[0][0] == t and queue[0][1] == ph:
            group.append(heapq.heappop(queue))
        return [(group, None)]


class ConservativeParallel:
    """Every group the readiness rule allows now, earliest first, with its footprint."""

    name = "parallel"
    waits = False

    def select(self, queue: list[Item], horizon_ns: int, footprint: Callable[[Event], Footprint],
               busy_writes: set[int], busy_reads: set[int], n_agents: int) -> list[Group]:
        if not queue or queue[0][0] >= horizon_ns:
            return []
        W, R = set(busy_writes), set(busy_reads)   # what the earlier work writes and reads
        taken_all = W | R                          # agents no further work may write
        out: list[Group] = []
        back: list[Item] = []                      # looked at and not handed over: put back
        # the queue in order, popped only as far as it is looked at (the rest stays in the heap)
        pop = heapq.heappop
        while queue:
            t, ph = queue[0][0], queue[0][1]
            if t >= horizon_ns:
                break
            it = pop(queue)
            if not queue or queue[0][0] != t or queue[0][1] != ph:   # alone at (t, phase)
                fp = footprint(it[3])
                w, r = fp.writes, fp.reads
                if w.isdisjoint(W) and w.isdisjoint(R) and r.isdisjoint(W):
                    out.append(([it], fp))
                else:
                    back.append(it)
                W |= w
                R |= r
                taken_all |= w
                taken_all |= r
            else:
                same = [it]
                while queue and queue[0][0] == t and queue[0][1] == ph:
                    same.append(pop(queue))
                fps = [footprint(x[3]) for x in same]
                for comp in _components(fps):
                    fp = union(fps[c] for c in comp)
                    w, r = fp.writes, fp.reads
                    if w.isdisjoint(W) and w.isdisjoint(R) and r.isdisjoint(W):
                        out.append(([same[c] for c in comp], fp))
                    else:
                        back.extend(same[c] for c in comp)
                    W |= w
                    R |= r
                    taken_all |= w
                    taken_all |= r
            if len(taken_all) >= n_agents:   # every agent is taken: nothing further can go
                break
        push = heapq.heappush
        for it in back:
            push(queue, it)
        return out


def _components(fps: list[Footprint]) -> list[list[int]]:
    """The indexes of ``fps`` grouped by conflict (connected components), in order.

    Two footprints conflict when one writes an agent the other writes or reads (reads alone do
    not). So every footprint that writes an agent x is joined with every other that writes or
    reads x, agent by agent: the cost is the sum of the footprints' sizes, not the number of
    pairs (at N = 1,000, or under predict where every event reads its neighbours, the pairs
    were most of a run)."""
    n = len(fps)
    if n == 1:
        return [[0]]
    parent = list(range(n))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def join(a: int, b: int) -> None:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)

    writer: dict[int, int] = {}   # agent -> the first footprint that writes it
    for a, fp in enumerate(fps):
        for x in fp.writes:
            w = writer.setdefault(x, a)
            if w != a:
                join(w, a)
    for a, fp in enumerate(fps):
        for x in fp.reads:
            w = writer.get(x)
            if w is not None and w != a:
                join(w, a)
    comps: dict[int, list[int]] = {}
    for a in range(n):
        comps.setdefault(root(a), []).append(a)
    return sorted(comps.values())


RELEASES: dict[str, type] = {"sequential": Sequential, "parallel": ConservativeParallel}
