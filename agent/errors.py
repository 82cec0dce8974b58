"""Exceptions of the agent package: one base class, messages that name the bad value."""

from __future__ import annotations


class AgentError(Exception):
    """Base class of every error the agent package raises on purpose."""


class ExpressionError(AgentError):
    """A formation expression is not in the safe expression language, or cannot be evaluated."""


class NeighbourError(AgentError):
    """A neighbour did not answer (or published nothing) in time: ``neighbour`` is to blame."""

    def __init__(self, message: str, neighbour: int) -> None:
        super().__init__(message)
        self.neighbour = neighbour


class WireError(AgentError):
    """A payload received over the wire is malformed, of the wrong shape, or for another run."""


class RuleError(AgentError):
    """A triggering rule is unknown, badly declared, given a bad parameter, or answered outside
    what it declares (see `agent.rules`)."""
