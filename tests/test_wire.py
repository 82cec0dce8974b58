"""Wire format: exact round trips, and malformed payloads rejected before anything runs."""

from __future__ import annotations

import msgpack
import pytest

from agent import wire
from agent.errors import WireError


def test_round_trip_is_exact() -> None:
    m = wire.StateReply("abcd1234", 123_456_789, 3, [0.1, -2.5e-300, 1e300], [1 / 3], [0.0, 1.0, 2.0])
    back = wire.decode(m.encode(), wire.StateReply, run="abcd1234")
    assert back == m
    assert back.x_hat[1] == -2.5e-300


def test_sizes_do_not_depend_on_values() -> None:
    a = wire.StateReply("abcd1234", 1, 3, [0.1, 0.2, 0.3], [0.5], [1.0, 2.0, 3.0]).encode()
    b = wire.StateReply("ffff0000", 1, 3, [1e-300, -7.0, 3e5], [-0.5], [9.0, 8.0, 7.0]).encode()
    assert len(a) == len(b)


@pytest.mark.parametrize("payload, match", [
    (b"\xc1garbage", "not msgpack"),
    (msgpack.packb({"a": 1}), "array"),
    (msgpack.packb([99, 1]), "unknown message tag"),
    (msgpack.packb([1, "run", 5, 1]), "fields"),
    (msgpack.packb([1, "run", -5, 1, 2, 0]), "t_ns"),
    (msgpack.packb([1, "run", 5, True, 2, 0]), "sender"),
    (msgpack.packb([2, "run", 5, 1, [1.0, float("nan")], [], []]), "x_hat"),
    (msgpack.packb([2, "run", 5, 1, ["__import__('os')"], [], []]), "x_hat"),
])
def test_malformed_payloads_raise_wire_error(payload: bytes, match: str) -> None:
    with pytest.raises(WireError, match=match):
        wire.decode(payload)


def test_wrong_kind_and_other_run_are_rejected() -> None:
    q = wire.StateQuery("run1", 10, 1, 2, wire.PHASE_SAMPLE).encode()
    with pytest.raises(WireError, match="expected StateReply"):
        wire.decode(q, wire.StateReply)
    with pytest.raises(WireError, match="for run 'run1'; this is run 'run2'"):
        wire.decode(q, wire.StateQuery, run="run2")


@pytest.mark.parametrize("t_ns", [0, 1, 127, 128, 255, 256, 65_535, 65_536, 2**32 - 1, 2**32, 2**40 + 3])
def test_encoded_size_is_the_length_of_the_encoding(t_ns: int) -> None:
    """The sizes the in-process transport records without encoding each message: every step of
    msgpack's int encodings around t_ns, values of any magnitude, vectors of any length."""
    for m in (wire.StateQuery("abcd1234", t_ns, 3, 12, wire.PHASE_SAMPLE),
              wire.StateQuery("abcd1234", t_ns + 1, 300, 2, wire.PHASE_SCHEDULE),
              wire.StateReply("abcd1234", t_ns, 3, [0.1, -2.5e-300, 1e300], [1 / 3], [0.0, 1.0, 2.0]),
              wire.StateReply("abcd1234", t_ns, 3, [7.0, 8.0, 9.0], [0.0], [1e-9, 5.0, -1.0]),
              wire.StateReply("r", t_ns, 200, [], [], [1.0] * 20),
              wire.Estimate("abcd1234", t_ns, 3, [1.0, 2.0])):
        assert wire.encoded_size(m) == len(m.encode()), m
        assert wire.encoded_size(m) == len(m.encode()), m   # memoised


def test_check_finite_raises_what_decode_raises() -> None:
    ok = wire.StateReply("abcd1234", 5, 3, [1e308, 1e308, 1e308], [1.0], [0.0, 1.0, 2.0])
    wire.check_finite(ok)   # the sum overflows, the values are finite
    for bad in (wire.StateReply("abcd1234", 5, 3, [0.1, float("nan"), 1.0], [1.0], [0.0, 1.0, 2.0]),
                wire.StateReply("abcd1234", 5, 3, [0.1, 0.2, 1.0], [1.0], [0.0, float("-inf"), 2.0]),
                wire.Push("abcd1234", 5, 3, 0, [1.0], [2.0], float("inf")),
                wire.Estimate("abcd1234", 5, 3, [float("inf"), float("-inf")])):
        with pytest.raises(WireError) as info:
            wire.check_finite(bad)
        with pytest.raises(WireError) as from_bytes:
            wire.decode(bad.encode())
        assert str(info.value) == str(from_bytes.value)


def test_record_wire_forms_made_without_the_records() -> None:
    """What an agent reports (`records.event_wire`, `message_wire`, `sample_wire`) is the wire
    form of the record, and reads back as it."""
    from agent.records import (EventRecord, MessageRecord, Sample, event_wire, message_wire,
                               sample_wire)

    for ev in (EventRecord(5, 3, "55", 1.5, 0.25, 0.0, 9, {"T1": 1e-3, "T2": -1.0}),
               EventRecord(5, 3, "init", 1.5, 0.25, 0.0),
               EventRecord(7, 3, "13", 1.5, 0.25, 0.5, -1, {}, 5, ((2, 2), (4, -1)))):
        w = event_wire(ev.t_ns, ev.condition, ev.p_norm, ev.e_norm, ev.eps_norm, ev.next_ns,
                       ev.details, ev.t_sample_ns, ev.ages_ns)
        assert w == ev.to_wire() and EventRecord.from_wire(3, w) == ev
    m = MessageRecord(5, 3, 4, "query", 27)
    assert message_wire(5, 3, 4, "query", 27) == m.to_wire() and MessageRecord.from_wire(m.to_wire()) == m
    s = Sample(5, [1.0], [2.0], [3.0], [4.0], [5.0])
    assert sample_wire(5, [1.0], [2.0], [3.0], [4.0], [5.0]) == s.to_wire()
    assert Sample.from_wire(s.to_wire()) == s


def test_in_process_a_non_finite_reply_fails_the_event_as_its_bytes_would(paper) -> None:
    """In-process the messages are handed over as objects, never decoded: a neighbour whose
    state is not finite still fails the querying agent's event with the error `decode` gives."""
    from orchestrator.errors import RunError
    from orchestrator.simulation import build_configs
    from orchestrator.swarm import InProcessSwarm

    sc, dz = paper
    swarm = InProcessSwarm()
    swarm.start(build_configs(sc, dz, "st", swarm.run_id))
    try:
        core2 = swarm.runtimes[2].core
        s0 = core2.seg.s0.copy()
        s0[0] = float("nan")
        core2.seg = core2.seg._replace(s0=s0)
        reply = core2.answer(wire.StateQuery(swarm.run_id, 0, 1, 2, wire.PHASE_SAMPLE))
        with pytest.raises(WireError) as from_bytes:
            wire.decode(reply.encode(), wire.StateReply, run=swarm.run_id)
        with pytest.raises(RunError) as info:
            swarm.command({1: wire.Grant(swarm.run_id, 0, []).encode()}, "Grant at t = 0 ns")
        assert info.value.agent == 1 and str(from_bytes.value) in str(info.value)
    finally:
        swarm.close()
