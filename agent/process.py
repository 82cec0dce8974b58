"""The agent as an OS process over Zenoh: ``python -m agent --connect ENDPOINT --run RUN --id I``.

It opens a client session to the router, serves its state through a queryable (a callback, so it
answers neighbours while its own command is running), publishes its estimate for monitored rules,
takes orchestrator commands from a second queryable, and announces itself with a liveliness token
declared last, so that a peer that sees the token can already reach the queryables.
It never reads wall-clock time for the model; timeouts only guard against dead peers.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import sys
import threading
import time
from typing import Callable

from . import keys, wire
from .core import Answer
from .errors import AgentError, NeighbourError, WireError
from .runtime import Runtime
from . import trace

log = logging.getLogger(__name__)


def _setup_logging() -> None:
    """An agent process reports on its stderr (the orchestrator's terminal), once."""
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)

#: How often an idle agent checks that its router is still there (wall clock, never the model).
ROUTER_CHECK_S = 0.5
#: How long an agent at Init waits for its neighbour queriers to match (`ZenohNet.prepare`).
MATCH_S = 5.0


def _matching(status) -> bool:
    """A matching status as a bool: zenoh 1.10 gives a `MatchingStatus` (always truthy), its
    stub says bool."""
    return bool(getattr(status, "matching", status))


def wait_matching(queriers: dict[int, object], limit: float,
                  check: Callable[[], None] | None = None) -> list[int]:
    """Wait up to ``limit`` s until every querier matches a queryable (its matching status),
    told by matching listeners rather than by polling (256 agents polling at once slowed the
    start-up they wait in). ``check()`` runs every 0.1 s meanwhile (it may raise). Returns the
    keys of the queriers that still match nothing."""
    import zenoh

    cond = threading.Condition()
    matched: set[int] = set()

    def on_status(j: int, status) -> None:
        if _matching(status):
            with cond:
                matched.add(j)
                cond.notify_all()

    listeners = []
    try:
        for j, q in queriers.items():
            listeners.append(q.declare_matching_listener(  # type: ignore[attr-defined]
                zenoh.handlers.Callback(lambda st, j=j: on_status(j, st), indirect=False)))
            if _matching(q.matching_status):  # type: ignore[attr-defined]
                with cond:
                    matched.add(j)
        deadline = time.monotonic() + limit
        with cond:
            while not matched >= queriers.keys():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                cond.wait(min(left, 0.1))
                if check is not None:
                    check()
            return sorted(set(queriers) - matched)
    finally:
        for listener in listeners:
            try:
                listener.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closing
                pass


