"""Exceptions of the agent package: one base class, messages that name the bad value."""

from __future__ import annotations


class AgentError(Exception):
    """Base class of every error the agent package raises on purpose."""


class ExpressionError(AgentError):
    """A formation expression is not in the safe expression language, or cannot be evaluated."""


class WireError(AgentError):
    """A payload received over the wire is malformed, of the wrong shape, or for another run."""
