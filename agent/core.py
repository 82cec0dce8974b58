"""One agent's behaviour, independent of the transport: its rule's events, command by command.

`AgentCore` is driven by decoded orchestrator commands and talks to its neighbours through a
`Net` (Zenoh queries and publications in a process, direct calls in-process). Both transports run
this very code, so their events are identical to the nanosecond. Its state between events, how
that propagates, what its neighbours read of it and the buffered report are `agent.state`'s;
here are the command handlers of the scheduled rules (grant, schedule; under a network fetch,
apply), the predictive rules (push, control and plan steps) and the monitored rules (checks).

A `Net` hands over message objects: over Zenoh it encodes what it sends and decodes (validates)
what it receives; in-process it passes the objects themselves, and the sizes of their encodings
for the records. Either way the core checks each message against what it asked for.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Protocol

import numpy as np

from . import triggering as trg
from . import wire
from .config import AgentConfig
from .errors import AgentError, NeighbourError, WireError
from .records import (COND_INIT, KIND_PUBLICATION, KIND_PUSH, KIND_QUERY, KIND_REPLY,
                      finite_or_minus_one, message_wire)
from .rules import CheckContext, EventContext, get_rule
from .state import AgentState, Sampled


class Answer(NamedTuple):
    """A neighbour's answer to one state query: its reply (decoded and validated when it came
    over the network) and the sizes of the query and reply payloads; ``arrays``: in one process,
    the reply's (x_hat, eps, p) as the arrays they were made of (x_hat and eps None in the
    schedule phase; None: the core converts the lists)."""

    reply: wire.StateReply
    query_nbytes: int
    reply_nbytes: int
    arrays: tuple | None = None


class Net(Protocol):
    """The agent's view of its neighbours."""

    def query(self, queries: dict[int, wire.StateQuery],
              meanwhile: Callable[[], None] | None = None, at_ns: int | None = None) -> dict[int, Answer]:
        """Send one query to each target j and return every answer, keyed by j. ``meanwhile``
        runs once the queries are on their way, before the replies are awaited: the agent's own
        work overlaps the neighbours' (it must not touch what a neighbour's query reads).
        ``at_ns``: under a network, the instant the queries arrive (the network's envelope,
        beside the payload); the targets answer with their state then."""

    def publish(self, t_ns: int, msg: wire.Estimate) -> None:
        """Publish ``msg`` (the estimate of check ``t_ns``) to all neighbours (monitored rules)."""

    def collect(self, t_ns: int, senders: tuple[int, ...],
                times: tuple[int, ...] | None = None) -> dict[int, wire.Estimate]:
        """The publications of ``senders`` for check ``t_ns`` (under a network: sender k's of
        check ``times[k]``, which may be used again), waiting for them if need be."""

    def push(self, seq: int, msg: wire.Push) -> None:
        """Predictive rules: publish this agent's push number ``seq`` to its neighbours."""

    def collect_pushes(self, wants: list[tuple[int, int]]) -> dict[tuple[int, int], wire.Push]:
        """Predictive rules: the pushes ``(sender, number)`` of ``wants``, waiting if need be."""


def fetch_rounds(targets: list[int], sent: list[int]) -> list[dict[int, int]]:
    """The rounds of queries of a `wire.Fetch`, each ``{target: sent at}`` with every target at
    most once: a target twice (a query and its re-send arriving together) takes two rounds."""
    rounds = []
    todo = list(zip(targets, sent))
    while todo:
        once: dict[int, int] = {}
        rest = []
        for j, s in todo:
            (rest.append((j, s)) if j in once else once.__setitem__(j, s))
        todo = rest
        rounds.append(once)
    return rounds