class ZenohNet:
    """`agent.core.Net` over a Zenoh session: one ``get`` per neighbour, issued together.

    Everything received is decoded and validated here (`wire.decode`) before the core sees it;
    what is sent is encoded here."""

    def __init__(self, session, run: str, agent_id: int, timeout: float) -> None:
        import zenoh

        self.session = session
        self.run = run
        self.id = agent_id
        self.timeout = timeout
        self.runtime: Runtime | None = None
        # (t_ns, sender) -> (payload, its message): the payload to tell a different one apart
        self._inbox: dict[tuple[int, int], tuple[bytes, wire.Estimate]] = {}
        self._now = 0                     # the last check collected: older estimates are stale
        self._used: dict[int, int] = {}   # under a network: sender -> newest publication used
        self._pushes: dict[tuple[int, int], tuple[bytes, wire.Push]] = {}   # (seq, sender) -> push (predictive)
        self._conflict: str | None = None
        self._cond = threading.Condition()
        self._publisher = None
        self._subscribers: list = []
        self._queriers: dict[int, object] = {}
        self._zenoh = zenoh

    # -- neighbour queries
    def query(self, queries: dict[int, wire.StateQuery],
              meanwhile: Callable[[], None] | None = None, at_ns: int | None = None) -> dict[int, Answer]:
        trace.mark("q0", self.id)
        env = None if at_ns is None else at_ns.to_bytes(8, "little")
        payloads = {j: q.encode() for j, q in queries.items()}
        pending = {j: self._querier(j).get(payload=p, attachment=env) for j, p in payloads.items()}
        if meanwhile is not None:
            meanwhile()
        out: dict[int, Answer] = {}
        for j, handler in pending.items():
            refusal = None
            answers: list[bytes] = []
            for reply in handler:
                if reply.ok is None:
                    refusal = reply.err.payload.to_bytes().decode(errors="replace")
                else:
                    answers.append(reply.ok.payload.to_bytes())
            trace.mark("qr", self.id, j)
            if len(answers) == 1:  # the usual case: the agent core checks it against its query
                data = answers[0]
                out[j] = Answer(wire.decode(data, wire.StateReply, run=self.run), len(payloads[j]), len(data))
            elif answers:  # a foreign queryable on the same key answers too: keep the valid reply
                self._pick(j, queries[j], len(payloads[j]), answers, out, at_ns)
            if j not in out:
                if refusal is not None:
                    raise NeighbourError(f"agent {self.id}: neighbour {j} refused the query: {refusal}", j)
                raise NeighbourError(f"agent {self.id}: neighbour {j} did not answer its state query "
                                     f"within {self.timeout:.3g} s (dead or hung?)", j)
        return out

    def _querier(self, j: int):
        """The declared querier of neighbour j's state (a `session.get` declares and drops one per
        call), made by `prepare` at Init, or at the first query to j. No consolidation: a reply
        is handed over as it comes."""
        q = self._queriers.get(j)
        if q is None:
            q = self._queriers[j] = self.session.declare_querier(
                keys.key(self.run, j, "state"), timeout=self.timeout,
                consolidation=self._zenoh.ConsolidationMode.NONE)
        return q

    def prepare(self, neighbours: tuple[int, ...], limit: float = MATCH_S) -> None:
        """At Init: declare the querier of every neighbour and wait (up to ``limit`` s) until each
        one matches its neighbour's queryable. A client's querier learns its routes from the
        router's answer to the interest it declares; a query sent before that answer has come
        ends at once with no reply (which read as "did not answer within 7 s" at t = 0). Waiting
        here, before Init is answered, puts that wait in the start-up, not in an event. A
        querier still unmatched after ``limit`` is logged and left: its first query says if
        the neighbour is really not there."""
        waiting = wait_matching({j: self._querier(j) for j in neighbours}, limit)
        if waiting:
            log.warning(f"agent {self.id}: no route yet to the state of neighbours {waiting} "
                        f"after {limit:g} s")

    def _pick(self, j: int, query: wire.StateQuery, query_nbytes: int, answers: list[bytes],
              out: dict[int, Answer], at_ns: int | None = None) -> None:
        t_ns = query.t_ns if at_ns is None else at_ns
        kept: bytes | None = None
        for data in answers:
            try:
                r = wire.decode(data, wire.StateReply, run=self.run)
                if r.sender != j or r.t_ns != t_ns:
                    raise WireError(f"reply from agent {r.sender} at {r.t_ns} ns")
            except WireError as exc:
                log.warning(f"agent {self.id}: dropped a reply on agent {j}'s key: {exc}")
                continue
            if kept is not None and kept != data:
                raise AgentError(f"agent {self.id}: two different valid replies from neighbour {j} "
                                 f"(a foreign session answers on its key)")
            kept = data
            out[j] = Answer(r, query_nbytes, len(data))

    def on_state_query(self, query) -> None:
        trace.mark("s0", self.id)
        with query:
            rt = self.runtime
            try:
                if rt is None or rt.core is None:
                    raise AgentError(f"agent {self.id} is not initialised yet")
                payload = query.payload.to_bytes() if query.payload is not None else b""
                env = query.attachment
                at_ns = None
                if env is not None:
                    raw = env.to_bytes()
                    if len(raw) != 8:
                        raise WireError(f"a query envelope of {len(raw)} bytes; expected 8")
                    at_ns = int.from_bytes(raw, "little")
                query.reply(query.key_expr, rt.core.serve(payload, at_ns))
                trace.mark("s1", self.id)
            except AgentError as exc:
                log.warning(f"agent {self.id}: rejected a state query: {exc}")
                query.reply_err(str(exc).encode())

    # -- monitored rules: publications
    def subscribe(self, neighbours: tuple[int, ...]) -> None:
        zenoh = self._zenoh
        self._publisher = self.session.declare_publisher(
            keys.key(self.run, self.id, "est"), congestion_control=zenoh.CongestionControl.BLOCK,
            express=True)
        for j in neighbours:
            self._subscribers.append(self.session.declare_subscriber(
                keys.key(self.run, j, "est"),
                zenoh.handlers.Callback(lambda s, j=j: self._on_estimate(j, s), indirect=False)))

    def _on_estimate(self, j: int, sample) -> None:
        data = sample.payload.to_bytes()
        try:
            m = wire.decode(data, (wire.Estimate, wire.Push), run=self.run)
            if m.sender != j:
                raise WireError(f"publication on agent {j}'s key claims sender {m.sender}")
        except WireError as exc:
            log.warning(f"agent {self.id}: dropped a publication: {exc}")
            return
        if isinstance(m, wire.Push):
            with self._cond:
                seen = self._pushes.get((m.seq, j))
                if seen is not None and seen[0] != data:
                    self._conflict = f"two different pushes {m.seq} of agent {j}"
                self._pushes[m.seq, j] = (data, m)
                self._cond.notify_all()
            return
        with self._cond:
            key = (m.t_ns, j)
            if m.t_ns < self._now:
                log.warning(f"agent {self.id}: dropped a stale estimate of agent {j} for {m.t_ns} ns")
                return
            if m.t_ns < self._used.get(j, -1):   # under a network: a newer one is in use already
                return
            seen = self._inbox.get(key)
            if seen is not None and seen[0] != data:
                self._conflict = f"two different estimates of agent {j} for t = {m.t_ns} ns"
            self._inbox[key] = (data, m)
            self._cond.notify_all()

    def publish(self, t_ns: int, msg: wire.Estimate) -> None:
        assert self._publisher is not None
        self._publisher.put(msg.encode())

    def collect(self, t_ns: int, senders: tuple[int, ...],
                times: tuple[int, ...] | None = None) -> dict[int, wire.Estimate]:
        want = dict(zip(senders, times)) if times is not None else dict.fromkeys(senders, t_ns)
        with self._cond:
            ok = self._cond.wait_for(
                lambda: self._conflict is not None or all((want[j], j) in self._inbox for j in senders),
                timeout=self.timeout)
            if self._conflict is not None:
                raise AgentError(f"agent {self.id}: {self._conflict} (a foreign publisher on the run's keys)")
            if not ok:
                missing = [j for j in senders if (want[j], j) not in self._inbox]
                raise NeighbourError(f"agent {self.id}: neighbours {missing} published no estimate "
                                     f"for t = {want[missing[0]]} ns within {self.timeout:.3g} s "
                                     f"(dead or hung?)", missing[0])
            if times is None:
                self._now = t_ns
                return {j: self._inbox.pop((t_ns, j))[1] for j in senders}
            # under a network a publication may serve several checks; older ones never again
            for j in senders:
                self._used[j] = want[j]
            for key in [k for k in self._inbox if k[0] < self._used.get(k[1], -1)]:
                del self._inbox[key]
            return {j: self._inbox[want[j], j][1] for j in senders}

    def push(self, seq: int, msg: wire.Push) -> None:
        assert self._publisher is not None
        self._publisher.put(msg.encode())

    def collect_pushes(self, wants: list[tuple[int, int]]) -> dict[tuple[int, int], wire.Push]:
        with self._cond:
            ok = self._cond.wait_for(
                lambda: self._conflict is not None or all((s, j) in self._pushes for j, s in wants),
                timeout=self.timeout)
            if self._conflict is not None:
                raise AgentError(f"agent {self.id}: {self._conflict} (a foreign publisher on the run's keys)")
            if not ok:
                missing = [(j, s) for j, s in wants if (s, j) not in self._pushes]
                raise NeighbourError(f"agent {self.id}: no push {missing[0][1]} of neighbour "
                                     f"{missing[0][0]} within {self.timeout:.3g} s (dead or hung?)",
                                     missing[0][0])
            return {(j, s): self._pushes.pop((s, j))[1] for j, s in wants}

    def close(self) -> None:
        """Undeclare what this net declared; each on its own, so one failure does not keep the others."""
        items = [*self._queriers.values(), *self._subscribers]
        if self._publisher is not None:
            items.append(self._publisher)
        for item in items:
            try:
                item.undeclare()  # type: ignore[attr-defined]
            except Exception:  # noqa: BLE001 - the session is closed right after
                pass


