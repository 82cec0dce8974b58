"""Dispatch of orchestrator commands to an `AgentCore`, shared by the Zenoh process and in-process.

Every command is answered with a `Report`; an error inside the agent becomes a Report whose
``error`` names it (and ``culprit`` the neighbour at fault, when one is), so the orchestrator
fails the run with that message instead of timing out.

A command runs as a generator (`Runtime.steps`): it yields a `Collect` each time the agent needs
its neighbours' publications of one monitoring check, and returns the Report. A process answers
each `Collect` from Zenoh at once and encodes the Report (`Runtime.handle`); the in-process swarm
steps all its agents' generators in lock-step and takes the Reports as they are, so both
transports run this very code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generator

from . import wire
from .config import AgentConfig
from .core import AgentCore, Net
from .errors import AgentError, NeighbourError


@dataclass(frozen=True)
class Collect:
    """What a monitoring check waits for: the publications of ``senders`` for check ``t_ns``
    (under a network: sender k's of check ``times[k]``)."""

    t_ns: int
    senders: tuple[int, ...]
    times: tuple[int, ...] | None = None


#: A running command: yields `Collect`, is sent the publications (sender -> `wire.Estimate`),
#: returns the Report.
Steps = Generator[Collect, dict, wire.Report]

#: The messages an agent takes as commands.
COMMANDS = (wire.Init, wire.Grant, wire.Schedule, wire.Window, wire.Finish, wire.Stop, wire.Fetch,
            wire.Apply, wire.NetWindow, wire.PushStep, wire.ControlStep, wire.PlanStep)
_COMMAND_TYPES = frozenset(COMMANDS)
#: The command objects `Runtime.run_at_once` runs.
AT_ONCE = frozenset((wire.Grant, wire.Schedule))


class Runtime:
    """One agent's command loop state: the core exists once `Init` has arrived."""

    def __init__(self, agent_id: int, run: str, net: Net) -> None:
        self.agent_id = agent_id
        self.run = run
        self.net = net
        self.core: AgentCore | None = None
        self.stopped = False

    def handle(self, payload: bytes) -> bytes:
        """Run the encoded command ``payload`` to its end, collecting publications from the `Net`
        as they are needed, and return the encoded Report (never raises for a bad command)."""
        steps = self.steps(payload)
        try:
            need = next(steps)
            while True:
                try:
                    got = self.net.collect(need.t_ns, need.senders, need.times)
                except Exception as exc:  # handed to the command, which reports it
                    need = steps.throw(exc)
                else:
                    need = steps.send(got)
        except StopIteration as stop:
            report = stop.value
        try:
            return report.encode()
        except Exception as exc:  # a value msgpack cannot encode: a bug, reported as one
            return self._error(f"agent {self.agent_id}: internal error: {type(exc).__name__}: {exc}").encode()

    def steps(self, payload: bytes | wire.Message) -> Steps:
        """The command ``payload`` as a generator of the publications it waits for: its
        encoding, or (in-process, where the orchestrator made it) the command itself, which
        needs no decoding."""
        try:
            cmd = payload if type(payload) in _COMMAND_TYPES else wire.decode(payload, COMMANDS, run=self.run)
            return (yield from self._dispatch(cmd))
        except Exception as exc:
            return self._failure(exc)

    def run_at_once(self, cmd: wire.Grant | wire.Schedule) -> wire.Report:
        """Run a `Grant` or `Schedule` object (`AT_ONCE`: they never wait for publications) as
        `steps` does, without a generator (in-process); its report."""
        try:
            return self._scheduled(cmd)
        except Exception as exc:
            return self._failure(exc)

    def _scheduled(self, cmd: wire.Grant | wire.Schedule) -> wire.Report:
        """A scheduled rule's `Grant` or `Schedule` run to its report (the one place for both
        `_dispatch` and `run_at_once`)."""
        core = self._need_core()
        if type(cmd) is wire.Grant:
            core.grant(cmd.t_ns, cmd.cotriggered, self.net)
        else:
            core.schedule(cmd.t_ns, cmd.cotriggered, self.net)
        return core.take_report()

    def _failure(self, exc: Exception) -> wire.Report:
        """The error report of a command that raised ``exc``."""
        if isinstance(exc, NeighbourError):
            return self._error(str(exc), exc.neighbour)
        if isinstance(exc, AgentError):  # WireError included
            return self._error(str(exc))
        # a bug: report it rather than hang the orchestrator
        return self._error(f"agent {self.agent_id}: internal error: {type(exc).__name__}: {exc}")

    def _error(self, text: str, culprit: int = -1) -> wire.Report:
        if self.core is not None:
            return self.core.take_report(error=text, culprit=culprit)
        return wire.Report(run=self.run, agent=self.agent_id, error=text, culprit=culprit,
                           next_ns=-1, events=[], messages=[], telemetry=[])

    def _need_core(self) -> AgentCore:
        if self.core is None:
            raise AgentError(f"agent {self.agent_id}: command before Init")
        return self.core

    def _dispatch(self, cmd: wire.Message) -> Steps:
        if type(cmd) in AT_ONCE:   # the scheduled rules' commands first: most of a run's
            return self._scheduled(cmd)
        if isinstance(cmd, wire.Init):
            cfg = AgentConfig.from_wire(cmd.config)
            if cfg.agent_id != self.agent_id or cfg.run != self.run:
                raise AgentError(f"agent {self.agent_id}: Init for agent {cfg.agent_id} of run {cfg.run!r}")
            self.core = AgentCore(cfg)
            return self.core.take_report()
        if isinstance(cmd, wire.Stop):
            self.stopped = True
            return self.core.take_report() if self.core else wire.Report(
                run=self.run, agent=self.agent_id, error=None, culprit=-1, next_ns=-1,
                events=[], messages=[], telemetry=[])
        core = self._need_core()
        if isinstance(cmd, wire.Window):
            if core.mode != "monitored":
                raise AgentError(f"agent {self.agent_id}: monitoring window for a {core.mode} rule")
            for t in core.checks(cmd.t0_ns, cmd.t1_ns):
                self.net.publish(t, core.begin_check(t))
                core.end_check(t, (yield Collect(t, core.neighbour_ids)))
        elif isinstance(cmd, wire.Fetch):
            core.fetch(cmd.t_ns, cmd.targets, cmd.sent, self.net)
        elif isinstance(cmd, wire.Apply):
            core.apply(cmd.t_ns, cmd.t_sample_ns, cmd.use)
        elif isinstance(cmd, wire.NetWindow):
            if core.mode != "monitored":
                raise AgentError(f"agent {self.agent_id}: monitoring window for a {core.mode} rule")
            checks = core.checks(cmd.t0_ns, cmd.t1_ns)
            k = len(core.neighbour_ids)
            if len(cmd.use) != k * len(checks):
                raise AgentError(f"agent {self.agent_id}: window of {len(checks)} checks with "
                                 f"{len(cmd.use)} publication instants; expected {k * len(checks)}")
            for c, t in enumerate(checks):
                self.net.publish(t, core.begin_check(t))
                row = cmd.use[c * k:(c + 1) * k]
                times = {j: s for j, s in zip(core.neighbour_ids, row) if s >= 0}
                if any(s > t for s in times.values()):
                    raise AgentError(f"agent {self.agent_id}: check at {t} ns told to use a later publication")
                got = (yield Collect(t, tuple(times), tuple(times.values()))) if times else {}
                core.end_check(t, got, times)
        elif isinstance(cmd, wire.PushStep):
            core.push_step(cmd.t_ns, cmd.senders, cmd.seqs, self.net)
        elif isinstance(cmd, wire.ControlStep):
            core.control_step(cmd.t_ns, self.net)
        elif isinstance(cmd, wire.PlanStep):
            core.plan_step(cmd.t_ns)
        elif isinstance(cmd, wire.Finish):
            core.finish(cmd.t_ns)
        return core.take_report()
