"""The typed events of virtual time, and the order of work inside one instant.

Every event is due at an instant (integer nanoseconds) and belongs to a `Phase`: within one
instant, work runs phase by phase in the order declared here, once for every protocol
(super-dense time, as mosaik's `TieredTime`): agents sample, queries are delivered, replies
arrive, reply timeouts expire, controls are applied, pushes are taken, control events fire, and
last every agent that took part plans its next instant. An event scheduled at the current instant
in an earlier phase than the one running (a push that a control event at t sends, arriving at t)
opens a further micro-step of that instant; time itself never goes back.

Events are frozen dataclasses; their phase is a class attribute, declared once.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar


class Phase(IntEnum):
    """The order of work inside one instant."""

    SAMPLE = 0        # an agent samples (a grant, a window of monitoring checks)
    DELIVERY = 1      # a query reaches its target, which answers
    ARRIVAL = 2       # a reply reaches its querier
    TIMEOUT = 3       # a querier stops waiting for its replies
    APPLICATION = 4   # a querier applies its new control
    PUSH = 5          # an agent takes the pushes that reach it, and pushes if it must
    CONTROL = 6       # an agent whose inputs changed checks its triggers
    PLANNING = 7      # an agent plans its next instant


@dataclass(frozen=True, slots=True)
class Event:
    """Something due at an instant; ``agent`` is the agent it happens to (0: every agent)."""

    PHASE: ClassVar[Phase]
    agent: int


@dataclass(frozen=True, slots=True)
class Sample(Event):
    """Agent ``agent``'s instant has come: it samples p_i (a scheduled rule's t_k)."""

    PHASE: ClassVar[Phase] = Phase.SAMPLE


@dataclass(frozen=True, slots=True)
class Checks(Event):
    """A window of monitoring checks of every agent, from this instant to ``until_ns``."""

    PHASE: ClassVar[Phase] = Phase.SAMPLE
    until_ns: int = 0


@dataclass(frozen=True, slots=True)
class Delivery(Event):
    """The query ``agent`` sent to ``target`` at ``sent_ns`` (in its round ``round_id``) reaches
    ``target``, which answers with its state at this instant."""

    PHASE: ClassVar[Phase] = Phase.DELIVERY
    target: int = 0
    sent_ns: int = 0
    round_id: int = 0


@dataclass(frozen=True, slots=True)
class Arrival(Event):
    """The reply of ``sender``, made at ``answered_ns`` for round ``round_id``, reaches ``agent``."""

    PHASE: ClassVar[Phase] = Phase.ARRIVAL
    sender: int = 0
    answered_ns: int = 0
    round_id: int = 0


@dataclass(frozen=True, slots=True)
class Timeout(Event):
    """``agent`` stops waiting for the replies of try ``attempt`` of round ``round_id``."""

    PHASE: ClassVar[Phase] = Phase.TIMEOUT
    round_id: int = 0
    attempt: int = 0


@dataclass(frozen=True, slots=True)
class Application(Event):
    """``agent`` applies its new control with the replies it holds."""

    PHASE: ClassVar[Phase] = Phase.APPLICATION


@dataclass(frozen=True, slots=True)
class Due(Event):
    """``agent``'s planned instant has come (a predictive rule): it joins this instant's pushes."""

    PHASE: ClassVar[Phase] = Phase.PUSH


@dataclass(frozen=True, slots=True)
class PushArrival(Event):
    """Push ``seq`` of ``sender`` reaches ``agent``."""

    PHASE: ClassVar[Phase] = Phase.PUSH
    sender: int = 0
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Control(Event):
    """``agent``'s inputs changed at this instant: it checks its triggers."""

    PHASE: ClassVar[Phase] = Phase.CONTROL


@dataclass(frozen=True, slots=True)
class Planning(Event):
    """``agent`` plans its next instant (after every sample and push of this instant)."""

    PHASE: ClassVar[Phase] = Phase.PLANNING
