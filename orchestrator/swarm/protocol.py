"""The one interface of a swarm, whatever its transport: start the agents, send them commands,
take their reports, stop them.

Every transport implements `Swarm.submit` (send without waiting) and `Swarm.collect` (the reports
that have come, at least one) natively; `Swarm.command`, which waits for every answer, is the
same for all of them and written once, here.
"""

from __future__ import annotations

import secrets
from collections.abc import Collection, Iterable
from typing import Protocol

from agent import wire
from agent.config import AgentConfig

from ..errors import RunError


def new_run_id() -> str:
    """A fresh run id: 8 hex digits (fixed length, so payload sizes do not depend on it)."""
    return secrets.token_hex(4)


class Swarm(Protocol):
    """Where a run's agents live: `ZenohSwarm` (processes) or `InProcessSwarm` (objects).

    A command is one agent's encoded message; ``what`` names the step in errors ("Grant at t =
    5 ns"). Any agent error, death or silence raises `RunError`, naming the agent.
    """

    run_id: str
    transport: str

    def start(self, configs: list[AgentConfig]) -> None:
        """Start the agents of ``configs`` and send each its Init."""
        ...

    def submit(self, commands: dict[int, bytes], what: str) -> None:
        """Send ``commands`` (agent -> command) without waiting for their reports. An agent may
        have one command outstanding at a time."""
        ...

    def collect(self, agents: Collection[int] | None = None) -> dict[int, wire.Report]:
        """Wait until at least one submitted command (of ``agents``, if given) is answered; the
        reports that came (of ``agents``: the others' are kept for a later collect)."""
        ...

    def close(self) -> None:
        """Stop every agent and release what the swarm holds."""
        ...

    def command(self, commands: dict[int, bytes], what: str) -> dict[int, wire.Report]:
        """Run ``commands`` and return every agent's report, in agent order. Commands submitted
        before to other agents may stay outstanding: their reports are kept for `collect`."""
        self.submit(commands, what)
        return gather(self, commands, what)


def gather(swarm: Swarm, agents: Iterable[int], what: str) -> dict[int, wire.Report]:
    """Collect from ``swarm`` until each of ``agents`` has answered ``what`` (its command
    submitted); their reports in agent order."""
    want = set(agents)
    out: dict[int, wire.Report] = {}
    while len(out) < len(want):
        got = swarm.collect(want - out.keys())
        stray = sorted(set(got) - want)
        if stray:
            raise RunError(f"{what}: collect returned a report of agent {stray[0]}; expected "
                           f"only those of agents {sorted(want - out.keys())}", agent=stray[0])
        out.update(got)
    return dict(sorted(out.items()))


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
