"""Links between agents: ideal, or the network model in virtual time (docs/network.md).

A message's fate and arrival are decided where it is sent, by `Links.send`, and travel with it
as its typed `MessageRecord` (SimPy's latency example: the cable sits between send and receive;
nobody rewrites a message afterwards). What an agent reports it sent is checked against those
records in one place, `match_sent`.
"""

from __future__ import annotations

import heapq
from typing import Iterable

from agent.records import MessageRecord

from ..errors import RunError
from ..network import Network, NetworkSpec


class IdealLinks:
    """Every message arrives at the instant it is sent; its record has no fate."""

    ideal = True

    def send(self, t_ns: int, sender: int, receiver: int, kind: str, nbytes: int,
             resent: bool = False) -> MessageRecord:
        return MessageRecord(t_ns, sender, receiver, kind, nbytes)

    def send_all(self, t_ns: int, sender: int, receivers: Iterable[int], kind: str,
                 nbytes: int) -> list[MessageRecord]:
        """`send` to each of ``receivers``, in their order."""
        return [MessageRecord(t_ns, sender, r, kind, nbytes) for r in receivers]


class NetworkLinks:
    """The network model: delays, losses, outages, bandwidth (`orchestrator.network.Network`)."""

    ideal = False

    def __init__(self, spec: NetworkSpec) -> None:
        self.net = Network(spec)
        self._fate = self.net.fate

    def send(self, t_ns: int, sender: int, receiver: int, kind: str, nbytes: int,
             resent: bool = False) -> MessageRecord:
        arrival, fate, _ = self._fate(t_ns, sender, receiver, nbytes)
        return MessageRecord(t_ns, sender, receiver, kind, nbytes, arrival, fate, resent)

    def send_all(self, t_ns: int, sender: int, receivers: Iterable[int], kind: str,
                 nbytes: int) -> list[MessageRecord]:
        """`send` to each of ``receivers``, in their order."""
        out = []
        fate_of, record = self._fate, MessageRecord
        for r in receivers:
            arrival, fate, _ = fate_of(t_ns, sender, r, nbytes)
            out.append(record(t_ns, sender, r, kind, nbytes, arrival, fate, False))
        return out


Links = IdealLinks | NetworkLinks


def arrival_of(m: MessageRecord) -> int:
    """When ``m`` reaches its receiver; -1 when it never does."""
    return m.arrival_ns if m.fate else m.t_ns


def match_sent(agent: int, reported: Iterable[MessageRecord], sent: Iterable[MessageRecord],
               what: str) -> list[MessageRecord]:
    """The links' records of the messages agent ``agent`` reports (in its order), checked to be
    exactly those the orchestrator put on the links for it (``sent``), each once."""
    expected = {(m.t_ns, m.sender, m.receiver, m.kind, m.nbytes): m for m in sent}
    out = []
    for m in reported:
        key = (m.t_ns, m.sender, m.receiver, m.kind, m.nbytes)
        link = expected.pop(key, None)
        if link is None:
            raise RunError(f"agent {agent} reported a {m.kind} of {m.nbytes} B from {m.sender} to "
                           f"{m.receiver} at {m.t_ns} ns in {what}; the links carried no such "
                           f"message", agent=agent)
        out.append(link)
    if expected:
        m = next(iter(expected.values()))
        raise RunError(f"agent {agent} did not report the {m.kind} of {m.nbytes} B from "
                       f"{m.sender} to {m.receiver} at {m.t_ns} ns in {what} (and "
                       f"{len(expected) - 1} more)", agent=agent)
    return out


def match_sent_wire(agent: int, reported: list, sent: list[MessageRecord], what: str) -> list[MessageRecord]:
    """`match_sent` of the wire forms an agent reports (`agent.records.message_wire`); when they
    are the links' records in their order, as the agents make them, that is ``sent`` itself."""
    if reported == [[m.t_ns, m.sender, m.receiver, m.kind, m.nbytes] for m in sent]:
        return sent
    return match_sent(agent, (MessageRecord.from_wire(v) for v in reported), sent, what)


class Mailbox:
    """What each receiver holds of each sender's publications: the newest one that has arrived.

    A publication is posted when it is sent (its arrival is then known); `newest` gives, for a
    receiver, a sender and an instant, the send instant of the newest publication arrived by
    then (-1: none yet). Publications still under way wait in arrival order, per link; an older
    one arriving after a newer one is ignored."""

    def __init__(self, pairs: Iterable[tuple[int, int]]) -> None:
        self._under_way: dict[tuple[int, int], list[tuple[int, int]]] = {p: [] for p in pairs}
        self._newest: dict[tuple[int, int], int] = dict.fromkeys(self._under_way, -1)

    def post(self, m: MessageRecord) -> None:
        """``m`` (sent by ``m.sender`` to ``m.receiver``) is on its link."""
        if (a := arrival_of(m)) >= 0:
            heapq.heappush(self._under_way[m.receiver, m.sender], (a, m.t_ns))

    def post_all(self, ms: Iterable[MessageRecord]) -> None:
        """`post` each of ``ms``."""
        under_way, push = self._under_way, heapq.heappush
        for m in ms:
            if (a := m.arrival_ns if m.fate else m.t_ns) >= 0:
                push(under_way[m.receiver, m.sender], (a, m.t_ns))

    def newest(self, receiver: int, sender: int, t_ns: int) -> int:
        """The send instant of the newest publication of ``sender`` at ``receiver`` by ``t_ns``
        (asked in increasing ``t_ns``)."""
        key = (receiver, sender)
        heap = self._under_way[key]
        newest = self._newest[key]
        while heap and heap[0][0] <= t_ns:
            _, s = heapq.heappop(heap)
            if s > newest:
                newest = s
        self._newest[key] = newest
        return newest

    def newest_all(self, receiver: int, senders: Iterable[int], t_ns: int) -> list[int]:
        """`newest` of each of ``senders``, in their order."""
        under_way, known, pop = self._under_way, self._newest, heapq.heappop
        out = []
        for sender in senders:
            key = (receiver, sender)
            heap = under_way[key]
            newest = known[key]
            if heap and heap[0][0] <= t_ns:
                while heap and heap[0][0] <= t_ns:
                    s = pop(heap)[1]
                    if s > newest:
                        newest = s
                known[key] = newest
            out.append(newest)
        return out
