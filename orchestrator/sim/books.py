"""Everything recorded of a run: typed records in, the log and its tallies out.

`Books.add` takes one agent's typed records (`agent.records`), in the order that agent's reports
carried them (or in which the orchestrator made them for it: a message's fate on its link), and
gives each its place: the log's order breaks ties of log time and channel by (that agent, the
record's index among its records). Grid samples are assembled per instant; a row is complete
once every agent delivered it (p_i needs the neighbours' z there), and then D(t) is computed
and the divergence verdict given, on the caller's thread, so the run acts on it at once and at
the same point whatever the transport.

The books also watch every agent's events as they come (on the caller's thread, for every
protocol): the Zeno verdict (`ZENO_RUN` inter-event times in a row each below `ZENO_GAP_NS`:
the run stops like a diverged one) and, for the diagnosis of a divergence (`divergence`), the
longest holds and the oldest neighbour values used (the ages at use of the event records).

With ``threaded`` the encoding and writing of records runs on a second thread, in FIFO order
(the log is the same either way): over Zenoh the orchestrator mostly waits for agents.
"""

from __future__ import annotations

import math
import queue
import threading
from collections import deque
from typing import Callable, Iterable

import numpy as np

from agent.records import (EventRecord, FormationRecord, MessageRecord, Sample, event_json,
                           message_json, state_json)
from agent.units import NS

from ..errors import RunDiverged, RunZeno
from ..metrics import formation_spread
from ..log import Recorder
from ..tallies import Tally

Nbrs = dict[int, tuple[tuple[int, float], ...]]

#: A run diverges when D(t) exceeds this many times max(D(0), 1), or is not finite.
DIVERGENCE_FACTOR = 1e4

#: Zeno: an agent whose last ZENO_RUN inter-event times were each shorter than ZENO_GAP_NS
#: (50 events within 50 us, each within 1 us of the one before) stops the run. The paper's runs
#: never come near it (their shortest inter-event time is about 2.5 us, and alone); an agent at
#: consensus (p_i = 0, so T1 (56) = 0) steps by the clock's 1 ns.
ZENO_RUN = 50
ZENO_GAP_NS = 1_000


class _Watch:
    """What the books keep of one agent's events: the Zeno streak and, as running maxima, the
    longest hold and the oldest neighbour value used ((t_ns, value_ns, j) each time the maximum
    grows, so that the maximum up to any instant can be read back)."""

    __slots__ = ("last", "prev", "streak", "first", "holds", "ages", "recent")

    def __init__(self) -> None:
        self.last = -1                  # the instant of the agent's last event
        self.prev = None                # and that event (typed or wire form)
        self.streak = 0                 # inter-event times in a row below the Zeno gap
        self.first: tuple | None = None   # (t_ns, condition, p_norm, details) of the event that
        #                                   asked for the streak's first short gap
        self.holds: list[tuple[int, int, int]] = []
        self.ages: list[tuple[int, int, int]] = []
        self.recent: deque[int] = deque(maxlen=64)   # the last event instants (a hold open at t)


def _max_upto(records: list[tuple[int, int, int]], t_ns: int) -> tuple[int, int, int] | None:
    """The running-maximum record in force at ``t_ns`` (the last one at or before it)."""
    best = None
    for r in records:
        if r[0] > t_ns:
            break
        best = r
    return best


def _first_over(records: list[tuple[int, int, int]], bound_ns: float, t_ns: int) -> tuple | None:
    """The first running-maximum record above ``bound_ns`` at or before ``t_ns``."""
    for r in records:
        if r[0] > t_ns:
            return None
        if r[1] > bound_ns:
            return r
    return None


