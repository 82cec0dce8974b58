"""The orchestrator's view of the agents: start them, send commands, collect reports, stop them.

Two transports run the very same agent code (`agent.runtime.Runtime` over `agent.core.AgentCore`):

- `ZenohSwarm`: one OS process per agent (``python -m agent``), Zenoh queries for commands and
  between agents, an embedded router on a free port of 127.0.0.1 (or ``connect`` to one).
- `InProcessSwarm`: the agents as objects in this process, direct calls instead of Zenoh: the
  message objects themselves are handed over (nothing to decode: this process built them), with
  the sizes of their msgpack encodings in the records, so message sizes and results are identical.

`command` takes the commands of one instant, runs them (concurrently over Zenoh), and returns
every agent's decoded `Report`; any agent error, death or silence raises `RunError`. `submit` and
`collect` are the same without the barrier (parallel grants): commands go out at once, and
reports are taken as they come back.
"""

from __future__ import annotations

import logging
import os
import queue
import secrets
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Protocol

from agent import keys, wire
from agent.config import AgentConfig
from agent.core import Answer
from agent.errors import AgentError, NeighbourError
from agent.runtime import Collect, Runtime
from agent import trace

from . import hosts
from .errors import RunError
from .launcher import LAUNCHERS, Launcher, free_port

log = logging.getLogger(__name__)


def new_run_id() -> str:
    """A fresh run id: 8 hex digits (fixed length, so payload sizes do not depend on it)."""
    return secrets.token_hex(4)


class Swarm(Protocol):
    """Where a run's agents live: `ZenohSwarm` (processes) or `InProcessSwarm`."""

    run: str
    transport: str

    def start(self, configs: list[AgentConfig]) -> None: ...

    def command(self, commands: dict[int, bytes], what: str) -> dict[int, wire.Report]: ...

    def close(self) -> None: ...


class Pipelined(Protocol):
    """A swarm that also takes commands without waiting (`ZenohSwarm`): `submit` sends them,
    `collect` waits until at least one is answered and returns the reports that have come."""

    run: str

    def submit(self, commands: dict[int, bytes], what: str) -> None: ...

    def collect(self) -> dict[int, wire.Report]: ...


class _Synchronous:
    """`Pipelined` over a swarm that has only `command`: each submit runs at once."""

    def __init__(self, swarm: Swarm) -> None:
        self.swarm = swarm
        self.run = swarm.run
        self._done: dict[int, wire.Report] = {}

    def submit(self, commands: dict[int, bytes], what: str) -> None:
        self._done.update(self.swarm.command(commands, what))

    def collect(self) -> dict[int, wire.Report]:
        out, self._done = self._done, {}
        return out


def pipelined(swarm: Swarm) -> Pipelined:
    """``swarm`` itself when it takes commands without waiting, else a synchronous stand-in."""
    return swarm if hasattr(swarm, "submit") and hasattr(swarm, "collect") else _Synchronous(swarm)  # type: ignore[return-value]


def _decode_report(agent: int, data: bytes, run: str, what: str) -> wire.Report:
    try:
        rep = wire.decode(data, wire.Report, run=run)
    except AgentError as exc:
        raise RunError(f"agent {agent} answered {what} with a malformed report: {exc}") from None
    return _check_report(agent, rep, what)


def _check_report(agent: int, rep: wire.Report, what: str) -> wire.Report:
    """``rep`` if it is agent ``agent``'s and tells no error; else the `RunError` it tells."""
    if rep.agent != agent:
        raise RunError(f"agent {agent}'s report claims to be from agent {rep.agent}")
    if rep.error:
        culprit = rep.culprit if rep.culprit > 0 else agent
        if culprit != agent:
            raise RunError(f"agent {culprit} is not answering its neighbours (hung?): {rep.error}",
                           agent=culprit)
        raise RunError(f"agent {agent} failed at {what}: {rep.error}", agent=agent)
    return rep


