"""The agents as objects in this process: the same agent code as a process runs
(`agent.runtime.Runtime` over `agent.core.AgentCore`), with direct calls instead of Zenoh.

The message objects themselves are handed over (nothing to decode: this process built them),
with the sizes of their msgpack encodings in the records, so message sizes and results are
those of a run over Zenoh.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any, Callable

from agent import wire
from agent.config import AgentConfig
from agent.core import Answer
from agent.errors import NeighbourError
from agent.runtime import AT_ONCE, Collect, Runtime

from ..errors import RunError
from .protocol import Swarm, _check_report, new_run_id


class _InProcessNet:
    """An agent's neighbours in this process: queries are direct calls of the neighbour's core,
    publications go to the swarm's mailbox; the messages are handed over as objects, and the
    sizes recorded are those of their Zenoh payloads."""

    def __init__(self, swarm: InProcessSwarm, agent_id: int) -> None:
        self.swarm = swarm
        self.id = agent_id
        # (run, sender, target, phase, bit lengths of the query's and the reply's t_ns) -> the
        # sizes of both: all the rest of their encodings' lengths depends on (a reply's vector
        # lengths are fixed by its phase and the target's sizes; `wire.encoded_size`)
        self._sizes: dict[tuple, tuple[int, int]] = {}

    def query(self, queries: dict[int, wire.StateQuery],
              meanwhile: Callable[[], None] | None = None, at_ns: int | None = None) -> dict[int, Answer]:
        """The neighbours' answers to ``queries`` (neighbour -> query), asked of their cores."""
        if meanwhile is not None:
            meanwhile()
        out = {}
        runtimes = self.swarm.runtimes
        sizes = self._sizes
        for j, q in queries.items():
            core = runtimes[j].core
            if core is None:
                raise NeighbourError(f"agent {j} is not initialised", j)
            a = core.answer_arrays(q, at_ns)
            r = a[0]
            key = (q.run, q.sender, j, q.phase, q.t_ns.bit_length(), r.t_ns.bit_length())
            nbytes = sizes.get(key)
            if nbytes is None:
                nbytes = sizes[key] = (wire.encoded_size(q), wire.encoded_size(r))
            out[j] = Answer(r, nbytes[0], nbytes[1], a[1:])
        return out

    def publish(self, t_ns: int, msg: wire.Estimate) -> None:
        """Post this agent's estimate of ``t_ns`` in the mailbox."""
        self.swarm.mailbox[t_ns, self.id] = msg

    def collect(self, t_ns: int, senders: tuple[int, ...],
                times: tuple[int, ...] | None = None) -> dict[int, wire.Estimate]:
        """The estimates of ``senders`` for ``t_ns`` (or each for its own of ``times``)."""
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
        """Post this agent's push number ``seq``."""
        self.swarm.pushbox[seq, self.id] = msg

    def collect_pushes(self, wants: list[tuple[int, int]]) -> dict[tuple[int, int], wire.Push]:
        """The pushes ``wants`` names as (sender, seq)."""
        box = self.swarm.pushbox
        missing = [(j, s) for j, s in wants if (s, j) not in box]
        if missing:
            raise NeighbourError(f"agent {self.id}: no push {missing[0][1]} of neighbour "
                                 f"{missing[0][0]}", missing[0][0])
        return {(j, s): box[s, j] for j, s in wants}


class InProcessSwarm(Swarm):
    """All agents in this process, each behind its own `Runtime` as in a process.

    `submit` runs its commands at once, in agent-id order, stepped in lock-step at every
    monitoring check: each one publishes and waits (`agent.runtime.Collect`) until all have
    published. `collect` hands over the reports of what was submitted and not yet collected.
    """

    transport = "inprocess"
    #: Commands may be handed over as message objects (made in this process: not decoded).
    takes_messages = True

    def __init__(self, run_id: str | None = None) -> None:
        self.run_id = run_id or new_run_id()
        self.runtimes: dict[int, Runtime] = {}
        self.mailbox: dict[tuple[int, int], wire.Estimate] = {}   # (t_ns, sender) -> publication
        # under a network: (receiver, sender) -> the newest publication the receiver used
        self.used: dict[tuple[int, int], int] = {}
        self.pushbox: dict[tuple[int, int], wire.Push] = {}   # (seq, sender) -> push (predictive rules)
        self._done: dict[int, wire.Report] = {}   # reports submitted and not yet collected

    def start(self, configs: list[AgentConfig]) -> None:
        for cfg in configs:
            self.runtimes[cfg.agent_id] = Runtime(cfg.agent_id, self.run_id,
                                                  _InProcessNet(self, cfg.agent_id))
        self.command({c.agent_id: wire.Init(self.run_id, c.to_wire()).encode() for c in configs}, "Init")

    def submit(self, commands: dict[int, bytes | wire.Message], what: str) -> None:
        busy = sorted(set(commands) & self._done.keys())
        if busy:
            raise RunError(f"{what}: agents {busy} have a report not yet collected; expected "
                           f"one command per agent at a time", agent=busy[0])
        self._done.update(self._run(commands, what))

    def collect(self, agents: Collection[int] | None = None) -> dict[int, wire.Report]:
        done = self._done
        ids = list(done) if agents is None else [i for i in done if i in agents]
        if not ids:
            raise RunError(f"collect: no command of {'any agent' if agents is None else f'agents {sorted(agents)}'} "
                           f"is outstanding; expected a submit before it")
        return {i: done.pop(i) for i in ids}

    def _run(self, commands: dict[int, bytes | wire.Message], what: str) -> dict[int, wire.Report]:
        """Run ``commands`` to their ends in lock-step; their checked reports in agent order."""
        if not self.used and all(type(c) in AT_ONCE for c in commands.values()):
            # none waits for publications: each runs to its end at once, in agent order
            runtimes = self.runtimes
            reports = {i: runtimes[i].run_at_once(commands[i]) for i in sorted(commands)}
            return {i: _check_report(i, rep, what) for i, rep in reports.items()}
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
        self._done.clear()


def _throw(steps: Any, exc: BaseException) -> wire.Report:
    """Hand ``exc`` to a running command; it answers with its error report."""
    try:
        steps.throw(exc)
    except StopIteration as stop:
        return stop.value
    raise RunError("a command went on after an error was handed to it")
