"""Units of virtual time: integer nanoseconds, the clock's resolution, everywhere in the model."""

from __future__ import annotations

#: Nanoseconds per second.
NS = 1_000_000_000


def to_ns(seconds: float) -> int:
    """Seconds -> integer nanoseconds, rounded to the nearest (the clock's resolution)."""
    return int(round(seconds * NS))


def to_s(t_ns: int) -> float:
    """Integer nanoseconds -> seconds."""
    return t_ns / NS
