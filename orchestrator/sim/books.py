"""Everything recorded of a run: typed records in, the log and its tallies out.

`Books.add` takes one agent's typed records (`agent.records`), in the order that agent's reports
carried them (or in which the orchestrator made them for it: a message's fate on its link), and
gives each its place: the log's order breaks ties of log time and channel by (that agent, the
record's index among its records). Grid samples are assembled per instant; a row is complete
once every agent delivered it (p_i needs the neighbours' z there), and then D(t) is computed
and the divergence verdict given, on the caller's thread, so the run acts on it at once and at
the same point whatever the transport.

With ``threaded`` the encoding and writing of records runs on a second thread, in FIFO order
(the log is the same either way): over Zenoh the orchestrator mostly waits for agents.
"""

from __future__ import annotations

import math
import queue
import threading
from typing import Callable, Iterable

import numpy as np

from agent.records import EventRecord, FormationRecord, MessageRecord, Sample, StateRecord
from agent.units import NS

from ..errors import RunDiverged
from ..metrics import formation_spread
from ..log import Recorder
from ..tallies import Tally

Nbrs = dict[int, tuple[tuple[int, float], ...]]

#: A run diverges when D(t) exceeds this many times max(D(0), 1), or is not finite.
DIVERGENCE_FACTOR = 1e4


class Books:
    """The log (``rec``) and the counts (``tally``) of one run of the agents ``nbrs``."""

    def __init__(self, rec: Recorder, tally: Tally, nbrs: Nbrs, record_ns: int,
                 threaded: bool = False) -> None:
        self.rec = rec
        self.tally = tally
        self.nbrs = nbrs
        self.n = len(nbrs)
        self.record_ns = record_ns
        self.pending: dict[int, dict[int, Sample]] = {}
        self.next_row = 0                     # the first grid instant not written yet
        self.index = dict.fromkeys(nbrs, 0)   # records placed for each agent so far
        self.bound: float | None = None       # D beyond which the run has diverged (set at t = 0)
        self.verdict: RunDiverged | None = None
        self._fresh = False                   # samples came since the rows were last looked at
        self._writer = _Writer(threaded)

    def add(self, agent: int, events: Iterable[EventRecord] = (),
            messages: Iterable[MessageRecord] = (), samples: Iterable[Sample] = ()) -> None:
        """Record agent ``agent``'s records; complete rows are written by `settle`."""
        self._add(agent, list(events), list(messages), self._place, samples)

    def add_wire(self, agent: int, events: list, messages: list, samples: list) -> None:
        """`add` of the wire forms an agent reports (``messages`` may be records already);
        with a second thread, its events and messages are decoded there."""
        self._add(agent, events, messages, self._place_wire, [Sample.from_wire(v) for v in samples])

    def _add(self, agent: int, events: list, messages: list, place: Callable,
             samples: Iterable[Sample]) -> None:
        k = self.index[agent]   # each record's place among the agent's, given here, in order
        self.index[agent] = k + len(events) + len(messages)
        if self._writer.threaded:
            self._writer.put(place, agent, k, events, messages)
        else:
            place(agent, k, events, messages)
        for s in samples:
            self.pending.setdefault(s.t_ns, {})[agent] = s
            self._fresh = True

    def _place_wire(self, agent: int, k: int, events: list, messages: list) -> None:
        self._place(agent, k, [EventRecord.from_wire(agent, v) for v in events],
                    [m if type(m) is MessageRecord else MessageRecord.from_wire(m) for m in messages])

    def _place(self, agent: int, k: int, events: list[EventRecord],
               messages: list[MessageRecord]) -> None:
        """Count and write one agent's records, from its ``k``-th on."""
        rec, tally = self.rec, self.tally
        for ev in events:
            tally.event(ev)
            rec.event(ev, (agent, k))
            k += 1
        for m in messages:
            tally.message(m)
            rec.message(m, (agent, k))
            k += 1

    def settle(self) -> None:
        """Write the rows every agent has delivered; the first row beyond the bound (or not
        finite) is the verdict, and no row after it is written."""
        if self.verdict is not None or not self._fresh:
            return
        self._fresh = False
        for g in sorted(self.pending):
            row = self.pending[g]
            if len(row) < self.n:
                break
            del self.pending[g]
            self.next_row = g + self.record_ns
            Z = np.array([row[i].z for i in range(1, self.n + 1)])
            self._writer.put(self._state_rows, g, row, Z)
            D = formation_spread(Z)
            if self.bound is None:
                self.bound = DIVERGENCE_FACTOR * max(D, 1.0) if math.isfinite(D) else 0.0
            if math.isfinite(D):  # JSON holds no NaN or inf: such a D is said in the error
                f = FormationRecord(g, D)
                self._writer.put(self.rec.formation, f)
                self.tally.formation(f)
            if not math.isfinite(D) or D > self.bound:
                self.verdict = RunDiverged(
                    f"the formation diverged: D = {D:.4g} at t = {g / NS:.6g} s "
                    f"(bound {self.bound:.4g} = {DIVERGENCE_FACTOR:g} x max(D(0), 1))", g / NS, D)
                return

    def _state_rows(self, g: int, row: dict[int, Sample], Z: np.ndarray) -> None:
        for i in range(1, self.n + 1):
            s = row[i]
            p = np.zeros(Z.shape[1])
            for j, w in self.nbrs[i]:
                p += w * (Z[j - 1] - Z[i - 1])
            self.rec.state(StateRecord(
                g, i, s.x, s.x_hat, s.z, float(np.linalg.norm(p)),
                float(np.linalg.norm(np.array(s.p_held) - p)), float(np.linalg.norm(s.eps))))

    def release(self, upto_ns: int) -> None:
        """No record before ``upto_ns`` is to come from the agents: write what is held before
        it, and before the first grid row still missing a sample (its records come later)."""
        self._writer.put(self.rec.release, min(upto_ns, self.next_row))

    def drain(self, reraise: bool = True) -> None:
        """Wait until everything handed over is written (and stop the writer thread when
        ``reraise`` is False: the run is over); a writer's failure is raised here."""
        self._writer.drain(reraise)


class _Writer:
    """Runs the recorder's calls in order: at once, or on a second thread (FIFO)."""

    def __init__(self, threaded: bool) -> None:
        self.threaded = threaded
        self._error: BaseException | None = None
        self._q: queue.SimpleQueue | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._q = queue.SimpleQueue()
            self._idle = threading.Event()
            self._idle.set()
            self._pending = 0
            self._lock = threading.Lock()
            self._thread = threading.Thread(target=self._work, name="books", daemon=True)
            self._thread.start()

    def put(self, fn: Callable, *args) -> None:
        if self._error is not None:
            raise self._error
        if self._q is None:
            fn(*args)
            return
        with self._lock:
            self._pending += 1
            self._idle.clear()
        self._q.put((fn, args))

    def _work(self) -> None:
        assert self._q is not None
        while True:
            item = self._q.get()
            if item is None:
                return
            try:
                if self._error is None:
                    item[0](*item[1])
            except BaseException as exc:  # raised on the run's thread at its next call
                self._error = exc
            with self._lock:
                self._pending -= 1
                if self._pending == 0:
                    self._idle.set()

    def drain(self, reraise: bool = True) -> None:
        if self._q is not None:
            self._idle.wait()
            if not reraise and self._thread is not None and self._thread.is_alive():
                self._q.put(None)
                self._thread.join()
                self._q = None
        if reraise and self._error is not None:
            raise self._error