def zeno_reason(condition: str, p_norm: float, details: dict) -> str:
    """Why a rule asked for instants this close, from the event that started the streak."""
    T1, T2 = details.get("T1"), details.get("T2")
    if isinstance(T1, (int, float)) and T1 >= 0:
        which = "T1 (56)"
        dt = T1
        if isinstance(T2, (int, float)) and 0 <= T2 < T1:
            which, dt = "T2 (59)", T2
        at = "p_i = 0" if p_norm < 1e-12 else f"||p_i|| = {p_norm:.3g}"
        return (f"{at} gives {which} = {dt:.3g} s (T1 and T2 are proportional to ||p_i||: an agent "
                f"at consensus asks for its next instant at once, and only the clock's 1 ns "
                f"step advances it)")
    return f"its rule fired under condition {condition!r} at ||p_i|| = {p_norm:.3g}"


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
        self._released = -1                   # the last instant released up to
        self.index = dict.fromkeys(nbrs, 0)   # records placed for each agent so far
        self.bound: float | None = None       # D beyond which the run has diverged (set at t = 0)
        self.verdict: RunDiverged | RunZeno | None = None
        self._fresh = False                   # samples came since the rows were last looked at
        self.zeno_gap_ns = ZENO_GAP_NS        # lower with a rule's min_interval below it
        self._watch = {i: _Watch() for i in nbrs}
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
        if events:
            self._observe(agent, events)
        if self._writer.threaded:
            self._writer.put(place, agent, k, events, messages)
        else:
            place(agent, k, events, messages)
        for s in samples:
            self.pending.setdefault(s.t_ns, {})[agent] = s
            self._fresh = True

    def _observe(self, agent: int, events: list) -> None:
        """Watch an agent's events (typed or wire form): Zeno streak, holds, ages at use."""
        w = self._watch.get(agent)
        if w is None:
            w = self._watch[agent] = _Watch()
        for ev in events:
            if type(ev) is EventRecord:
                t, ages = ev.t_ns, ev.ages_ns
            else:   # wire: [t_ns, condition, p_norm, e_norm, eps_norm, next_ns, details(, t_k, ages)]
                t, ages = ev[0], (ev[8] if len(ev) > 8 else ())
            if w.last >= 0:
                gap = t - w.last
                if not w.holds or gap > w.holds[-1][1]:
                    w.holds.append((t, gap, -1))
                if gap < self.zeno_gap_ns:
                    if w.streak == 0:
                        w.first = _fields(w.prev)
                    w.streak += 1
                    if w.streak >= ZENO_RUN and self.verdict is None:
                        self.verdict = self._zeno(agent, w, t)
                else:
                    w.streak = 0
            w.last = t
            w.prev = ev
            w.recent.append(t)
            for j, age in ages:
                if age >= 0 and (not w.ages or age > w.ages[-1][1]):
                    w.ages.append((t, age, j))

    def _zeno(self, agent: int, w: _Watch, t: int) -> RunZeno:
        t0, cond, p_norm, details = w.first   # type: ignore[misc]
        reason = zeno_reason(cond, p_norm, details)
        span = (t - t0) / NS
        return RunZeno(
            f"Zeno behaviour: agent {agent} fired {w.streak + 1} events within {span:.3g} s, each "
            f"less than {self.zeno_gap_ns / NS:.3g} s after the one before, up to t = {t / NS:.9g} s: "
            f"{reason}; set [rule] min_interval to regularise it", agent, t / NS, reason,
            w.streak + 1, span)

    def divergence(self, t: float, h_max: float, tau_star: float,
                   delay_s: float = 0.0) -> dict:
        """Why the run diverged at ``t`` (s), against the certificate's ``h_max`` and
        ``tau_star`` (s) and the network's largest nominal one-way delay ``delay_s``.

        ``cause``: ``"delay"`` (a link's delay is at least tau*), ``"stale"`` (the rule used a
        neighbour value older than tau*: it ran open loop on held values), ``"hold"`` (an agent
        held its control longer than h_max between events) or ``"within"`` (every delay, age
        and hold stayed below the bounds: the triggering rule itself let the error grow).
        ``max_age_s`` is the largest age at use (for ``hold``: the longest hold) up to ``t``;
        ``bound_s`` the bound it is compared with; ``agent`` and ``t`` where it first exceeded
        the bound (or where the maximum was measured); ``text`` one line that says it.
        """
        T = int(round(t * NS))
        ages = [(r, i) for i, w in sorted(self._watch.items()) if (r := _max_upto(w.ages, T))]
        holds = [(r, i) for i, w in sorted(self._watch.items()) if (r := _max_upto(w.holds, T))]
        for i, w in sorted(self._watch.items()):   # the holds still open at t
            before = [u for u in w.recent if u <= T]
            if before:
                holds.append(((T, T - before[-1], -1), i))
        max_age = max(ages, key=lambda x: x[0][1]) if ages else None
        max_hold = max(holds, key=lambda x: x[0][1]) if holds else None
        age_s = max_age[0][1] / NS if max_age else None
        hold_s = max_hold[0][1] / NS if max_hold else None

        def first_over(kind: str, bound: float) -> tuple | None:
            best = None
            for i, w in sorted(self._watch.items()):
                r = _first_over(getattr(w, kind), bound * NS, T)
                if r is not None and (best is None or r[0] < best[0][0]):
                    best = (r, i)
            return best

        ms = lambda x: "n/a" if x is None or not math.isfinite(x) else f"{x * 1e3:.4g} ms"  # noqa: E731
        out: dict = {"h_max_s": h_max if math.isfinite(h_max) else None,
                     "tau_star_s": tau_star if math.isfinite(tau_star) else None,
                     "max_hold_s": hold_s}
        if delay_s > 0 and delay_s >= tau_star:
            out.update(cause="delay", max_age_s=age_s, bound_s=tau_star, agent=None, t=None,
                       text=f"delay: the network's one-way delay {ms(delay_s)} is at least the "
                            f"loop's delay margin tau* = {ms(tau_star)}: the timing is beyond "
                            f"what the loop tolerates, whatever the rule")
            return out
        if age_s is not None and age_s > tau_star:
            (r, i) = first_over("ages", tau_star) or max_age
            out.update(cause="stale", max_age_s=age_s, bound_s=tau_star, agent=i, t=r[0] / NS,
                       text=f"stale: agent {i} used agent {r[2]}'s value {ms(r[1] / NS)} old at "
                            f"t = {r[0] / NS:.6g} s (the oldest used: {ms(age_s)}), older than "
                            f"the loop's delay margin tau* = {ms(tau_star)}: the rule ran open "
                            f"loop on held values (a missing reply, held), beyond what the loop "
                            f"tolerates; its delays alone were within the bound")
            return out
        if hold_s is not None and hold_s > h_max:
            (r, i) = first_over("holds", h_max) or max_hold
            out.update(cause="hold", max_age_s=hold_s, bound_s=h_max, agent=i, t=r[0] / NS,
                       text=f"hold: agent {i} held its control {ms(r[1] / NS)} between events "
                            f"up to t = {r[0] / NS:.6g} s (the longest: {ms(hold_s)}), longer "
                            f"than the loop's hold bound h_max = {ms(h_max)}")
            return out
        where = max_age or max_hold
        out.update(cause="within", max_age_s=age_s, bound_s=tau_star if age_s is not None else h_max,
                   agent=where[1] if where else None, t=where[0][0] / NS if where else None,
                   text=f"within: every value used was younger than tau* = {ms(tau_star)} (the "
                        f"oldest: {ms(age_s)}) and every hold shorter than h_max = {ms(h_max)} "
                        f"(the longest: {ms(hold_s)}): the loop was within its bounds; the "
                        f"triggering rule's own timing let the error grow")
        return out

    def _place_wire(self, agent: int, k: int, events: list, messages: list) -> None:
        """`_place` of wire forms: an event or message without a network (the hot path) is
        counted and written from its wire form, its log bytes formatted once; others typed."""
        rec, tally = self.rec, self.tally
        for v in events:
            if len(v) == 7:   # [t_ns, condition, p_norm, e_norm, eps_norm, next_ns, details]
                tally.event_sample(agent, v[0], v[1])
                rec.event_data(agent, v[0], event_json(agent, v), k)
            else:
                ev = EventRecord.from_wire(agent, v)
                tally.event(ev)
                rec.event(ev, (agent, k))
            k += 1
        for m in messages:
            if type(m) is list and len(m) == 5:   # [t_ns, sender, receiver, kind, nbytes]
                tally.message_sent(m[1], m[2], m[3], m[4])
                rec.message_data(m[1], m[0], message_json(m), agent, k)
            else:
                m = m if type(m) is MessageRecord else MessageRecord.from_wire(m)
                tally.message(m)
                rec.message(m, (agent, k))
            k += 1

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
        # norms as np.linalg.norm computes a vector's (the square root of its dot product)
        for i in range(1, self.n + 1):
            s = row[i]
            p = np.zeros(Z.shape[1])
            for j, w in self.nbrs[i]:
                p += w * (Z[j - 1] - Z[i - 1])
            e = np.array(s.p_held) - p
            eps = np.array(s.eps, dtype=float)
            self.rec.state_data(i, g, state_json(
                g, i, s.x, s.x_hat, s.z, math.sqrt(p.dot(p)), math.sqrt(e.dot(e)),
                math.sqrt(eps.dot(eps))))

    def release(self, upto_ns: int) -> None:
        """No record before ``upto_ns`` is to come from the agents: write what is held before
        it, and before the first grid row still missing a sample (its records come later)."""
        upto = min(upto_ns, self.next_row)
        if upto == self._released:   # nothing before it has come since (the contract above)
            return
        self._released = upto
        self._writer.put(self.rec.release, upto)

    def drain(self, reraise: bool = True) -> None:
        """Wait until everything handed over is written (and stop the writer thread when
        ``reraise`` is False: the run is over); a writer's failure is raised here."""
        self._writer.drain(reraise)


def _fields(ev) -> tuple:
    """(t_ns, condition, p_norm, details) of an event, typed or in its wire form."""
    if type(ev) is EventRecord:
        return ev.t_ns, ev.condition, ev.p_norm, ev.details
    return ev[0], ev[1], ev[2], ev[6] if len(ev) > 6 else {}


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