# --------------------------------------------------------------------------- in-process
class _InProcessNet:
    """An agent's neighbours in this process: queries are direct calls of the neighbour's core,
    publications go to the swarm's mailbox; the messages are handed over as objects, and the
    sizes recorded are those of their Zenoh payloads."""

    def __init__(self, swarm: "InProcessSwarm", agent_id: int) -> None:
        self.swarm = swarm
        self.id = agent_id

    def query(self, queries: dict[int, wire.StateQuery],
              meanwhile: Callable[[], None] | None = None, at_ns: int | None = None) -> dict[int, Answer]:
        if meanwhile is not None:
            meanwhile()
        out = {}
        runtimes = self.swarm.runtimes
        for j, q in queries.items():
            core = runtimes[j].core
            if core is None:
                raise NeighbourError(f"agent {j} is not initialised", j)
            r = core.answer(q, at_ns)
            out[j] = Answer(r, wire.encoded_size(q), wire.encoded_size(r))
        return out

    def publish(self, t_ns: int, msg: wire.Estimate) -> None:
        self.swarm.mailbox[t_ns, self.id] = msg

    def collect(self, t_ns: int, senders: tuple[int, ...],
                times: tuple[int, ...] | None = None) -> dict[int, wire.Estimate]:
        box = self.swarm.mailbox
        want = dict(zip(senders, times)) if times is not None else dict.fromkeys(senders, t_ns)
        missing = [j for j in senders if (want[j], j) not in box]
        if missing:
            raise NeighbourError(f"agent {self.id}: neighbours {missing} published no estimate "
                                 f"for t = {want[missing[0]]} ns", missing[0])
        if times is not None:
            for j in senders:
                self.swarm.used[self.id, j] = want[j]
        return {j: box[want[j], j] for j in senders}

    def push(self, seq: int, msg: wire.Push) -> None:
        self.swarm.pushbox[seq, self.id] = msg

    def collect_pushes(self, wants: list[tuple[int, int]]) -> dict[tuple[int, int], wire.Push]:
        box = self.swarm.pushbox
        missing = [(j, s) for j, s in wants if (s, j) not in box]
        if missing:
            raise NeighbourError(f"agent {self.id}: no push {missing[0][1]} of neighbour "
                                 f"{missing[0][0]}", missing[0][0])
        return {(j, s): box[s, j] for j, s in wants}


class InProcessSwarm:
    """All agents in this process, each behind its own `Runtime` as in a process.

    A command's agents run in agent-id order, stepped in lock-step at every monitoring check:
    each one publishes and waits (`agent.runtime.Collect`) until all have published.
    """

    transport = "inprocess"

    def __init__(self, run: str | None = None) -> None:
        self.run = run or new_run_id()
        self.runtimes: dict[int, Runtime] = {}
        self.mailbox: dict[tuple[int, int], wire.Estimate] = {}   # (t_ns, sender) -> publication
        # under a network: (receiver, sender) -> the newest publication the receiver used
        self.used: dict[tuple[int, int], int] = {}
        self.pushbox: dict[tuple[int, int], wire.Push] = {}   # (seq, sender) -> push (predictive rules)

    def start(self, configs: list[AgentConfig]) -> None:
        for cfg in configs:
            self.runtimes[cfg.agent_id] = Runtime(cfg.agent_id, self.run, _InProcessNet(self, cfg.agent_id))
        self.command({c.agent_id: wire.Init(self.run, c.to_wire()).encode() for c in configs}, "Init")

    def command(self, commands: dict[int, bytes], what: str) -> dict[int, wire.Report]:
        running = {i: self.runtimes[i].steps(commands[i]) for i in sorted(commands)}
        sends: dict[int, Any] = dict.fromkeys(running)
        out: dict[int, wire.Report] = {}
        while running:
            waiting: dict[int, Collect] = {}
            for i, steps in running.items():
                try:
                    waiting[i] = steps.send(sends[i])
                except StopIteration as stop:
                    out[i] = stop.value
            running = {i: running[i] for i in waiting}
            for i, need in waiting.items():
                try:
                    sends[i] = self.runtimes[i].net.collect(need.t_ns, need.senders, need.times)
                except NeighbourError as exc:
                    out[i] = _throw(running.pop(i), exc)
            if not self.used:
                collected = {w.t_ns for w in waiting.values()}  # every agent of a check has it now
                for key in [k for k in self.mailbox if k[0] in collected]:
                    del self.mailbox[key]
        if self.used:  # under a network: keep what a receiver may still use (newest arrived)
            floor = {j: min(self.used.get((i, j), -1) for i in rt.core.neighbour_ids)
                     for j, rt in self.runtimes.items() if rt.core is not None}
            for key in [k for k in self.mailbox if k[0] < floor.get(k[1], -1)]:
                del self.mailbox[key]
        return {i: _check_report(i, out[i], what) for i in sorted(out)}

    def close(self) -> None:
        self.runtimes.clear()
        self.mailbox.clear()
        self.pushbox.clear()


