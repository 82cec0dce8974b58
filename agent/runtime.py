"""Dispatch of orchestrator commands to an `AgentCore`, shared by the Zenoh process and in-process.

Every command is answered with a `Report`; an error inside the agent becomes a Report whose
``error`` names it, so the orchestrator fails the run with that message instead of timing out.
"""

from __future__ import annotations

from . import wire
from .config import AgentConfig
from .core import AgentCore, Net
from .errors import AgentError


class Runtime:
    """One agent's command loop state: the core exists once `Init` has arrived."""

    def __init__(self, agent_id: int, run: str, net: Net) -> None:
        self.agent_id = agent_id
        self.run = run
        self.net = net
        self.core: AgentCore | None = None
        self.stopped = False

    def _need_core(self) -> AgentCore:
        if self.core is None:
            raise AgentError(f"agent {self.agent_id}: command before Init")
        return self.core

    def handle(self, payload: bytes) -> bytes:
        """Run one command and return the encoded Report (never raises for a bad command)."""
        try:
            cmd = wire.decode(payload, (wire.Init, wire.Grant, wire.Schedule, wire.Window,
                                        wire.Finish, wire.Stop), run=self.run)
            return self._dispatch(cmd)
        except AgentError as exc:  # WireError included
            return self._error(str(exc))
        except Exception as exc:  # a bug: report it rather than hang the orchestrator
            return self._error(f"agent {self.agent_id}: internal error: {type(exc).__name__}: {exc}")

    def _error(self, text: str) -> bytes:
        if self.core is not None:
            return self.core.take_report(error=text)
        return wire.Report(self.run, self.agent_id, text, -1, [], [], []).encode()

    def _dispatch(self, cmd: wire.Message) -> bytes:
        if isinstance(cmd, wire.Init):
            cfg = AgentConfig.from_wire(cmd.config)
            if cfg.agent_id != self.agent_id or cfg.run != self.run:
                raise AgentError(f"agent {self.agent_id}: Init for agent {cfg.agent_id} of run {cfg.run!r}")
            self.core = AgentCore(cfg)
            return self.core.take_report()
        if isinstance(cmd, wire.Stop):
            self.stopped = True
            return self.core.take_report() if self.core else wire.Report(
                self.run, self.agent_id, None, -1, [], [], []).encode()
        core = self._need_core()
        if isinstance(cmd, wire.Grant):
            core.grant(cmd.t_ns, cmd.cotriggered, self.net)
        elif isinstance(cmd, wire.Schedule):
            core.schedule(cmd.t_ns, cmd.cotriggered, self.net)
        elif isinstance(cmd, wire.Window):
            if core.mode != "monitored":
                raise AgentError(f"agent {self.agent_id}: monitoring window for a {core.mode} rule")
            for t in core.checks(cmd.t0_ns, cmd.t1_ns):
                self.net.publish(core.begin_check(t))
                core.end_check(t, self.net.collect(t, core.neighbour_ids))
        elif isinstance(cmd, wire.Finish):
            core.finish(cmd.t_ns)
        return core.take_report()
