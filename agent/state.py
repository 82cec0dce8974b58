"""Agent i's state between its events and how it propagates, independent of its rule.

Between its own events the agent's trajectory is a function of the segment start (t_k, x~, E,
p_i(t_k)) and t alone (see `agent.dynamics`): a neighbour's query reads it and never changes it.
`AgentState` holds that segment, answers the neighbours' state queries from it, takes the grid
samples of the telemetry, starts a new segment at an event, and buffers the records of the
agent's next report. The command handlers that decide when events happen are `agent.core`'s.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import triggering as trg
from . import wire
from .config import AgentConfig
from .dynamics import Propagator
from .errors import WireError
from .formation import Formation
from .records import event_wire, sample_wire

__all__ = ["AgentState", "Sampled", "Segment"]


class Sampled(NamedTuple):
    """An event's sample, before its record is complete (a scheduled rule's next instant)."""

    t_ns: int
    condition: str
    p_norm: float
    e_norm: float
    eps_norm: float


class Segment(NamedTuple):
    """Agent i between two of its events: held since ``t0_ns``; replaced whole, never mutated
    (a named tuple: made once per event, at a third of a frozen dataclass's cost)."""

    t0_ns: int
    xt0: np.ndarray          # x~ = x - h at t0
    E0: np.ndarray           # E = x - x_hat at t0
    p_held: np.ndarray       # p_i(t_k), the p in the control law (4)
    p_before: np.ndarray     # the p held before t0 (what a same-instant sample query reports)
    u_c: np.ndarray          # alpha K p_i(t_k)
    eps_k: np.ndarray        # eps_i(t_k), for the stale reading of (14)
    s0: np.ndarray           # [x~; u_c; E] at t0, the state `Propagator.transition` maps


class AgentState:
    """Agent ``cfg.agent_id``'s segment, what it tells its neighbours, and its buffered records;
    ``mode``: its rule's mode ("scheduled", "monitored" or "predictive")."""

    def __init__(self, cfg: AgentConfig, mode: str) -> None:
        self.cfg = cfg
        self.id = cfg.agent_id
        self.run = cfg.run
        self.mode = mode
        self.prop = Propagator(cfg.A, cfg.B, cfg.C, cfg.G, cache_size=16384)
        self.prop.transition(1)  # imports scipy's expm now, not inside the first neighbour query
        self.formation = Formation.shared(cfg.formation, cfg.n_agents)
        self._h = self.formation.h
        self.neighbour_ids = tuple(j for j, _ in cfg.neighbours)
        self.weights = dict(cfg.neighbours)
        n, m = cfg.n, cfg.B.shape[1]
        self.n, self.q = n, cfg.C.shape[0]
        self._C, self._K = cfg.C, cfg.K
        h0 = self.h(self.id, 0)
        zeros = np.zeros(n)
        self.seg = self._segment(0, cfg.x0 - h0, cfg.x0 - cfg.xhat0, zeros, zeros, np.zeros(m),
                                 cfg.C @ (cfg.x0 - cfg.xhat0))
        self.started = False            # the initial sample at t = 0 has been taken
        self.next_ns = 0
        self.next_grid_ns = 0
        # what the next report holds: the wire forms of `EventRecord`s, `MessageRecord`s and `Sample`s
        self.events: list[list] = []
        self.messages: list[list] = []
        self.telemetry: list[list] = []

    # ----------------------------------------------------------------- segment and propagation
    def _segment(self, t0_ns: int, xt0: np.ndarray, E0: np.ndarray, p_held: np.ndarray,
                 p_before: np.ndarray, u_c: np.ndarray, eps_k: np.ndarray) -> Segment:
        """The segment starting at ``t0_ns`` from these values, with its stacked state s0."""
        p_held.flags.writeable = False   # neighbours in this process read it as it is (answer_arrays)
        return Segment(t0_ns, xt0, E0, p_held, p_before, u_c, eps_k, self.prop.stack(xt0, E0, u_c))

    def h(self, i: int, t_ns: int) -> np.ndarray:
        """h_i(t) from the formation expressions (read-only: shared by the agents of a process)."""
        return self._h(i, t_ns)

    def state_at(self, t_ns: int, seg: Segment | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(x~, E) at ``t_ns`` in segment ``seg`` (default: the current one)."""
        seg = seg or self.seg
        if t_ns < seg.t0_ns:
            raise WireError(f"agent {self.id}: state at t = {t_ns} ns requested, but its segment "
                            f"starts at {seg.t0_ns} ns (stale virtual time)")
        return self.prop.propagate_stacked(seg.s0, t_ns - seg.t0_ns)

    def _observed(self, t_ns: int, seg: Segment | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, x_hat, z, E) at t: x = x~ + h, x_hat = x - E, z = x_hat - h."""
        xt, E = self.state_at(t_ns, seg)
        h = self._h(self.id, t_ns)
        x = xt + h
        x_hat = x - E
        return x, x_hat, x_hat - h, E

    def _own(self, t_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x~, E, x_hat, z) of this agent at t; z = x_hat - h, as a neighbour computes it."""
        xt, E = self.state_at(t_ns)
        h = self._h(self.id, t_ns)
        x_hat = (xt + h) - E
        return xt, E, x_hat, x_hat - h

    # ----------------------------------------------------------------- serving neighbours
    def serve(self, payload: bytes, at_ns: int | None = None) -> bytes:
        """Answer a neighbour's encoded `StateQuery` with the encoded reply (see `answer`)."""
        return self.answer(wire.decode(payload, wire.StateQuery, run=self.run), at_ns).encode()

    def answer(self, q: wire.StateQuery, at_ns: int | None = None) -> wire.StateReply:
        """Answer a neighbour's `StateQuery` (under a network: as it arrives at ``at_ns``).
        Reads the current segment once (thread-safe)."""
        return self.answer_arrays(q, at_ns)[0]

    def answer_arrays(self, q: wire.StateQuery, at_ns: int | None = None
                      ) -> tuple[wire.StateReply, np.ndarray | None, np.ndarray | None, np.ndarray]:
        """`answer`, with the arrays its lists were made of: (reply, x_hat, eps, p), x_hat and
        eps None in the schedule phase. In one process the querier takes the arrays (equal to
        ``np.array`` of the lists, to the bit) instead of converting the lists back; they are
        read-only to it (p is this agent's own, shared)."""
        t_ns = q.t_ns
        if at_ns is not None:
            if at_ns < t_ns:
                raise WireError(f"agent {self.id}: a query sent at {t_ns} ns arriving at {at_ns} ns")
            t_ns = at_ns
        if q.target != self.id:
            raise WireError(f"agent {self.id} got a query for agent {q.target}")
        if q.sender not in self.weights:
            raise WireError(f"agent {self.id} got a query from agent {q.sender}, not a neighbour")
        seg = self.seg
        if q.phase == wire.PHASE_SCHEDULE:
            p = seg.p_held
            return wire.StateReply(self.run, t_ns, self.id, [], [], p.tolist()), None, None, p
        if q.phase != wire.PHASE_SAMPLE:
            raise WireError(f"unknown query phase {q.phase}")
        xt, E = self.state_at(t_ns, seg)
        x_hat = (xt + self._h(self.id, t_ns)) - E
        eps = self._C.dot(E)
        p = seg.p_before if seg.t0_ns == t_ns and self.started else seg.p_held
        return (wire.StateReply(self.run, t_ns, self.id, x_hat.tolist(), eps.tolist(), p.tolist()),
                x_hat, eps, p)

    # ----------------------------------------------------------------- telemetry
    def _telemetry_until(self, t_ns: int, inclusive: bool = False) -> None:
        """Grid samples in [next_grid, t) (or up to t inclusive) from the current segment."""
        rec = self.cfg.record_ns
        seg = self.seg
        while self.next_grid_ns < t_ns or (inclusive and self.next_grid_ns == t_ns):
            g = self.next_grid_ns
            if g > self.cfg.horizon_ns:
                break
            x, x_hat, z, E = self._observed(g, seg)
            self.telemetry.append(sample_wire(g, x.tolist(), x_hat.tolist(), z.tolist(),
                                              seg.p_held.tolist(), self._C.dot(E).tolist()))
            self.next_grid_ns = g + rec

    # ----------------------------------------------------------------- resampling at an event
    def _resample(self, t_ns: int, xt: np.ndarray, E: np.ndarray, p: np.ndarray, eps: np.ndarray,
                  condition: str) -> Sampled:
        """Start a new segment at t with p_i(t_k) = p; return its sample (what its event record
        holds before the rule adds its details)."""
        old = self.seg
        norm_e = trg.norm(old.p_held - p)
        self.seg = self._segment(t_ns, xt, E, p, old.p_held, self.cfg.alpha * self._K.dot(p), eps)
        self.started = True
        return Sampled(t_ns, condition, trg.norm(p), norm_e, trg.norm(eps))

    @staticmethod
    def _event(s: Sampled, next_ns: int = -1, details: dict | None = None,
               t_sample_ns: int = -1, ages_ns: tuple = ()) -> list:
        """The record (wire form) of the event sampled as ``s``."""
        return event_wire(s.t_ns, s.condition, s.p_norm, s.e_norm, s.eps_norm, next_ns, details,
                          t_sample_ns, ages_ns)

    def _z_of(self, j: int, t_ns: int, x_hat_j: list) -> np.ndarray:
        """z_j = x_hat_j - h_j at t, from the x_hat_j agent j sent."""
        return np.array(x_hat_j) - self._h(j, t_ns)

    # ----------------------------------------------------------------- reports
    def finish(self, t_ns: int) -> None:
        """The grid samples up to the end of the run at ``t_ns``, inclusive."""
        self._telemetry_until(t_ns, inclusive=True)

    def take_report(self, error: str | None = None, culprit: int = -1) -> wire.Report:
        """The buffered records as a `wire.Report` (then cleared); ``error`` and the agent at
        fault (``culprit``, -1: this one) when the command failed."""
        rep = wire.Report(run=self.run, agent=self.id, error=error, culprit=culprit,
                          next_ns=self.next_ns if self.mode != "monitored" else -1,
                          events=self.events, messages=self.messages, telemetry=self.telemetry)
        self.events, self.messages, self.telemetry = [], [], []
        return rep
