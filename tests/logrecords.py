"""Helpers of the tests that read logs back: the typed records, and the raw content."""

from __future__ import annotations

from pathlib import Path

from agent.records import EventRecord, MessageRecord
from orchestrator.log import Log


def records(path: Path) -> tuple[list[EventRecord], list[MessageRecord]]:
    """The event and message records of a log, in file order."""
    evs, msgs = [], []
    for r in Log(path).typed_records():
        if type(r) is EventRecord:
            evs.append(r)
        elif type(r) is MessageRecord:
            msgs.append(r)
    return evs, msgs


def content(path: Path) -> list[tuple]:
    """Every record of a log as (topic, log time, data), in file order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]