def _throw(steps: Any, exc: BaseException) -> wire.Report:
    """Hand ``exc`` to a running command; it answers with its error report."""
    try:
        steps.throw(exc)
    except StopIteration as stop:
        return stop.value
    raise RunError("a command went on after an error was handed to it")


# --------------------------------------------------------------------------- Zenoh
class ZenohSwarm:
    """Agents as OS processes talking over Zenoh, through the embedded router or ``connect``.

    Failures are noticed without waiting for the model: an agent whose liveliness token
    disappears (its process died, its connection broke) or whose process exits fails the run at
    once; an agent that does not answer a command within ``timeout`` s (hung) fails it then.
    """

    transport = "zenoh"

    #: How often a command wait looks at the agent processes (wall clock, never the model).
    POLL_S = 0.2

    def __init__(self, n_agents: int, *, run: str | None = None, connect: str | None = None,
                 timeout: float = 10.0, start_timeout: float = 60.0, launcher: str = "fork",
                 listen: str | None = None) -> None:
        if launcher not in LAUNCHERS:
            raise RunError(f"launcher must be one of {', '.join(LAUNCHERS)}; got {launcher!r}")
        if listen is not None and connect is not None:
            raise RunError("give either listen (embedded router) or connect (your router), not both")
        self.listen = listen
        self.run = run or new_run_id()
        self.launcher = launcher
        self._launcher: Launcher | None = None
        self.n = n_agents
        self.timeout = timeout
        self.start_timeout = start_timeout
        self.connect = connect
        self.endpoint = connect
        self.session = None
        self.procs: dict[int, Any] = {}     # subprocess.Popen or LaunchedAgent
        self._alive: set[int] = set()
        self._lost: list[int] = []           # agents whose token disappeared after start-up
        self._started = False
        self._alive_cond = threading.Condition()
        self._events: queue.SimpleQueue | None = None
        self._declared: list = []
        self._queriers: dict[int, Any] = {}
        self._pipe: queue.SimpleQueue | None = None        # pipelined commands' answers
        self._outstanding: dict[int, tuple] = {}           # agent -> (key, what, deadline, problem)
        self._sent = 0
        self._hostdir: hosts.HostDirectory | None = None   # which host command started which agents
        self._launcher_gone: str | None = None             # why the agent launcher died, if it did

    # -- session
    def _open(self) -> None:
        import zenoh

        from agent import zenoh_config

        if self.connect is not None:
            conf = zenoh_config.load("agent", connect=self.connect)
            try:
                self.session = zenoh.open(conf)
            except zenoh.ZError as exc:
                hint = (hosts.refusal_hint() if hosts.tcp_reachable(self.connect) else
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

    def _on_alive(self, sample) -> None:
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
                    if self._events is not None:
                        self._events.put(("lost", agent, None))
            self._alive_cond.notify_all()

    def start(self, configs: list[AgentConfig]) -> None:
        import zenoh

        self._open()
        assert self.session is not None
        self._declared.append(self.session.liveliness().declare_subscriber(  # no Python thread of its own
            keys.alive(self.run, "*"), zenoh.handlers.Callback(self._on_alive, indirect=False), history=True))
        self._declared.append(self.session.liveliness().declare_token(keys.orchestrator_alive(self.run)))
        self._hostdir = hosts.HostDirectory(self.session, self.run)
        self._declared.append(self._hostdir)
        env = dict(os.environ)
        # One BLAS thread per agent: the matrices are 9x9, and N processes each spinning a
        # thread pool on a 2-core machine made every neighbour query ~10x slower.
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        # Agents answer their neighbours before the orchestrator gives up on them, so that a hung
        # agent is named by the neighbour that waited for it rather than the neighbour itself.
        agent_timeout = max(0.1, 0.7 * self.timeout)
        if self.launcher == "fork":
            self._launcher = Launcher(env, self.start_timeout, on_gone=self._on_launcher_gone)
        elif self.launcher == "none":
            log.warning(f"run {self.run}: waiting for {len(configs)} agents to connect to "
                        f"{self.endpoint}; start each with\n  python -m agent --connect {self.endpoint} "
                        f"--run {self.run} --id I --timeout {agent_timeout:g}\nfor I in 1..{len(configs)}, "
                        f"or those of a host with\n  python -m orchestrator host --connect {self.endpoint} "
                        f"--run {self.run} --agents 1-{len(configs)} --timeout {agent_timeout:g}")
        for cfg in configs:
            if self.launcher == "none":
                continue
            if self._launcher is not None:
                self.procs[cfg.agent_id] = self._launcher.spawn(cfg.agent_id, str(self.endpoint), self.run,
                                                                agent_timeout)
            else:
                # Own session (process group): a Ctrl-C in the terminal reaches the orchestrator
                # only, which then stops the agents and finishes the log.
                self.procs[cfg.agent_id] = subprocess.Popen(
                    [sys.executable, "-m", "agent", "--connect", str(self.endpoint), "--run", self.run,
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
        # Init imports scipy in every agent at once: allow it the start-up time, not a step's.
        self.command({c.agent_id: wire.Init(self.run, c.to_wire()).encode() for c in configs}, "Init",
                     timeout=max(self.timeout, 30.0))
        if self.launcher == "none":
            log.info(f"run {self.run}: all {len(configs)} agents connected; running")

    def _on_launcher_gone(self, reason: str) -> None:
        """The agent launcher died (from its reader thread): the command under way fails now."""
        with self._alive_cond:
            self._launcher_gone = reason
            if self._events is not None:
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
        log.warning(f"run {self.run}: agent {first}"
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
        if self._launcher_gone is not None:  # its agents go with it (agent.launcher)
            raise RunError(f"{self._launcher_gone} during {what}; its agents are stopped")
        for i, p in sorted(self.procs.items()):
            rc = p.poll()
            if rc is not None:
                how = f"was killed by signal {-rc}" if rc < 0 else f"exited with code {rc}"
                raise RunError(f"agent {i} (pid {p.pid}) {how} during {what}", agent=i)

    def _lost_error(self, agent: int, what: str) -> RunError:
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

    def command(self, commands: dict[int, bytes], what: str,
                timeout: float | None = None) -> dict[int, wire.Report]:
        import zenoh

        timeout = self.timeout if timeout is None else timeout
        assert self.session is not None
        events: queue.SimpleQueue = queue.SimpleQueue()
        with self._alive_cond:
            if self._lost:
                raise self._lost_error(self._lost[0], what)
            if self._launcher_gone is not None:
                self._check_procs(what)
            self._events = events
        trace.mark("o0", len(commands))
        try:
            for i, p in commands.items():
                handler = zenoh.handlers.Callback(  # runs on Zenoh's thread: it only queues the bytes
                    _on_reply(events, i), drop=lambda i=i: events.put(("done", i, None)), indirect=False)
                if timeout == self.timeout:
                    self._querier(i).get(handler, payload=p)
                else:  # Init: its own timeout
                    self.session.get(keys.key(self.run, i, "ctl"), handler, payload=p, timeout=timeout,
                                     consolidation=zenoh.ConsolidationMode.NONE)
            return self._wait(commands, events, what, timeout)
        finally:
            with self._alive_cond:
                self._events = self._pipe   # pipelined commands still out hear of losses again

    def _querier(self, i: int):
        """The declared querier of agent i's command key (a `session.get` declares one per call)."""
        import zenoh

        q = self._queriers.get(i)
        if q is None:
            assert self.session is not None
            q = self._queriers[i] = self.session.declare_querier(
                keys.key(self.run, i, "ctl"), timeout=self.timeout,
                consolidation=zenoh.ConsolidationMode.NONE)
        return q

    def _wait(self, commands: dict[int, bytes], events: queue.SimpleQueue, what: str,
              timeout: float) -> dict[int, wire.Report]:
        reports: dict[int, wire.Report] = {}
        problems: dict[int, RunError] = {}
        done: set[int] = set()
        deadline = time.monotonic() + timeout + 1.0
        # Done when every agent has answered with a valid report (its query's end, which follows,
        # is not waited for: another valid answer would be ignored anyway), or every query ended.
        while len(reports) < len(commands) and len(done) < len(commands):
            try:
                kind, i, data = events.get(timeout=self.POLL_S)
            except queue.Empty:
                self._check_procs(what)
                if time.monotonic() > deadline:
                    late = sorted(set(commands) - done)
                    raise RunError(f"agent {late[0]} did not answer {what} within {timeout} s "
                                   f"(hung?)", agent=late[0])
                continue
            trace.mark("om", kind, i)
            if kind == "launcher":
                self._check_procs(what)
            if kind == "lost":
                raise self._lost_error(i, what)
            if kind == "done":
                done.add(i)
            elif data is not None and i not in reports:
                try:  # a foreign queryable on the same key may answer too: keep the valid report
                    reports[i] = _decode_report(i, data, self.run, what)
                except RunError as exc:
                    problems[i] = exc
        for i in sorted(set(commands) - set(reports)):
            self._unanswered(i, what, timeout, problems.get(i))
        return reports

    def _unanswered(self, i: int, what: str, timeout: float, problem: RunError | None) -> None:
        """Agent i's query ended without a valid report: raise why."""
        if problem is not None:
            raise problem
        p = self.procs.get(i)
        if p is not None:  # its query ended: if that was its death, say so, not "hung"
            try:
                p.wait(0.5)
            except subprocess.TimeoutExpired:
                pass
        elif self.launcher == "none":  # on another host: its query ends as its link expires,
            with self._alive_cond:     # just before its token goes; say so, not "hung"
                self._alive_cond.wait_for(lambda: i not in self._alive, 0.5)
                if i not in self._alive:
                    raise self._lost_error(i, what)
        self._check_procs(what)
        raise RunError(f"agent {i} did not answer {what} within {timeout} s (hung?)", agent=i)

    # -- pipelined commands: submit some, collect the reports as they come
    def submit(self, commands: dict[int, bytes], what: str) -> None:
        """Send ``commands`` (to agents with none outstanding) without waiting; `collect` gets
        their reports as they come back."""
        import zenoh

        assert self.session is not None
        if self._pipe is None:
            self._pipe = queue.SimpleQueue()
            self._outstanding = {}
        pipe = self._pipe
        with self._alive_cond:
            if self._lost:
                raise self._lost_error(self._lost[0], what)
            if self._launcher_gone is not None:
                self._check_procs(what)
            self._events = pipe
        for i, p in commands.items():
            self._sent += 1
            key = (i, self._sent)
            self._outstanding[i] = (key, what, time.monotonic() + self.timeout + 1.0, None)
            handler = zenoh.handlers.Callback(
                _on_reply(pipe, key), drop=lambda key=key: pipe.put(("done", key, None)), indirect=False)
            self._querier(i).get(handler, payload=p)

    def collect(self) -> dict[int, wire.Report]:
        """Wait until at least one submitted command is answered; the reports that have come."""
        pipe, out = self._pipe, self._outstanding
        assert pipe is not None and out, "collect with nothing submitted"
        reports: dict[int, wire.Report] = {}
        block = True
        first_what = next(iter(out.values()))[1]   # what to name a loss in (its agent's, if out)
        while True:
            try:
                kind, key, data = pipe.get(timeout=self.POLL_S) if block else pipe.get_nowait()
            except queue.Empty:
                if reports:
                    break
                what = next(iter(out.values()))[1] if out else first_what
                self._check_procs(what)
                with self._alive_cond:
                    if self._lost:
                        raise self._lost_error(self._lost[0], what)
                now = time.monotonic()
                for i, (_, w, deadline, _) in sorted(out.items()):
                    if now > deadline:
                        raise RunError(f"agent {i} did not answer {w} within {self.timeout} s "
                                       f"(hung?)", agent=i)
                continue
            if kind == "launcher":
                self._check_procs(first_what)
                continue
            if kind == "lost":
                entry = out.get(key)
                raise self._lost_error(key, entry[1] if entry else first_what)
            i = key[0]
            entry = out.get(i)
            if entry is None or entry[0] != key:   # an earlier command's end, or a second answer
                continue
            if kind == "done":
                self._unanswered(i, entry[1], self.timeout, entry[3])
            elif data is not None:
                try:  # a foreign queryable on the same key may answer too: keep the valid report
                    reports[i] = _decode_report(i, data, self.run, entry[1])
                    del out[i]
                    block = False
                except RunError as exc:
                    out[i] = (*entry[:3], exc)
        if not out:
            with self._alive_cond:
                self._events = None
            self._pipe = None
        return reports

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
                pending = [self.session.get(keys.key(self.run, i, "ctl"),
                                            payload=wire.Stop(self.run).encode(), timeout=0.5)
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
        if self.session is not None:
            hosts.close_session(self.session, f"run {self.run}")  # bounded: a host may be cut off
            self.session = None


def _on_reply(events: queue.SimpleQueue, i: Any) -> Callable[[Any], None]:
    def on_reply(r: Any) -> None:
        trace.mark("ocb", i)
        events.put(("reply", i, r.ok.payload.to_bytes() if r.ok is not None else None))
    return on_reply


def _zenoh_reason(exc: BaseException | None) -> str:
    """Zenoh's error text without the Rust source location it appends."""
    text = str(exc)
    return text.split("  at /", 1)[0].split(" at /root/", 1)[0].strip()
