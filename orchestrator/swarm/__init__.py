"""The orchestrator's view of the agents: start them, send commands, collect reports, stop them.

Two transports run the very same agent code (`agent.runtime.Runtime` over `agent.core.AgentCore`)
behind one interface, `Swarm` (`orchestrator.swarm.protocol`):

- `ZenohSwarm` (`orchestrator.swarm.zenoh`): one OS process per agent, Zenoh queries for commands
  and between agents;
- `InProcessSwarm` (`orchestrator.swarm.inprocess`): the agents as objects in this process,
  direct calls instead of Zenoh, with message sizes and results identical.

`Swarm.submit` sends commands without waiting, `Swarm.collect` takes the reports as they come,
and `Swarm.command` does both for the commands of one instant; any agent error, death or silence
raises `orchestrator.errors.RunError`.
"""

from __future__ import annotations

from .inprocess import InProcessSwarm
from .protocol import Swarm, new_run_id
from .zenoh import ZenohSwarm

__all__ = ["Swarm", "InProcessSwarm", "ZenohSwarm", "new_run_id"]
