"""Zenoh key expressions of a run. Every key is built here, nowhere else."""

from __future__ import annotations


def key(run: str, agent: int | str, what: str) -> str:
    """``cosim/<run>/agent/<i>/<what>``: ``state`` (queryable), ``ctl`` (commands), ``est`` (ET)."""
    return f"cosim/{run}/agent/{agent}/{what}"


def alive(run: str, agent: int | str) -> str:
    """Liveliness token of an agent; ``alive(run, '*')`` matches every agent of the run."""
    return f"cosim/{run}/alive/{agent}"


def orchestrator_alive(run: str) -> str:
    """Liveliness token of the orchestrator of a run: agents exit when it disappears."""
    return f"cosim/{run}/orchestrator"


def host(run: str, name: str, agents: tuple[int, ...] | str) -> str:
    """Liveliness token of a host command (``python -m orchestrator host``) and the agents it
    started: ``cosim/<run>/host/<name>/3_4_7``; ``host(run, '*', '*')`` matches every host."""
    ids = agents if isinstance(agents, str) else "_".join(str(i) for i in agents)
    return f"cosim/{run}/host/{name}/{ids}"


def replay(run: str, channel: str) -> str:
    """Where `replay --publish` republishes a recorded channel (``/agent_3/event`` -> ``.../agent_3/event``)."""
    return f"cosim/{run}/replay/{channel.strip('/')}"