class AgentCore(AgentState):
    """Agent ``cfg.agent_id``: runs its events as the orchestrator's commands say, on the state
    and propagation of `AgentState` (which also answers its neighbours and buffers its report)."""

    def __init__(self, cfg: AgentConfig) -> None:
        rule = get_rule(cfg.rule)(cfg)
        super().__init__(cfg, rule.mode)
        self.rule = rule
        self.pending_condition = COND_INIT
        self._pending_event: Sampled | None = None   # sampled, next instant not yet known
        self._phase1: dict[int, tuple] = {}   # j -> (x_hat_j, eps_j, p_j) sampled at the event
        self._check: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._replies: dict[int, dict[int, wire.StateReply]] = {}   # under a network: j -> answered at -> reply
        if self.mode == "predictive":   # what this agent holds of its neighbours, and they of it
            from .rules.predict import Held

            zeros, m = np.zeros(self.n), cfg.B.shape[1]
            self.held: dict[int, Held] = {}
            self.pushed = Held(0, zeros, np.zeros(m), 0.0)
            self.push_seq = 0
            self.controlled_ns = -1     # the instant of the last control event

    # ----------------------------------------------------------------- scheduled rules
    def _check_reply(self, j: int, t_ns: int, r: wire.StateReply, sample: bool) -> wire.StateReply:
        """``r`` if it is agent j's finite reply for ``t_ns`` with vectors of this agent's sizes."""
        if not math.isfinite(sum(r.x_hat) + sum(r.eps) + sum(r.p)):  # else all are finite
            wire.check_finite(r)
        if r.sender != j or r.t_ns != t_ns:
            raise WireError(f"agent {self.id}: reply from agent {r.sender} for t = {r.t_ns} ns; "
                            f"expected agent {j} at {t_ns} ns")
        n = self.n
        if len(r.p) != n or (sample and (len(r.x_hat) != n or len(r.eps) != self.q)):
            raise WireError(f"agent {self.id}: reply from agent {j} has vectors of the wrong size")
        return r

    def _query(self, t_ns: int, targets: tuple[int, ...], phase: int, net: Net,
               meanwhile: Callable[[], None] | None = None) -> dict[int, tuple]:
        """Query ``targets`` at ``t_ns`` in ``phase``; their checked replies as arrays, (x_hat,
        eps, p) (x_hat and eps None in the schedule phase), the messages recorded."""
        run, me = self.run, self.id
        answers = net.query({j: wire.StateQuery(run, t_ns, me, j, phase) for j in targets}, meanwhile)
        out = {}
        messages = self.messages
        sample = phase == wire.PHASE_SAMPLE
        check = self._check_reply
        for j in targets:
            a = answers.get(j)
            if a is None:
                raise NeighbourError(f"agent {me}: no reply from neighbour {j} at t = {t_ns} ns", j)
            r = check(j, t_ns, a.reply, sample)
            arrays = a.arrays
            if arrays is None:
                arrays = ((np.array(r.x_hat), np.array(r.eps), np.array(r.p)) if sample
                          else (None, None, np.array(r.p)))
            out[j] = arrays
            messages.append(message_wire(t_ns, me, j, KIND_QUERY, a.query_nbytes))
            messages.append(message_wire(t_ns, j, me, KIND_REPLY, a.reply_nbytes))
        return out

    def grant(self, t_ns: int, cotriggered: list[int], net: Net) -> None:
        """A scheduled rule's event at t: sample p_i with one query per neighbour, then schedule
        (or wait for `schedule` when neighbours sample at the same instant)."""
        if self.mode != "scheduled":
            raise AgentError(f"agent {self.id}: grant for a {self.mode} rule")
        if t_ns != self.next_ns:
            raise AgentError(f"agent {self.id}: granted t = {t_ns} ns, but its next instant is {self.next_ns} ns")
        own: list = []

        def meanwhile() -> None:  # own state only: the segment neighbours read stays as it is
            self._telemetry_until(t_ns)
            own.append(self._own(t_ns))

        replies = self._query(t_ns, self.neighbour_ids, wire.PHASE_SAMPLE, net, meanwhile)
        xt, E, _, z_i = own[0]
        w, h = self.weights, self._h
        p = trg.combined_measurement(
            z_i, [(w[j], replies[j][0] - h(j, t_ns)) for j in self.neighbour_ids])  # z_j (_z_of)
        eps = self._C.dot(E)
        self._pending_event = self._resample(t_ns, xt, E, p, eps, self.pending_condition)
        self._phase1 = replies
        if not cotriggered:
            self._schedule(t_ns)

    def schedule(self, t_ns: int, cotriggered: list[int], net: Net) -> None:
        """Second phase at a same-instant event: fresh p_j from the neighbours that also sampled."""
        if self._pending_event is None or self._pending_event.t_ns != t_ns:
            raise AgentError(f"agent {self.id}: schedule at t = {t_ns} ns without a sample there")
        bad = [j for j in cotriggered if j not in self.weights]
        if bad:
            raise AgentError(f"agent {self.id}: schedule names non-neighbours {bad}")
        fresh = self._query(t_ns, tuple(sorted(cotriggered)), wire.PHASE_SCHEDULE, net)
        for j, (_, _, p_j) in fresh.items():
            x_hat, eps, _ = self._phase1[j]
            self._phase1[j] = (x_hat, eps, p_j)
        self._schedule(t_ns)

    def _schedule(self, t_ns: int) -> None:
        seg = self.seg
        phase1, w = self._phase1, self.weights
        nbrs = tuple((j, w[j], phase1[j][2], phase1[j][1]) for j in self.neighbour_ids)
        ev = self._pending_event
        assert ev is not None
        ctx = EventContext(self.cfg, t_ns, seg.p_held, seg.eps_k, seg.E0, nbrs,
                           p_norm=ev.p_norm, eps_norm=ev.eps_norm)
        d = self.rule.decide(ctx)
        step = trg.seconds_to_step_ns(d.dt, self.cfg.horizon_ns + 1)
        self.next_ns = t_ns + step
        self.pending_condition = d.condition
        self.events.append(self._event(ev, self.next_ns, finite_or_minus_one(d.details)))
        self._pending_event = None
        self._phase1 = {}

    # ----------------------------------------------------------------- under a network
    def fetch(self, t_ns: int, targets: list[int], sent: list[int], net: Net) -> None:
        """Queries sent at ``sent`` reach ``targets`` at ``t_ns``: ask them and hold the replies
        (the orchestrator decides when, and whether, each reaches this agent)."""
        if self.mode != "scheduled":
            raise AgentError(f"agent {self.id}: fetch for a {self.mode} rule")
        if len(targets) != len(sent) or any(j not in self.weights for j in targets):
            raise AgentError(f"agent {self.id}: fetch of {targets} (sent at {sent}): expected "
                             f"neighbours {list(self.neighbour_ids)}, one send instant each")
        for once in fetch_rounds(targets, sent):
            queries = {j: wire.StateQuery(self.run, s, self.id, j, wire.PHASE_SAMPLE)
                       for j, s in once.items()}
            answers = net.query(queries, None, at_ns=t_ns)
            for j in once:
                a = answers.get(j)
                if a is None:
                    raise NeighbourError(f"agent {self.id}: no reply from neighbour {j} at t = {t_ns} ns", j)
                self._replies.setdefault(j, {})[t_ns] = self._check_reply(j, t_ns, a.reply, True)
                self.messages.append(message_wire(t_ns, j, self.id, KIND_REPLY, a.reply_nbytes))

    def apply(self, t_ns: int, t_sample_ns: int, use: list[int]) -> None:
        """The event asked at ``t_sample_ns`` applies at ``t_ns`` with the replies ``use`` names
        (a neighbour never heard from counts as agreeing: no term in p_i, zero p_j and eps_j)."""
        if self.mode != "scheduled":
            raise AgentError(f"agent {self.id}: apply for a {self.mode} rule")
        if t_sample_ns != self.next_ns or t_ns < t_sample_ns:
            raise AgentError(f"agent {self.id}: apply at {t_ns} ns of the event asked at "
                             f"{t_sample_ns} ns; its next instant is {self.next_ns} ns")
        if len(use) != len(self.neighbour_ids):
            raise AgentError(f"agent {self.id}: apply names {len(use)} replies; expected "
                             f"{len(self.neighbour_ids)}")
        self._telemetry_until(t_ns)
        xt, E, _, z_i = self._own(t_ns)
        n, q = self.cfg.n, self.cfg.C.shape[0]
        terms, nbrs, ages = [], [], []
        for j, s in zip(self.neighbour_ids, use):
            w = self.weights[j]
            if s < 0:
                nbrs.append((j, w, np.zeros(n), np.zeros(q)))
                ages.append((j, -1))
                continue
            held = self._replies.get(j, {})
            r = held.get(s)
            if r is None or s > t_ns:
                raise AgentError(f"agent {self.id}: apply at {t_ns} ns uses neighbour {j}'s reply "
                                 f"of {s} ns, which it does not hold")
            for old in [a for a in held if a < s]:   # never used again: replies used are newer
                del held[old]
            p_j, eps_j = np.array(r.p), np.array(r.eps)
            # the rule's z_j at t from the reply of s (default: as answered)
            z_j = self.rule.neighbour_z(j, s, t_ns, self._z_of(j, s, r.x_hat), p_j, eps_j, t_sample_ns)
            if z_j is not None:   # None: the rule leaves this reply out of p_i
                terms.append((w, z_j))
            nbrs.append((j, w, p_j, eps_j))
            ages.append((j, t_ns - s))
        p = trg.combined_measurement(z_i, terms)
        eps = self._C.dot(E)
        ev = self._resample(t_ns, xt, E, p, eps, self.pending_condition)
        seg = self.seg
        d = self.rule.decide(EventContext(self.cfg, t_ns, seg.p_held, seg.eps_k, seg.E0, tuple(nbrs),
                                          t_sample_ns, tuple(a for _, a in ages),
                                          p_norm=ev.p_norm, eps_norm=ev.eps_norm))
        self.next_ns = t_ns + trg.seconds_to_step_ns(d.dt, self.cfg.horizon_ns + 1)
        self.pending_condition = d.condition
        self.events.append(self._event(ev, self.next_ns, finite_or_minus_one(d.details),
                                       t_sample_ns, tuple(ages)))

    # ----------------------------------------------------------------- predictive rules
    def _state(self):
        from .rules.predict import Own, PredictState

        seg = self.seg
        return PredictState(Own(seg.t0_ns, seg.s0, seg.p_held, seg.eps_k), self.pushed,
                            tuple((self.weights[j], self.held.get(j)) for j in self.neighbour_ids))

    def _push(self, t_ns: int, net: Net) -> None:
        from .rules.predict import Held

        if self.mode != "predictive":
            raise AgentError(f"agent {self.id}: push for a {self.mode} rule")
        z = self.rule.own_z(t_ns, self._state())
        seg = self.seg
        p_norm = trg.norm(seg.p_held)
        msg = wire.Push(self.run, t_ns, self.id, self.push_seq, z.tolist(), seg.u_c.tolist(), p_norm)
        net.push(self.push_seq, msg)
        self.push_seq += 1
        self.pushed = Held(t_ns, z, seg.u_c, p_norm)
        nbytes = wire.encoded_size(msg)
        for j in self.neighbour_ids:
            self.messages.append(message_wire(t_ns, self.id, j, KIND_PUSH, nbytes))

    def push_step(self, t_ns: int, senders: list[int], seqs: list[int], net: Net) -> None:
        """At ``t_ns``: take the pushes that arrive now, then push if the push condition holds
        (a silence push included)."""
        from .rules.predict import Held

        if self.mode != "predictive":
            raise AgentError(f"agent {self.id}: push step for a {self.mode} rule")
        if len(senders) != len(seqs) or any(j not in self.weights for j in senders):
            raise AgentError(f"agent {self.id}: pushes of {senders}; expected neighbours "
                             f"{list(self.neighbour_ids)}, one number each")
        if t_ns < self.seg.t0_ns:
            raise AgentError(f"agent {self.id}: push step at {t_ns} ns, before its segment "
                             f"({self.seg.t0_ns} ns)")
        if senders:
            wants = list(zip(senders, seqs))
            got = net.collect_pushes(wants)
            for j, seq in sorted(wants, key=lambda w: w[1]):   # a sender's pushes in its order
                m = got[j, seq]
                wire.check_finite(m)
                n, mm = self.cfg.n, self.cfg.B.shape[1]
                if m.sender != j or m.seq != seq or m.t_ns > t_ns or len(m.z) != n or len(m.u_c) != mm:
                    raise WireError(f"agent {self.id}: push {m.seq} of agent {m.sender} at "
                                    f"{m.t_ns} ns; expected push {seq} of agent {j}, by {t_ns} ns")
                old = self.held.get(j)
                if old is None or m.t_ns >= old.s_ns:   # an older push arriving late is ignored
                    self.held[j] = Held(m.t_ns, np.array(m.z), np.array(m.u_c), m.p_norm)
        if not self.started:
            if t_ns != 0:
                raise AgentError(f"agent {self.id}: first push step at {t_ns} ns; expected 0")
            if not senders:  # every agent tells its initial state first
                self._push(t_ns, net)
            return
        f = self.rule.fires(t_ns, self._state())
        if (f.push or f.silence) and self.pushed.s_ns != t_ns:
            self._push(t_ns, net)

    def control_step(self, t_ns: int, net: Net) -> None:
        """At ``t_ns``: a control event when (13) holds on p~ or (14) on eps (the initial sample
        at t = 0 in any case), with a push when the rule pushes on control."""
        if self.mode != "predictive":
            raise AgentError(f"agent {self.id}: control step for a {self.mode} rule")
        if self.controlled_ns == t_ns:
            return   # one control event per instant: p_i(t_k) = p~_i(t) now
        state = self._state()
        if self.started:
            f = self.rule.fires(t_ns, state)
            if f.control is None:
                return
            condition, details = f.control, f.details
        else:
            condition, details = COND_INIT, {}
        self._telemetry_until(t_ns)
        xt, E, _, _ = self._own(t_ns)
        p = self.rule.p_tilde(t_ns, state)
        ev = self._resample(t_ns, xt, E, p, self._C.dot(E), condition)
        self.controlled_ns = t_ns
        self.events.append(self._event(ev, details=finite_or_minus_one(
            {k: float(v) for k, v in details.items()})))
        if (condition == COND_INIT or self.rule.push_after_control(t_ns, self._state())) and \
                not np.array_equal(self.seg.u_c, self.pushed.u_c):
            self._push(t_ns, net)

    def plan_step(self, t_ns: int) -> None:
        """The next instant at which something holds, from what the agent now holds."""
        if self.mode != "predictive":
            raise AgentError(f"agent {self.id}: plan step for a {self.mode} rule")
        nxt, _ = self.rule.plan(t_ns, self._state())
        if nxt <= t_ns:
            raise AgentError(f"agent {self.id}: planned {nxt} ns at {t_ns} ns; expected a later instant")
        self.next_ns = nxt

    # ----------------------------------------------------------------- monitored rules
    def begin_check(self, t_ns: int) -> wire.Estimate:
        """A monitoring check at t: the estimate x_hat_i(t) to publish to the neighbours."""
        self._telemetry_until(t_ns)
        xt, E, x_hat, z = self._own(t_ns)
        self._check = (t_ns, xt, E, z)
        me = self.id
        msg = wire.Estimate(self.run, t_ns, me, x_hat.tolist())
        nbytes = wire.encoded_size(msg)
        self.messages += [message_wire(t_ns, me, j, KIND_PUBLICATION, nbytes)
                          for j in self.neighbour_ids]
        return msg

    def end_check(self, t_ns: int, received: dict[int, wire.Estimate],
                  times: dict[int, int] | None = None) -> None:
        """Evaluate the rule with the neighbours' estimates (fresh ones; under a network those of
        the instants ``times`` names, a neighbour absent from it never heard from yet: it counts
        as agreeing); resample when it fires."""
        assert self._check is not None and self._check[0] == t_ns
        _, xt, E, z_i = self._check
        zs = []
        n, weights, z_of, check_finite = self.cfg.n, self.weights, self._z_of, wire.check_finite
        for j in self.neighbour_ids:
            s = t_ns if times is None else times.get(j, -1)
            if s < 0:
                continue
            try:
                m = received[j]
            except KeyError:
                raise NeighbourError(f"agent {self.id}: no estimate from neighbour {j} at t = {s} ns",
                                     j) from None
            check_finite(m)
            if m.sender != j or m.t_ns != s or len(m.x_hat) != n:
                raise WireError(f"agent {self.id}: estimate from {m.sender} at {m.t_ns} ns; "
                                f"expected agent {j} at {s} ns with {n} components")
            zs.append((weights[j], z_of(j, s, m.x_hat)))
        p = trg.combined_measurement(z_i, zs)
        eps = self._C.dot(E)
        details = None
        if not self.started:
            sampled = self._resample(t_ns, xt, E, p, eps, COND_INIT)
        else:
            seg = self.seg
            v = self.rule.verdict(CheckContext(self.cfg, t_ns, p, seg.p_held, eps, seg.eps_k))
            if v.condition is None:
                self._check = None
                return
            sampled = self._resample(t_ns, xt, E, p, eps, v.condition)
            details = finite_or_minus_one(v.details)
        if times is not None:  # the age of each value used, only for a check that fired
            ages = tuple((j, t_ns - times[j] if j in times else -1) for j in self.neighbour_ids)
            self.events.append(self._event(sampled, details=details, t_sample_ns=t_ns, ages_ns=ages))
        else:
            self.events.append(self._event(sampled, details=details))
        self._check = None

    def checks(self, t0_ns: int, t1_ns: int) -> range:
        """The monitoring checks of a window: multiples of the period in [t0, t1)."""
        h = self.cfg.monitor_ns
        first = -(-t0_ns // h) * h
        return range(first, min(t1_ns, self.cfg.horizon_ns), h)
