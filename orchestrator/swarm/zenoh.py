"""Agents as OS processes (``python -m agent``), one each, talking over Zenoh: queries for
commands and between agents, through an embedded router on a free port of 127.0.0.1 (or on
``listen``), or through the router at ``connect``.

Commands are Zenoh queries of each agent's ``ctl`` key; every answer, every query's end, a lost
liveliness token and a dead launcher arrive in one queue, and one loop (`ZenohSwarm.collect`)
takes them, for pipelined commands and for `ZenohSwarm.command` alike.
"""

from __future__ import annotations

import logging
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any, Callable

from agent import blas, keys, trace, wire
from agent.config import AgentConfig
from agent.errors import AgentError

from .. import hosts
from ..errors import RunError
from ..launcher import LAUNCHERS, Launcher, free_port
from .protocol import Swarm, _check_report, gather, new_run_id

log = logging.getLogger(__name__)


@dataclass(slots=True)
class _Pending:
    """A command out to one agent: its query's key (agent, sequence number), what it is, its
    timeout and wall-clock deadline, and the malformed answer it got, if one came."""

    key: tuple[int, int]
    what: str
    timeout: float
    deadline: float
    problem: RunError | None = None


class ZenohSwarm(Swarm):
    """Agents as OS processes talking over Zenoh, through the embedded router or ``connect``.

    Failures are noticed without waiting for the model: an agent whose liveliness token
    disappears (its process died, its connection broke) or whose process exits fails the run at
    once; an agent that does not answer a command within ``timeout`` s (hung) fails it then.
    """

    transport = "zenoh"

    #: How often a command wait looks at the agent processes (wall clock, never the model).
    POLL_S = 0.2

    def __init__(self, n_agents: int, *, run_id: str | None = None, connect: str | None = None,
                 timeout: float = 10.0, start_timeout: float = 60.0, launcher: str = "fork",
                 listen: str | None = None) -> None:
        if launcher not in LAUNCHERS:
            raise RunError(f"launcher must be one of {', '.join(LAUNCHERS)}; got {launcher!r}")
        if listen is not None and connect is not None:
            raise RunError("give either listen (embedded router) or connect (your router), not both")
        self.listen = listen
        self.run_id = run_id or new_run_id()
        self.launcher = launcher
        self._launcher: Launcher | None = None
        self.n = n_agents
        self.timeout = timeout
        self.start_timeout = start_timeout
        self.connect = connect
        self.endpoint = connect
        self.session: Any = None            # zenoh.Session, once open
        self.procs: dict[int, Any] = {}     # subprocess.Popen or LaunchedAgent
        self._alive: set[int] = set()
        self._lost: list[int] = []           # agents whose token disappeared after start-up
        self._started = False
        self._alive_cond = threading.Condition()
        # Answers, query ends, losses and the launcher's death, in the order they happened:
        # ("reply", key, payload or None), ("done", key, None), ("lost", agent, None),
        # ("launcher", 0, None). Put on Zenoh's threads and the launcher's reader, taken by `collect`.
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._declared: list[Any] = []       # undeclared at close, last first
        self._queriers: dict[int, Any] = {}
        self._outstanding: dict[int, _Pending] = {}        # agent -> its command out
        self._ready: dict[int, wire.Report] = {}           # reports a collect kept for a later one
        self._sent = 0
        self._hostdir: hosts.HostDirectory | None = None   # which host command started which agents
        self._launcher_gone: str | None = None             # why the agent launcher died, if it did

    # -- session
    def _open(self) -> None:
        """Open the session: a client of ``connect``, or the embedded router."""
        import zenoh

        from agent import zenoh_config

        if self.connect is not None:
            conf = zenoh_config.load("agent", connect=self.connect)
            try:
                self.session = zenoh.open(conf)
            except zenoh.ZError as exc:
                hint = (hosts.refusal_hint(endpoint=self.connect) if hosts.tcp_reachable(self.connect) else
                        "is a router listening there?")  # listening, yet refused: credentials
                raise RunError(f"cannot connect to the Zenoh router at {self.connect}: "
                               f"{_zenoh_reason(exc)} ({hint})") from None
            return
        if self.listen is not None:
            try:
                self.session = zenoh.open(zenoh_config.load("router", listen=self.listen))
            except zenoh.ZError as exc:
                raise RunError(f"cannot open the embedded Zenoh router on {self.listen}: "
                               f"{_zenoh_reason(exc)} (port busy?)") from None
            self.endpoint = self.listen
            return
        last: Exception | None = None
        for _ in range(5):  # the free port may be taken between the probe and the bind
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            try:
                self.session = zenoh.open(zenoh_config.load("router", listen=endpoint))
                self.endpoint = endpoint
                return
            except zenoh.ZError as exc:
                last = exc
        raise RunError(f"cannot open the embedded Zenoh router on 127.0.0.1 (5 free ports tried): "
                       f"{_zenoh_reason(last)}")

    def _on_alive(self, sample: Any) -> None:
        """A liveliness token came or went (on Zenoh's thread); a loss after start-up is queued."""
        import zenoh

        try:
            agent = int(str(sample.key_expr).rsplit("/", 1)[1])
        except ValueError:
            return
        with self._alive_cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(agent)
            else:
                self._alive.discard(agent)
                if self._started:
                    self._lost.append(agent)
                    self._events.put(("lost", agent, None))
            self._alive_cond.notify_all()

    def start(self, configs: list[AgentConfig]) -> None:
        """Open the session, start an agent process per config (none with launcher "none": they
        connect by hand), wait for their tokens, then send each its Init."""
        import zenoh

        self._open()
        assert self.session is not None
        self._declared.append(self.session.liveliness().declare_subscriber(  # no Python thread of its own
            keys.alive(self.run_id, "*"), zenoh.handlers.Callback(self._on_alive, indirect=False),
            history=True))
        self._declared.append(self.session.liveliness().declare_token(keys.orchestrator_alive(self.run_id)))
        self._hostdir = hosts.HostDirectory(self.session, self.run_id)
        self._declared.append(self._hostdir)
        env = blas.one_thread_env()   # one BLAS thread per agent (see agent.blas)
        # Agents answer their neighbours before the orchestrator gives up on them, so that a hung
        # agent is named by the neighbour that waited for it rather than the neighbour itself.
        agent_timeout = max(0.1, 0.7 * self.timeout)
        if self.launcher == "fork":
            self._launcher = Launcher(env, self.start_timeout, on_gone=self._on_launcher_gone)
        elif self.launcher == "none":
            log.warning(f"run {self.run_id}: waiting for {len(configs)} agents to connect to "
                        f"{self.endpoint}; start each with\n  python -m agent --connect {self.endpoint} "
                        f"--run {self.run_id} --id I --timeout {agent_timeout:g}\nfor I in 1..{len(configs)}, "
                        f"or those of a host with\n  python -m orchestrator host --connect {self.endpoint} "
                        f"--run {self.run_id} --agents 1-{len(configs)} --timeout {agent_timeout:g}")
        if self._launcher is not None:   # forked back to back (one request each, written at once)
            self.procs.update(self._launcher.spawn_many([c.agent_id for c in configs], str(self.endpoint),
                                                        self.run_id, agent_timeout))
        for cfg in configs if self.launcher == "exec" else ():
            # Own session (process group): a Ctrl-C in the terminal reaches the orchestrator
            # only, which then stops the agents and finishes the log.
            self.procs[cfg.agent_id] = subprocess.Popen(
                [sys.executable, "-m", "agent", "--connect", str(self.endpoint), "--run", self.run_id,
                 "--id", str(cfg.agent_id), "--timeout", repr(agent_timeout)],
                stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        ids = {c.agent_id for c in configs}
        deadline = time.monotonic() + self.start_timeout
        with self._alive_cond:
            while not ids <= self._alive:
                self._check_procs("start-up")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RunError(f"agents {sorted(ids - self._alive)} did not come up within "
                                   f"{self.start_timeout} s")
                self._alive_cond.wait(min(left, 0.1))
            self._started = True
        self._match_queriers(ids, deadline)
        # Init imports scipy in every agent at once: allow it the start-up time, not a step's.
        init = {c.agent_id: wire.Init(self.run_id, c.to_wire()).encode() for c in configs}
        self.submit(init, "Init", timeout=max(self.timeout, 30.0))
        gather(self, init, "Init")
        if self.launcher == "none":
            log.info(f"run {self.run_id}: all {len(configs)} agents connected; running")

    def _on_launcher_gone(self, reason: str) -> None:
        """The agent launcher died (from its reader thread): the command under way fails now."""
        with self._alive_cond:
            self._launcher_gone = reason
            self._events.put(("launcher", 0, None))
            self._alive_cond.notify_all()

    def _lost_together(self, first: int) -> list[int]:
        """The agents lost with ``first`` (not started here): those of its host go together when
        the host is cut off or its processes are killed, within a keep-alive period of each
        other; wait up to `hosts.LOST_GRACE_S` for them, so that the error names them all."""
        hostdir = self._hostdir
        want = hostdir.members(first) if hostdir is not None else set()
        if not want:  # started by hand: its host is unknown, any loss may be of the same
            want = set(range(1, self.n + 1))
        log.warning(f"run {self.run_id}: agent {first}"
                    f"{f' of host {hostdir.host_of(first)}' if hostdir and hostdir.host_of(first) else ''}"
                    f" lost; waiting up to {hosts.LOST_GRACE_S:g} s for the others of its host")
        deadline = time.monotonic() + hosts.LOST_GRACE_S
        with self._alive_cond:
            # ... and for the host command's own session: the router closes faster without it
            while not (want <= set(self._lost) and (hostdir is None or hostdir.session_gone(first))):
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._alive_cond.wait(min(left, 0.05))
            return sorted(set(self._lost) | {first})

    def _check_procs(self, what: str) -> None:
        """Raise if the launcher or an agent process started here has died (during ``what``)."""
        if self._launcher_gone is not None:  # its agents go with it (agent.launcher)
            raise RunError(f"{self._launcher_gone} during {what}; its agents are stopped")
        for i, p in sorted(self.procs.items()):
            rc = p.poll()
            if rc is not None:
                how = f"was killed by signal {-rc}" if rc < 0 else f"exited with code {rc}"
                raise RunError(f"agent {i} (pid {p.pid}) {how} during {what}", agent=i)

    def _lost_error(self, agent: int, what: str) -> RunError:
        """The error telling that ``agent``'s token went during ``what``, and why if known."""
        p = self.procs.get(agent)
        rc = p.poll() if p is not None else None
        if rc is None and p is not None:
            try:
                rc = p.wait(0.5)
            except subprocess.TimeoutExpired:
                rc = None
        if self._launcher_gone is not None:
            return RunError(f"{self._launcher_gone} during {what}; its agents are stopped")
        if p is None and self.launcher == "none":  # on other hosts: name all that went with it
            lost = self._lost_together(agent)
            router = None
            if self.connect is not None and self.session is not None and not self.session.info.routers_zid():
                router = self.connect
            return RunError(hosts.lost_message(lost, what, self._hostdir, router), agent=lost[0])
        how = ("its process was killed by signal %d" % -rc if rc is not None and rc < 0 else
               f"its process exited with code {rc}" if rc is not None else "its connection was lost")
        return RunError(f"agent {agent} disappeared during {what} ({how})", agent=agent)

    # -- commands: submit some, collect the reports as they come
    def submit(self, commands: dict[int, bytes], what: str, timeout: float | None = None) -> None:
        """Send ``commands`` (to agents with none outstanding) without waiting; `collect` gets
        their reports as they come back. ``timeout``: how long each may take (s; default the
        swarm's)."""
        import zenoh

        assert self.session is not None, "submit before start"
        timeout = self.timeout if timeout is None else timeout
        with self._alive_cond:
            if self._lost:
                raise self._lost_error(self._lost[0], what)
            if self._launcher_gone is not None:
                self._check_procs(what)
        busy = sorted(set(commands) & (self._outstanding.keys() | self._ready.keys()))
        if busy:
            p = self._outstanding.get(busy[0])
            raise RunError(f"{what}: agents {busy} still have {p.what if p else 'an uncollected report'} "
                           f"outstanding; expected one command per agent at a time", agent=busy[0])
        events = self._events
        trace.mark("o0", len(commands))
        for i, p in commands.items():
            self._sent += 1
            key = (i, self._sent)
            self._outstanding[i] = _Pending(key, what, timeout, time.monotonic() + timeout + 1.0)
            handler = zenoh.handlers.Callback(  # runs on Zenoh's thread: it only queues the bytes
                _on_reply(events, key), drop=lambda key=key: events.put(("done", key, None)),
                indirect=False)
            if timeout == self.timeout:
                self._querier(i).get(handler, payload=p)
            else:  # Init: its own timeout
                self.session.get(keys.key(self.run_id, i, "ctl"), handler, payload=p, timeout=timeout,
                                 consolidation=zenoh.ConsolidationMode.NONE)

    def collect(self, agents: Collection[int] | None = None) -> dict[int, wire.Report]:
        """Wait until at least one submitted command (of ``agents``, if given) is answered; the
        reports that have come (of ``agents``: the others' are kept for a later collect).

        A command is answered by its agent's first valid report (a foreign queryable on the same
        key may answer too: its malformed answers are kept only to name if no valid one comes).
        Its query's end without one, a lost agent, a dead process or launcher, or a deadline
        passed raises `RunError`, whichever command it is; an earlier command's late events are
        passed over.
        """
        out, ready = self._outstanding, self._ready
        wanted = (lambda i: True) if agents is None else agents.__contains__
        reports = {i: ready.pop(i) for i in [i for i in ready if wanted(i)]}
        waiting = [p for i, p in out.items() if wanted(i)]
        if not waiting:
            if reports:
                return reports
            raise RunError(f"collect: no command of {'any agent' if agents is None else f'agents {sorted(agents)}'} "
                           f"is outstanding; expected a submit before it")
        events = self._events
        first_what = waiting[0].what   # what to name a loss in (its agent's, if out)
        while True:
            try:
                kind, key, data = events.get_nowait() if reports else events.get(timeout=self.POLL_S)
            except queue.Empty:
                if reports:
                    return reports
                what = first_what   # nothing wanted has come: its first command is still out
                self._check_procs(what)
                with self._alive_cond:
                    if self._lost:
                        raise self._lost_error(self._lost[0], what)
                now = time.monotonic()
                for i, p in sorted(out.items()):
                    if now > p.deadline:
                        raise RunError(f"agent {i} did not answer {p.what} within {p.timeout} s "
                                       f"(hung?)", agent=i)
                continue
            if kind == "launcher":
                trace.mark("om", kind, 0)
                self._check_procs(first_what)
                continue
            if kind == "lost":
                trace.mark("om", kind, key)
                p = out.get(key)
                raise self._lost_error(key, p.what if p is not None else first_what)
            i = key[0]
            trace.mark("om", kind, i)
            p = out.get(i)
            if p is None or p.key != key:   # an earlier command's end, or a second answer
                continue
            if kind == "done":
                self._unanswered(i, p)
            elif data is not None:
                try:
                    rep = _decode_report(i, data, self.run_id, p.what)
                except RunError as exc:
                    p.problem = exc
                    continue
                del out[i]
                if wanted(i):
                    reports[i] = rep
                else:
                    ready[i] = rep

    def _querier(self, i: int) -> Any:
        """The declared querier of agent i's command key (a `session.get` declares one per call)."""
        import zenoh

        q = self._queriers.get(i)
        if q is None:
            assert self.session is not None
            q = self._queriers[i] = self.session.declare_querier(
                keys.key(self.run_id, i, "ctl"), timeout=self.timeout,
                consolidation=zenoh.ConsolidationMode.NONE)
        return q

    def _match_queriers(self, ids: Collection[int], deadline: float) -> None:
        """Declare the command querier of every agent and wait until each matches its agent's
        queryable (declared before its token, so this is short). A client session's querier
        (``connect``) learns its routes from the router's answer to its interest; a command sent
        before that ends at once with no reply. An embedded router's querier matches at once."""
        from agent.process import wait_matching

        waiting = wait_matching({i: self._querier(i) for i in ids}, max(0.0, deadline - time.monotonic()),
                                check=lambda: self._check_procs("start-up"))
        if waiting:
            raise RunError(f"no route to the command queryables of agents {waiting} within "
                           f"{self.start_timeout} s of start-up")

    def _unanswered(self, i: int, p: _Pending) -> None:
        """Agent i's query ended without a valid report: raise why."""
        if p.problem is not None:
            raise p.problem
        proc = self.procs.get(i)
        if proc is not None:  # its query ended: if that was its death, say so, not "hung"
            try:
                proc.wait(0.5)
            except subprocess.TimeoutExpired:
                pass
        elif self.launcher == "none":  # on another host: its query ends as its link expires,
            with self._alive_cond:     # just before its token goes; say so, not "hung"
                self._alive_cond.wait_for(lambda: i not in self._alive, 0.5)
                if i not in self._alive:
                    raise self._lost_error(i, p.what)
        self._check_procs(p.what)
        raise RunError(f"agent {i} did not answer {p.what} within {p.timeout} s (hung?)", agent=i)

    def close(self) -> None:
        """Stop every agent (Stop command, then SIGTERM, then SIGKILL) and close the session.
        Every agent process is gone within about 2 s, whatever state it was in."""
        if self.launcher == "none":  # agents started by hand: we know them by their tokens
            with self._alive_cond:
                live = sorted(self._alive)
        else:
            live = [i for i, p in self.procs.items() if p.poll() is None]
        if self.session is not None and live:
            try:
                pending = [self.session.get(keys.key(self.run_id, i, "ctl"),
                                            payload=wire.Stop(self.run_id).encode(), timeout=0.5)
                           for i in live]
                for h in pending:  # their answers (at most 0.5 s): then each agent is leaving
                    for _ in h:
                        pass
            except Exception:  # the router may be in trouble; the signals below still work
                pass
        deadline = time.monotonic() + 1.0
        for p in self.procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.terminate()
        deadline = time.monotonic() + 0.5
        for p in self.procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()  # also ends a SIGSTOPped agent
                p.wait()
        self.procs.clear()
        if self._launcher is not None:
            self._launcher.close()
            self._launcher = None
        for d in [*self._queriers.values(), *reversed(self._declared)]:
            try:
                d.undeclare()
            except Exception:
                pass
        self._declared.clear()
        self._queriers.clear()
        self._outstanding.clear()
        self._ready.clear()
        if self.session is not None:
            hosts.close_session(self.session, f"run {self.run_id}")  # bounded: a host may be cut off
            self.session = None


def _decode_report(agent: int, data: bytes, run_id: str, what: str) -> wire.Report:
    """Agent ``agent``'s report of ``what`` from its payload, checked (`_check_report`)."""
    try:
        rep = wire.decode(data, wire.Report, run=run_id)
    except AgentError as exc:
        raise RunError(f"agent {agent} answered {what} with a malformed report: {exc}") from None
    return _check_report(agent, rep, what)


def _on_reply(events: queue.SimpleQueue, key: tuple[int, int]) -> Callable[[Any], None]:
    """A query's reply callback (on Zenoh's thread): queue its payload (None for an error)."""
    def on_reply(r: Any) -> None:
        trace.mark("ocb", key[0])
        events.put(("reply", key, r.ok.payload.to_bytes() if r.ok is not None else None))
    return on_reply


def _zenoh_reason(exc: BaseException | None) -> str:
    """Zenoh's error text without the Rust source location it appends."""
    text = str(exc)
    return text.split("  at /", 1)[0].split(" at /root/", 1)[0].strip()
