"""The hot path of a log's recording against the slow one it replaces: the same bytes.

- `agent.records.event_json`, `message_json`, `state_json` format a record's log bytes directly
  from its fields; `dumps(record.to_json())` is the definition they must match byte for byte
  (floats of every magnitude, ints, None, the bound and clamp fields, the fallbacks);
- `orchestrator.log.packing.PackingWriter.add_messages` packs message records by hand; the
  mcap library's own `Writer.add_message` of the same messages must give the same file.
"""

from __future__ import annotations

import io
import math
import random

import pytest
from mcap.writer import CompressionType, Writer

from agent.records import (FATES, EventRecord, MessageRecord, StateRecord, dumps, event_json,
                           event_record_json, message_json, state_json)
from orchestrator.log.packing import PackingWriter


def _float(rng: random.Random) -> float:
    """A float of any magnitude and sign (repr switches to exponent form below 1e-4, at 1e16)."""
    return rng.choice([-1.0, 1.0]) * rng.random() * 10.0 ** rng.randint(-30, 30)


def test_event_json_is_dumps_of_the_record():
    rng = random.Random(3)
    for k in range(3000):
        t = rng.randint(0, 2 * 10**9)
        nxt = -1 if k % 7 == 0 else t + rng.randint(0, 10**8)
        details = {"T1": _float(rng), "T2": -1.0 if k % 5 == 0 else _float(rng),
                   "phi1": _float(rng), "clamped": float(rng.randint(0, 3))}
        if k % 11 == 0:
            details = {"T1": abs(_float(rng)), "T_local": abs(_float(rng))}
        if k % 13 == 0:
            details = {}
        v = [t, rng.choice(["init", "55", "58", "13"]), abs(_float(rng)), abs(_float(rng)),
             abs(_float(rng)), nxt, details]
        assert event_json(4, v) == dumps(EventRecord.from_wire(4, v).to_json()), v


def test_event_json_falls_back_on_values_it_does_not_format():
    v = [1000, "55", 1, True, 2.5, 2000, {"T1": 1e-3, "T2": 2e-3, "n": 7}]   # an int, a bool
    assert event_json(1, v) == dumps(EventRecord.from_wire(1, v).to_json())
    net = [1000, "55", 1.0, 2.0, 3.0, 2000, {}, 900, [[2, 100], [3, -1]]]   # under a network
    assert event_json(1, net) == dumps(EventRecord.from_wire(1, net).to_json())
    with pytest.raises(ValueError):   # JSON has no infinity: refused as dumps refuses it
        event_json(1, [1000, "55", math.inf, 2.0, 3.0, 2000, {}])


def test_message_and_state_json_are_dumps_of_the_records():
    rng = random.Random(5)
    for _ in range(2000):
        v = [rng.randint(0, 2 * 10**9), rng.randint(1, 64), rng.randint(1, 64),
             rng.choice(["query", "reply", "publication", "push"]), rng.randint(1, 500)]
        assert message_json(v) == dumps(MessageRecord.from_wire(v).to_json())
        fields = (rng.randint(0, 2 * 10**9), rng.randint(1, 64),
                  [_float(rng) for _ in range(3)], [_float(rng) for _ in range(3)],
                  [_float(rng) for _ in range(3)], abs(_float(rng)), abs(_float(rng)),
                  abs(_float(rng)))
        assert state_json(*fields) == dumps(StateRecord(*fields).to_json())
    fated = [10, 1, 2, "query", 40, 12, "lost", True]
    assert message_json(fated) == dumps(MessageRecord.from_wire(fated).to_json())


def test_network_records_are_dumps_of_the_records():
    """Under a network: a message's fate, arrival and re-send, an event's sample instant and
    ages (the `Recorder` writes these typed records), directly as `dumps` writes them."""
    rng = random.Random(7)
    for k in range(2000):
        t = rng.randint(0, 2 * 10**9)
        m = MessageRecord(t, rng.randint(1, 64), rng.randint(1, 64),
                          rng.choice(["query", "reply", "publication", "push"]), rng.randint(1, 500),
                          -1 if k % 3 == 0 else t + rng.randint(0, 10**7), rng.choice(FATES),
                          k % 4 == 0)
        assert m.json_bytes() == dumps(m.to_json()), m
        ages = tuple((j, rng.choice([-1, rng.randint(0, 10**7)])) for j in range(1, rng.randint(1, 5)))
        nxt = -1 if k % 2 else t + rng.randint(0, 10**8)
        details = {"eps_watched": abs(_float(rng))} if nxt < 0 else \
            {"T1": abs(_float(rng)), "T2": abs(_float(rng)), "clamped": float(rng.randint(0, 2))}
        ev = EventRecord(t, rng.randint(1, 64), rng.choice(["13", "14", "55", "58"]),
                         abs(_float(rng)), abs(_float(rng)), abs(_float(rng)), nxt, details,
                         t - rng.randint(0, 10**6), ages)
        want = dumps(ev.to_json())
        assert event_record_json(ev) == want, ev
        assert event_json(ev.agent, ev.to_wire()) == want, ev
    odd = MessageRecord(10, 1, 2, "query", 40, 12, "delivered", 1)   # an int for resent
    assert odd.json_bytes() == dumps(odd.to_json()) == b'{"t":1e-08,"t_ns":10,"sender":1,' \
        b'"receiver":2,"kind":"query","bytes":40,"fate":"delivered","arrival_ns":12,"resent":true}'


def _file(cls: type, batched: bool, msgs: list[tuple[int, int, bytes]]) -> bytes:
    f = io.BytesIO()
    w = cls(f, chunk_size=32 * 1024, compression=CompressionType.ZSTD, enable_crcs=True,
            enable_data_crcs=True)
    w.start(profile="p", library="l")
    s = w.register_schema("s", "jsonschema", b"{}")
    for i in range(5):
        w.register_channel(f"/c{i}", "json", s)
    if batched:
        for k in range(0, len(msgs), 501):
            w.add_messages(msgs[k:k + 501])
            if k % 5010 == 0:
                w.flush()   # a chunk closed by the writer thread's clock, mid-way
    else:
        for k in range(0, len(msgs), 501):
            for c, t, d in msgs[k:k + 501]:
                w.add_message(c, log_time=t, data=d, publish_time=t)
            if k % 5010 == 0:
                w.flush()
    w.finish()
    return f.getvalue()


def test_packing_writer_writes_the_file_the_library_writes():
    rng = random.Random(7)
    msgs = [(rng.randint(1, 5), rng.randint(0, 10**9), bytes(rng.randint(0, 200)))
            for _ in range(20000)]
    a, b = _file(Writer, False, msgs), _file(PackingWriter, True, msgs)
    assert len(a) > 32 * 1024 * 4   # several chunks
    assert a == b
