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