def serve(connect: str, run: str, agent_id: int, timeout: float = 10.0) -> int:
    """Run one agent until the orchestrator says Stop, or disappears. Returns the exit code.

    With ``FORMATION_COSIM_PROFILE=DIR`` set, the agent's command loop runs under cProfile and
    writes ``DIR/agent_<id>.prof`` (for ``python -m pstats`` or snakeviz) when it ends.
    """
    from .rules import load_plugins

    _setup_logging()
    try:
        load_plugins()  # the rules of $FORMATION_COSIM_RULES, before Init names one of them
    except AgentError as exc:
        log.error(f"agent {agent_id}: {exc}")
        return 1
    prof_dir = os.environ.get("FORMATION_COSIM_PROFILE")
    if prof_dir:
        import cProfile

        prof = cProfile.Profile()
        try:
            return prof.runcall(_serve, connect, run, agent_id, timeout)
        finally:
            prof.dump_stats(os.path.join(prof_dir, f"agent_{agent_id}.prof"))
    return _serve(connect, run, agent_id, timeout)


def _serve(connect: str, run: str, agent_id: int, timeout: float) -> int:
    import zenoh

    from . import zenoh_config

    conf = zenoh_config.load("agent", connect=connect)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        reason = str(exc).split("  at /", 1)[0]
        log.error(f"agent {agent_id}: cannot connect to {connect}: {reason}")
        return 1
    net = ZenohNet(session, run, agent_id, timeout)
    rt = Runtime(agent_id, run, net)
    net.runtime = rt
    declared: list = []
    commands: queue.SimpleQueue = queue.SimpleQueue()

    def on_orchestrator(sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            commands.put(None)  # the orchestrator is gone: leave

    def on_command(query) -> None:
        trace.mark("c0", agent_id)
        commands.put(query)

    def on_term(signum, frame) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_term)
    try:
        # Callbacks run on Zenoh's own threads (indirect=False): a hand-off to a Python thread per
        # query cost ~150 us on each message of an event.
        declared.append(session.declare_queryable(
            keys.key(run, agent_id, "state"), zenoh.handlers.Callback(net.on_state_query, indirect=False)))
        # A callback hands each command to this thread: a blocking zenoh `recv()` here would keep
        # the neighbours' state queries (served on Zenoh's threads) waiting.
        declared.append(session.declare_queryable(
            keys.key(run, agent_id, "ctl"), zenoh.handlers.Callback(on_command, indirect=False)))
        declared.append(session.liveliness().declare_subscriber(  # no Python thread of its own
            keys.orchestrator_alive(run), zenoh.handlers.Callback(on_orchestrator, indirect=False)))
        declared.append(session.liveliness().declare_token(keys.alive(run, agent_id)))
        while not rt.stopped:
            try:
                query = commands.get(timeout=ROUTER_CHECK_S)
            except queue.Empty:
                if not session.info.routers_zid():
                    log.error(f"agent {agent_id}: the router is gone; exiting")
                    return 1
                continue
            if query is None:
                log.error(f"agent {agent_id}: the orchestrator of run {run} is gone; exiting")
                return 1
            trace.mark("c1", agent_id)
            with query:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                had_core = rt.core is not None
                reply = rt.handle(payload)
                if not had_core and rt.core is not None:
                    if rt.core.mode == "scheduled":   # its events query the neighbours
                        net.prepare(rt.core.neighbour_ids)
                    else:
                        net.subscribe(rt.core.neighbour_ids)
                trace.mark("c2", agent_id)
                query.reply(query.key_expr, reply)
                trace.mark("c3", agent_id)
        return 0
    finally:
        # Every step on its own: a failed undeclare (the router already gone) must not skip
        # session.close(), or Zenoh's threads keep this process alive after its work is done.
        for step in (trace.flush, net.close, *(d.undeclare for d in reversed(declared)), session.close):
            try:
                step()
            except Exception as exc:  # noqa: BLE001 - leaving anyway
                log.warning(f"agent {agent_id}: while leaving: {type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m agent",
        description="One agent of a formation-cosim swarm. The orchestrator starts these; start one "
                    "by hand to run an agent on another host.",
        epilog="example: python -m agent --connect tcp/127.0.0.1:7447 --run 3f2a9c1e --id 4",
    )
    p.add_argument("--connect", required=True, help="Zenoh endpoint of the router, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--run", required=True, help="run id printed by the orchestrator")
    p.add_argument("--id", type=int, required=True, help="agent id, 1-based as in the paper")
    p.add_argument("--timeout", type=float, default=10.0,
                   help="seconds to wait for a neighbour before failing the event (default 10)")
    p.add_argument("--credentials", default=None, metavar="FILE",
                   help="Zenoh user and password: one line user:password in a file only you can read "
                        "(chmod 600); or set FORMATION_COSIM_ZENOH_USER and _PASSWORD")
    args = p.parse_args(argv)
    if args.id < 1:
        p.error(f"--id must be >= 1; got {args.id}")
    from . import credentials

    try:  # by the environment, as for the agents a launcher forks: never on a command line
        if args.credentials is not None:
            os.environ[credentials.ENV_FILE] = str(credentials.check_private(args.credentials))
        credentials.from_env()
    except credentials.CredentialsError as exc:
        _setup_logging()
        log.error(f"agent {args.id}: {exc}")
        return 2
    return serve(args.connect, args.run, args.id, args.timeout)
