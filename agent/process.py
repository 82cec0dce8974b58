"""The agent as an OS process over Zenoh: ``python -m agent --connect ENDPOINT --run RUN --id I``.

It opens a client session to the router, serves its state through a queryable (a callback, so it
answers neighbours while its own command is running), publishes its estimate for monitored rules,
takes orchestrator commands from a second queryable, and announces itself with a liveliness token
declared last, so that a peer that sees the token can already reach the queryables.
It never reads wall-clock time for the model; timeouts only guard against dead peers.
"""

from __future__ import annotations

import argparse
import queue
import sys
import threading

from . import keys, wire
from .errors import AgentError, WireError
from .runtime import Runtime


class ZenohNet:
    """`agent.core.Net` over a Zenoh session: one ``get`` per neighbour, issued together."""

    def __init__(self, session, run: str, agent_id: int, timeout: float) -> None:
        import zenoh

        self.session = session
        self.run = run
        self.id = agent_id
        self.timeout = timeout
        self.runtime: Runtime | None = None
        self._inbox: dict[tuple[int, int], bytes] = {}
        self._cond = threading.Condition()
        self._publisher = None
        self._subscribers: list = []
        self._zenoh = zenoh

    # -- neighbour queries
    def query(self, payloads: dict[int, bytes]) -> dict[int, bytes]:
        pending = {j: self.session.get(keys.key(self.run, j, "state"), payload=p, timeout=self.timeout)
                   for j, p in payloads.items()}
        out: dict[int, bytes] = {}
        for j, handler in pending.items():
            for reply in handler:
                if reply.ok is not None:
                    out[j] = reply.ok.payload.to_bytes()
                else:
                    raise AgentError(f"agent {self.id}: neighbour {j} refused the query: "
                                     f"{reply.err.payload.to_bytes().decode(errors='replace')}")
            if j not in out:
                raise AgentError(f"agent {self.id}: no reply from neighbour {j} within {self.timeout} s")
        return out

    def on_state_query(self, query) -> None:
        with query:
            rt = self.runtime
            try:
                if rt is None or rt.core is None:
                    raise AgentError(f"agent {self.id} is not initialised yet")
                payload = query.payload.to_bytes() if query.payload is not None else b""
                query.reply(query.key_expr, rt.core.serve(payload))
            except AgentError as exc:
                print(f"agent {self.id}: rejected a state query: {exc}", file=sys.stderr)
                query.reply_err(str(exc).encode())

    # -- monitored rules: publications
    def subscribe(self, neighbours: tuple[int, ...]) -> None:
        zenoh = self._zenoh
        self._publisher = self.session.declare_publisher(
            keys.key(self.run, self.id, "est"), congestion_control=zenoh.CongestionControl.BLOCK,
            express=True)
        for j in neighbours:
            self._subscribers.append(self.session.declare_subscriber(
                keys.key(self.run, j, "est"), lambda s, j=j: self._on_estimate(j, s)))

    def _on_estimate(self, j: int, sample) -> None:
        data = sample.payload.to_bytes()
        try:
            m = wire.decode(data, wire.Estimate, run=self.run)
            if m.sender != j:
                raise WireError(f"estimate on agent {j}'s key claims sender {m.sender}")
        except WireError as exc:
            print(f"agent {self.id}: dropped a publication: {exc}", file=sys.stderr)
            return
        with self._cond:
            self._inbox[(m.t_ns, j)] = data
            self._cond.notify_all()

    def publish(self, payload: bytes) -> None:
        assert self._publisher is not None
        self._publisher.put(payload)

    def collect(self, t_ns: int, senders: tuple[int, ...]) -> dict[int, bytes]:
        with self._cond:
            ok = self._cond.wait_for(lambda: all((t_ns, j) in self._inbox for j in senders),
                                     timeout=self.timeout)
            if not ok:
                missing = [j for j in senders if (t_ns, j) not in self._inbox]
                raise AgentError(f"agent {self.id}: no estimate from neighbours {missing} "
                                 f"for t = {t_ns} ns within {self.timeout} s")
            return {j: self._inbox.pop((t_ns, j)) for j in senders}

    def close(self) -> None:
        for s in self._subscribers:
            s.undeclare()
        if self._publisher is not None:
            self._publisher.undeclare()


def serve(connect: str, run: str, agent_id: int, timeout: float = 10.0) -> int:
    """Run one agent until the orchestrator says Stop. Returns the exit code."""
    import zenoh

    from . import zenoh_config

    conf = zenoh_config.load("agent", connect=connect)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"agent {agent_id}: cannot connect to {connect}: {exc}", file=sys.stderr)
        return 1
    net = ZenohNet(session, run, agent_id, timeout)
    rt = Runtime(agent_id, run, net)
    net.runtime = rt
    declared: list = []
    try:
        declared.append(session.declare_queryable(keys.key(run, agent_id, "state"), net.on_state_query))
        commands: queue.SimpleQueue = queue.SimpleQueue()
        # A callback that hands the query to this thread: a blocking zenoh `recv()` here would
        # keep the neighbours' state queries (served on Zenoh's threads) waiting.
        declared.append(session.declare_queryable(keys.key(run, agent_id, "ctl"), commands.put))
        declared.append(session.liveliness().declare_token(keys.alive(run, agent_id)))
        while not rt.stopped:
            query = commands.get()
            with query:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                had_core = rt.core is not None
                reply = rt.handle(payload)
                if not had_core and rt.core is not None and rt.core.mode == "monitored":
                    net.subscribe(rt.core.neighbour_ids)
                query.reply(query.key_expr, reply)
        return 0
    finally:
        net.close()
        for d in reversed(declared):
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        session.close()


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
    args = p.parse_args(argv)
    if args.id < 1:
        p.error(f"--id must be >= 1; got {args.id}")
    return serve(args.connect, args.run, args.id, args.timeout)
