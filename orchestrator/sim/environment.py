"""The environment of a run: it owns virtual time and is the one loop over what is due.

Its queue holds typed events (`orchestrator.sim.events`) in (time, phase, sequence) order, so ties
never depend on anything but the model. `run(protocol)` hands the events to the protocol's
handlers as the release policy (`orchestrator.sim.release`) allows; a handler schedules further
events (`schedule`), commands agents (`command`: its continuation runs with their reports) and
records (`record`). Here, and only here: the check that time never goes back, the check that an
agent's next instant is later, the release of records to the recorder, and the run's verdicts
(kept by the books): divergence, raised on this thread as soon as the row that shows it is
complete, and Zeno behaviour, as soon as the event that shows it is recorded.

The protocol (a rule's mode over its links) decides what happens; the release decides when it
may; the swarm runs the agents (in this process or as processes over Zenoh).
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from typing import Callable, Iterable, Protocol as _Protocol

from agent import wire
from agent.records import EventRecord, MessageRecord, Sample

from ..errors import RunError
from ..swarm import Swarm
from .books import Books
from .events import Event, Phase
from .links import Links
from .release import Footprint, Item, Release

Nbrs = dict[int, tuple[tuple[int, float], ...]]

#: Micro-steps of one instant before the run is failed: the length of a chain of work that
#: schedules work at the current instant in an earlier phase, which schedules more, ... A rule
#: that keeps to its reading needs a handful (a control event's push, its arrival, the receiver's
#: push and control event ...), however many agents take part: the bound is on the chain's
#: length, not on how many events each step makes (2|E| push arrivals at t = 0 are one step).
MAX_MICROSTEPS = 64

#: Phase by value (a tuple index, not the enum's call, on the loop's path).
_PHASES = tuple(sorted(Phase))


class ClockError(RunError):
    """Virtual time was asked to go back."""


class Protocol(_Protocol):
    """What a rule mode does at its events: the handlers of one protocol file."""

    def start(self, env: "Environment") -> None: ...

    def footprint(self, event: Event) -> Footprint: ...

    def handle(self, env: "Environment", t_ns: int, phase: Phase, events: list[Event]) -> None: ...


@dataclass(slots=True)
class _Job:
    """Commands in flight: issued at (t, phase), answered by ``left`` still, then ``then``."""

    t: int
    phase: int
    left: set[int]
    reports: dict[int, wire.Report]
    then: Callable[[dict[int, wire.Report]], None]
    footprint: Footprint
    depth: int = 0    # the micro-step of its instant that the work which issued it was at


class Environment:
    """Virtual time of one run from 0 to ``horizon_ns`` over the agents ``nbrs`` of ``swarm``."""

    def __init__(self, swarm: Swarm, books: Books, nbrs: Nbrs, horizon_ns: int, release: Release,
                 links: Links, on_time: Callable[[int], None] | None = None) -> None:
        self.swarm = swarm
        self.run_id = swarm.run_id
        self.books = books
        self.nbrs = nbrs
        self.adj = {i: tuple(j for j, _ in nbrs[i]) for i in nbrs}
        self.agents = sorted(nbrs)
        self.horizon_ns = horizon_ns
        self.release = release
        self.links = links
        self.now = 0                 # the instant of the work being done
        self.phase = Phase.SAMPLE    # and its phase
        self.handoffs = 0            # times the release handed events over
        self._queue: list[Item] = []
        self._seq = itertools.count()
        self._scheduled = 0           # events ever scheduled
        self._jobs: dict[int, _Job] = {}
        self._job_of: dict[int, int] = {}
        self._job_ids = itertools.count(1)
        self._released = 0
        self._depth = 0                      # the micro-step of the work being done
        self._depth_of: dict[int, int] = {}  # queue sequence number -> its micro-step (if > 0)
        self._on_time = on_time
        self._footprint: Callable[[Event], Footprint] | None = None
        self._outbox: dict[int, bytes] = {}
        self._outbox_what: list[str] = []
        self._within: Footprint | None = None   # the footprint of the work being done
        # a swarm in this process takes the commands as objects (nothing to decode); others
        # their encodings
        self._objects = bool(getattr(swarm, "takes_messages", False))

    # ---------------------------------------------------------------- what handlers call
    def schedule(self, t_ns: int, event: Event) -> None:
        """Make ``event`` due at ``t_ns``: now or later (at now, an earlier phase than the one
        running is a further micro-step of this instant)."""
        if t_ns < self.now:
            raise ClockError(f"virtual clock: {event!r} scheduled at t = {t_ns} ns, before the "
                             f"current instant {self.now} ns; expected a time >= {self.now} ns")
        depth = 0
        if t_ns == self.now:
            depth = self._depth + (event.PHASE < self.phase)
            if depth > MAX_MICROSTEPS:
                raise RunError(f"the work at t = {t_ns} ns did not settle in {MAX_MICROSTEPS} "
                               f"micro-steps (the last: {event!r})")
        if self._within is not None:
            self._check_within(event)
        self._scheduled += 1
        seq = next(self._seq)
        if depth:
            self._depth_of[seq] = depth
        heapq.heappush(self._queue, (t_ns, event.PHASE, seq, event))

    def _check_within(self, event: Event) -> None:
        """Under parallel release, work may only make events within its own footprint: what
        runs beside it was chosen for not conflicting with that footprint, so an event beyond
        it could reach an agent that has already run past its instant."""
        fp, within = self._footprint(event), self._within   # type: ignore[misc]
        if fp is within:   # (an agent's next event, made by its own work: the usual case)
            return
        if not (fp.writes <= within.writes and fp.reads <= within.reads | within.writes):
            raise RunError(f"{event!r} (writes {sorted(fp.writes)}, reads {sorted(fp.reads)}) was "
                           f"made by work that writes {sorted(within.writes)} and reads "
                           f"{sorted(within.reads)}: a protocol's footprints must cover what its "
                           f"handlers make")

    def later_instant(self, agent: int, t_ns: int, next_ns: int) -> int:
        """``next_ns``, the next instant agent ``agent`` asked for at ``t_ns``, checked to be later."""
        if next_ns <= t_ns:
            raise RunError(f"agent {agent} asked for t = {next_ns} ns at t = {t_ns} ns; expected "
                           f"a later instant", agent=agent)
        return next_ns

    def command(self, commands: dict[int, bytes | wire.Message], what: str,
                then: Callable[[dict[int, wire.Report]], None], footprint: Footprint) -> None:
        """Send ``commands`` to their agents; ``then(reports)`` (in agent order) once all have
        answered. ``footprint``: what the commands and the events their reports lead to touch
        (its writes hold every commanded agent); while they are in flight, no conflicting
        event is handed over. A command is its encoding or the message itself (encoded here
        for a swarm that takes bytes only)."""
        if not commands:
            then({})
            return
        if not self._objects:
            commands = {i: c if type(c) is bytes else c.encode() for i, c in commands.items()}
        if self.release.waits:
            then(self.swarm.command(commands, what))
            return
        if not footprint.writes.issuperset(commands):   # (a busy agent: the swarm refuses it)
            raise RunError(f"{what}: agents {sorted(set(commands) - footprint.writes)} are "
                           f"commanded outside the footprint of the work")
        jid = next(self._job_ids)
        self._outbox.update(commands)   # sent with the others of this hand-off (`_send`)
        self._outbox_what.append(what)
        self._jobs[jid] = _Job(self.now, self.phase, set(commands), {}, then, footprint, self._depth)
        for i in commands:
            self._job_of[i] = jid

    def _send(self) -> None:
        """Send the commands of the work just handed over, in one submission."""
        if self._outbox:
            whats = self._outbox_what
            what = whats[0] if len(whats) == 1 else f"{', '.join(whats[:3])}{' ...' * (len(whats) > 3)}"
            out, self._outbox, self._outbox_what = self._outbox, {}, []
            self.swarm.submit(out, what)

    def record(self, agent: int, events: Iterable[EventRecord] = (),
               messages: Iterable[MessageRecord] = (), samples: Iterable[Sample] = ()) -> None:
        """Record agent ``agent``'s records (see `Books.add`)."""
        self.books.add(agent, events, messages, samples)

    def record_report(self, agent: int, rep: wire.Report,
                      messages: Iterable[MessageRecord] | None = None) -> None:
        """Record what an agent's report carries: its events, its messages (or ``messages``,
        the links' records of them) and its grid samples, each decoded once (`Books.add_wire`)."""
        self.books.add_wire(agent, rep.events, rep.messages if messages is None else messages,
                            rep.telemetry)

    # ---------------------------------------------------------------- the loop
    def run(self, protocol: Protocol) -> None:
        """Run ``protocol`` from t = 0 until nothing is due before the horizon."""
        protocol.start(self)
        n = len(self.agents)
        check = not self.release.waits
        self._footprint = protocol.footprint
        fresh = True      # whether the queue or the work in flight changed since the last look
        while True:
            groups = None
            if fresh or not self._jobs:
                W: set[int] = set()
                R: set[int] = set()
                for job in self._jobs.values():
                    W |= job.footprint.writes
                    R |= job.footprint.reads
                seq0 = self._scheduled
                groups = self.release.select(self._queue, self.horizon_ns, protocol.footprint, W, R, n)
            if groups:
                self.handoffs += 1
                jobs0 = len(self._jobs)
                for g, fp in groups:
                    self.now, self.phase = g[0][0], _PHASES[g[0][1]]
                    depth_of = self._depth_of
                    self._depth = max(depth_of.pop(it[2], 0) for it in g) if depth_of else 0
                    self._within = fp if check else None
                    protocol.handle(self, self.now, self.phase, [it[3] for it in g])
                    self._within = None
                    self._settle()
                # what was handed over is in flight now, with the footprints that held back the
                # rest: look again only if the handlers made events or some work is done already
                fresh = self._scheduled != seq0 or len(self._jobs) < jobs0 + len(groups)
            elif self._jobs:
                self._collect()
                fresh = True
            else:
                break
            self._send()
            self._advance()
        self._advance()

    def finish(self, command: bytes) -> None:
        """Send ``command`` (the run's end) to every agent, record their last reports, and
        release every record: virtual time has reached the horizon."""
        self.now = max(self.now, self.horizon_ns)
        for i, rep in self.swarm.command(dict.fromkeys(self.agents, command), "Finish").items():
            self.record_report(i, rep)
        self._settle()
        self._released = self.horizon_ns
        self.books.release(self.horizon_ns)

    def _collect(self) -> None:
        done = []
        for i, rep in self.swarm.collect().items():
            jid = self._job_of.pop(i)
            job = self._jobs[jid]
            job.reports[i] = rep
            job.left.discard(i)
            if not job.left:
                done.append(jid)
        for jid in sorted(done):
            job = self._jobs.pop(jid)
            self.now, self.phase = job.t, _PHASES[job.phase]
            self._depth = job.depth
            self._within = job.footprint
            job.then(dict(sorted(job.reports.items())))
            self._within = None
        self._settle()   # once for all the work that came back, whose reports are in

    def _settle(self) -> None:
        self.books.settle()
        if self.books.verdict is not None:
            raise self.books.verdict

    def _advance(self) -> None:
        """Release the records before the earliest work still to do (the one place)."""
        t = self.horizon_ns
        if self._queue and self._queue[0][0] < t:
            t = self._queue[0][0]
        for job in self._jobs.values():
            t = min(t, job.t)
        if t > self._released:
            self._released = t
            self.books.release(t)
            if self._on_time is not None:
                self._on_time(t)
