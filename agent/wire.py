"""Wire format: one frozen dataclass per message kind, msgpack-encoded as ``[tag, field, ...]``.

Everything received is decoded by `decode`, which checks the tag, the number of fields and every
field's type before a message object exists; a malformed payload raises `WireError` and is never
executed. Float vectors travel as msgpack float64, so a round trip is exact and the in-process and
Zenoh transports compute bit-identical results.

Agent-to-agent kinds (counted as messages): `StateQuery`, `StateReply`, `Estimate`.
Orchestrator commands and their `Report` are control traffic, counted apart.

A message object built in this process (the in-process transport hands objects over, not bytes)
needs no decoding; `check_finite` raises for it the one `WireError` our own code can cause, a
non-finite float, exactly as `decode` would for its bytes.
"""

from __future__ import annotations

import math
import operator
import threading
from dataclasses import dataclass, fields
from typing import Any, Callable, ClassVar

import msgpack

from .errors import WireError

# Phases of a self-triggered state query (docs/paper.md, "Same instant"): at a grant the agent samples
# (x_hat_j, eps_j, and p_j as held *before* any sampling at t); when neighbours sampled at the same
# instant it asks them again, after every agent sampled, for the p_j they now hold.
PHASE_SAMPLE = 0
PHASE_SCHEDULE = 1



def _floats(v: Any) -> bool:
    return (type(v) is list and len(v) <= 4096 and list(map(type, v)).count(float) == len(v)
            and all(map(math.isfinite, v)))


def _ints(v: Any) -> bool:
    return type(v) is list and len(v) <= 65536 and all(type(x) is int for x in v)


#: Field validators by kind. ``type(x) is int`` also rejects bool, a subclass of int.
_CHECKS: dict[str, Any] = {
    "str": lambda v: type(v) is str and len(v) <= 256,
    "int": lambda v: type(v) is int,
    "nat": lambda v: type(v) is int and v >= 0,
    "bool": lambda v: type(v) is bool,
    "floats": _floats,
    "ints": _ints,
    "list": lambda v: type(v) is list,
    "map": lambda v: type(v) is dict,
    "opt_str": lambda v: v is None or type(v) is str,
    "float": lambda v: type(v) is float and math.isfinite(v),
}


def _check(kind: str, v: Any) -> bool:
    return _CHECKS[kind](v)


class Message:
    """Base of wire messages: subclasses are frozen dataclasses with TAG and SPEC."""

    TAG: ClassVar[int]
    SPEC: ClassVar[tuple[str, ...]]

    def encode(self) -> bytes:
        return _packer().pack([self.TAG, *_VALUES[self.TAG](self)])


_REGISTRY: dict[int, type[Message]] = {}
_NAMES: dict[int, tuple[str, ...]] = {}
_VALUES: dict[int, Callable[[Any], tuple]] = {}        # tag -> the field values of a message, in order
_FLOAT_FIELDS: dict[int, Callable[[Any], tuple]] = {}  # tag -> its float and float-list fields
_VALIDATORS: dict[int, tuple[tuple[str, str, Any], ...]] = {}
_OKS: dict[int, tuple[Callable[[Any], bool], ...]] = {}   # tag -> the validators alone, in order
_unpack = msgpack.unpackb
_local = threading.local()


def _packer() -> msgpack.Packer:
    """This thread's Packer: one made per message cost a third of an encode, and a shared one
    is not thread-safe (an agent encodes in its main thread and in Zenoh's callback threads)."""
    try:
        return _local.packer
    except AttributeError:
        p = _local.packer = msgpack.Packer(use_bin_type=True)
        return p


def _getter(names: tuple[str, ...]) -> Callable[[Any], tuple]:
    """The values of ``names`` of an object, as a tuple (also for one name, or none)."""
    if len(names) > 1:
        return operator.attrgetter(*names)
    if names:
        one = operator.attrgetter(names[0])
        return lambda m: (one(m),)
    return lambda m: ()


def _register(cls: type[Message]) -> type[Message]:
    assert cls.TAG not in _REGISTRY
    names = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
    assert len(cls.SPEC) == len(names), cls
    _REGISTRY[cls.TAG] = cls
    _NAMES[cls.TAG] = names
    _VALUES[cls.TAG] = _getter(names)
    _FLOAT_FIELDS[cls.TAG] = _getter(tuple(n for n, k in zip(names, cls.SPEC) if k in ("float", "floats")))
    _VALIDATORS[cls.TAG] = tuple((n, k, _CHECKS[k]) for n, k in zip(names, cls.SPEC))
    _OKS[cls.TAG] = tuple(_CHECKS[k] for k in cls.SPEC)
    return cls


@_register
@dataclass(frozen=True)
class StateQuery(Message):
    """Agent ``sender`` asks agent ``target`` for its state at virtual time ``t_ns``."""

    TAG: ClassVar[int] = 1
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "int", "int", "nat")
    run: str
    t_ns: int
    sender: int
    target: int
    phase: int


@_register
@dataclass(frozen=True)
class StateReply(Message):
    """x_hat_j(t), eps_j(t) (empty in the schedule phase) and the p_j agent j holds."""

    TAG: ClassVar[int] = 2
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "int", "floats", "floats", "floats")
    run: str
    t_ns: int
    sender: int
    x_hat: list
    eps: list
    p: list


@_register
@dataclass(frozen=True)
class Estimate(Message):
    """Event-triggered baseline: agent ``sender`` publishes x_hat at a monitoring check."""

    TAG: ClassVar[int] = 3
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "int", "floats")
    run: str
    t_ns: int
    sender: int
    x_hat: list


@_register
@dataclass(frozen=True)
class Push(Message):
    """Predictive rules: agent ``sender`` tells its neighbours z = x_hat - h, the control part
    u_c = alpha K p_i(t_k) and ||p_i(t_k)|| it holds at ``t_ns``, its ``seq``-th push (from 0)."""

    TAG: ClassVar[int] = 4
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "int", "nat", "floats", "floats", "float")
    run: str
    t_ns: int
    sender: int
    seq: int
    z: list
    u_c: list
    p_norm: float


@_register
@dataclass(frozen=True)
class Init(Message):
    """Orchestrator -> agent: the agent's whole configuration (see `agent.config.AgentConfig`)."""

    TAG: ClassVar[int] = 10
    SPEC: ClassVar[tuple[str, ...]] = ("str", "map")
    run: str
    config: dict


@_register
@dataclass(frozen=True)
class Grant(Message):
    """Self-scheduled rules: run your event at ``t_ns``. ``cotriggered`` lists the neighbours that
    sample at the same instant; when it is not empty the agent only samples and waits for a
    `Schedule` (all sample, then all schedule)."""

    TAG: ClassVar[int] = 11
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "ints")
    run: str
    t_ns: int
    cotriggered: list


@_register
@dataclass(frozen=True)
class Schedule(Message):
    """Second phase of a same-instant event: ask ``cotriggered`` again for p_j, then schedule."""

    TAG: ClassVar[int] = 12
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "ints")
    run: str
    t_ns: int
    cotriggered: list


@_register
@dataclass(frozen=True)
class Window(Message):
    """Monitored rules: run the checks at t0_ns, t0_ns + h, ... below t1_ns."""

    TAG: ClassVar[int] = 13
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "nat")
    run: str
    t0_ns: int
    t1_ns: int


@_register
@dataclass(frozen=True)
class Fetch(Message):
    """Under a network, scheduled rules: your queries sent at ``sent[k]`` reach ``targets[k]``
    now, at ``t_ns``; ask them (they answer with their state at ``t_ns``) and hold the replies
    until told to apply."""

    TAG: ClassVar[int] = 16
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "ints", "ints")
    run: str
    t_ns: int
    targets: list
    sent: list


@_register
@dataclass(frozen=True)
class Apply(Message):
    """Under a network, scheduled rules: the event asked at ``t_sample_ns`` applies now, at
    ``t_ns``, with neighbour k's reply answered at ``use[k]`` (neighbours in id order; -1: none
    ever arrived)."""

    TAG: ClassVar[int] = 17
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "nat", "ints")
    run: str
    t_ns: int
    t_sample_ns: int
    use: list


@_register
@dataclass(frozen=True)
class NetWindow(Message):
    """Under a network, monitored rules: the checks of [t0_ns, t1_ns) as `Window`, each using
    the publications ``use`` names: for check k and neighbour m (in id order), the instant of
    the newest publication of that neighbour arrived by the check (-1: none yet), flattened."""

    TAG: ClassVar[int] = 18
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "nat", "ints")
    run: str
    t0_ns: int
    t1_ns: int
    use: list


@_register
@dataclass(frozen=True)
class PushStep(Message):
    """Predictive rules, at ``t_ns``: take the pushes that arrive now (``senders[k]``'s push
    number ``seqs[k]``), then push if your push condition holds."""

    TAG: ClassVar[int] = 19
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat", "ints", "ints")
    run: str
    t_ns: int
    senders: list
    seqs: list


@_register
@dataclass(frozen=True)
class ControlStep(Message):
    """Predictive rules, at ``t_ns``: a control event if your condition holds (the initial
    sample at t = 0), and a push with it when the rule says so."""

    TAG: ClassVar[int] = 21
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat")
    run: str
    t_ns: int


@_register
@dataclass(frozen=True)
class PlanStep(Message):
    """Predictive rules, at ``t_ns``: compute your next instant from what you now hold."""

    TAG: ClassVar[int] = 22
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat")
    run: str
    t_ns: int


@_register
@dataclass(frozen=True)
class Finish(Message):
    """End of the run at the horizon: deliver the remaining telemetry up to ``t_ns`` inclusive."""

    TAG: ClassVar[int] = 14
    SPEC: ClassVar[tuple[str, ...]] = ("str", "nat")
    run: str
    t_ns: int


@_register
@dataclass(frozen=True)
class Stop(Message):
    """Leave: close the session and exit."""

    TAG: ClassVar[int] = 15
    SPEC: ClassVar[tuple[str, ...]] = ("str",)
    run: str


@_register
@dataclass(frozen=True)
class Report(Message):
    """Agent -> orchestrator, the answer to every command.

    ``events``, ``messages``, ``telemetry``: the wire forms (`to_wire`) of the agent's
    `agent.records.EventRecord`, `MessageRecord` (every message its action put on the wire) and
    `Sample` (its grid samples) since its last report; ``next_ns``: its next instant (-1 when it
    has none); ``error``: why the command failed, and ``culprit`` the agent at fault then (a
    neighbour that did not answer; -1: the reporting agent itself).
    """

    TAG: ClassVar[int] = 20
    SPEC: ClassVar[tuple[str, ...]] = ("str", "int", "opt_str", "int", "int", "list", "list", "list")
    run: str
    agent: int
    error: str | None
    culprit: int
    next_ns: int
    events: list
    messages: list
    telemetry: list


def decode(data: bytes, expected: type[Message] | tuple[type[Message], ...] | None = None,
           run: str | None = None) -> Message:
    """Decode and validate one payload; `WireError` says what is wrong with it."""
    try:
        obj = _unpack(data, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise WireError(f"payload of {len(data)} bytes is not msgpack: {exc}") from None
    if type(obj) is not list or not obj or type(obj[0]) is not int:
        raise WireError(f"payload is not a [tag, ...] array: {type(obj).__name__}")
    cls = _REGISTRY.get(obj[0])
    if cls is None:
        raise WireError(f"unknown message tag {obj[0]}")
    if expected is not None and cls is not expected:
        exp = expected if isinstance(expected, tuple) else (expected,)
        if cls not in exp:
            names = ", ".join(c.__name__ for c in exp)
            raise WireError(f"got a {cls.__name__}; expected {names}")
    values = obj[1:]
    _validate(cls, values)
    msg = cls(*values)
    if run is not None and getattr(msg, "run", run) != run:
        raise WireError(f"{cls.__name__} is for run {msg.run!r}; this is run {run!r}")  # type: ignore[attr-defined]
    return msg


def _validate(cls: type[Message], values: list | tuple) -> None:
    """Every field of a ``cls`` message against its SPEC: the checks of `decode`."""
    oks = _OKS[cls.TAG]
    if len(values) != len(oks):
        raise WireError(f"{cls.__name__} has {len(values)} fields; expected {len(oks)}")
    if all(map(operator.call, oks, values)):   # the usual case, without a Python loop
        return
    for (name, kind, ok), v in zip(_VALIDATORS[cls.TAG], values):
        if not ok(v):
            raise WireError(f"{cls.__name__}.{name} = {str(v)[:60]!r}: expected {kind}")


_SIZES: dict[tuple, int] = {}


def encoded_size(msg: Message) -> int:
    """``len(msg.encode())``, without encoding the agent-to-agent messages each time.

    The length of a msgpack encoding depends on the value of a non-negative int only through
    its bit length (the encoding steps at 2^7, 2^8, 2^16, 2^32), and not at all on the value of
    a float (always float64, 9 bytes); so a `StateQuery`, `StateReply` or `Estimate` of the same
    run, agents, vector lengths and bit length of ``t_ns`` has the same size, encoded once.
    Other kinds are encoded."""
    tag = msg.TAG
    if tag == StateQuery.TAG:
        key: tuple = (tag, msg.run, msg.t_ns.bit_length(), msg.sender, msg.target, msg.phase)  # type: ignore[attr-defined]
    elif tag == StateReply.TAG:
        key = (tag, msg.run, msg.t_ns.bit_length(), msg.sender, len(msg.x_hat), len(msg.eps),  # type: ignore[attr-defined]
               len(msg.p))  # type: ignore[attr-defined]
    elif tag == Estimate.TAG:
        key = (tag, msg.run, msg.t_ns.bit_length(), msg.sender, len(msg.x_hat))  # type: ignore[attr-defined]
    else:
        return len(msg.encode())
    n = _SIZES.get(key)
    if n is None:
        if len(_SIZES) >= 65536:
            _SIZES.clear()
        n = _SIZES[key] = len(msg.encode())
    return n


def query_size(run: str, t_ns: int, sender: int, target: int, phase: int = PHASE_SAMPLE) -> int:
    """The size of the `StateQuery` ``sender`` sends ``target`` at ``t_ns``, known before it is
    made (the network model decides its fate when it is sent)."""
    return _size_of((StateQuery.TAG, run, t_ns.bit_length(), sender, target, phase),
                    lambda: StateQuery(run, t_ns, sender, target, phase))


def reply_size(run: str, t_ns: int, sender: int, n: int, q: int) -> int:
    """The size of a `StateReply` of ``sender`` at ``t_ns`` (x_hat and p of length ``n``, eps of
    length ``q``): a reply's vectors have fixed lengths, so it is known before the reply is made."""
    return _size_of((StateReply.TAG, run, t_ns.bit_length(), sender, n, q, n),
                    lambda: StateReply(run, t_ns, sender, [0.0] * n, [0.0] * q, [0.0] * n))


def estimate_size(run: str, t_ns: int, sender: int, n: int) -> int:
    """The size of the `Estimate` (x_hat of length ``n``) ``sender`` publishes at ``t_ns``."""
    return _size_of((Estimate.TAG, run, t_ns.bit_length(), sender, n),
                    lambda: Estimate(run, t_ns, sender, [0.0] * n))


def _size_of(key: tuple, make: Callable[[], Message]) -> int:
    """The size under ``key`` (`encoded_size`'s), encoding ``make()`` the first time only."""
    n = _SIZES.get(key)
    if n is None:
        if len(_SIZES) >= 65536:
            _SIZES.clear()
        n = _SIZES[key] = len(make().encode())
    return n


def check_finite(msg: Message) -> None:
    """Raise the `WireError` that `decode` would raise for ``msg``'s bytes when one of its floats
    is not finite. For messages built in this process from floats (its other fields are right by
    construction): a non-finite value, e.g. of a diverging run, is then caught where a process
    catches it, with the same error."""
    vals = _FLOAT_FIELDS[msg.TAG](msg)
    total = 0.0
    for v in vals:
        total += sum(v) if type(v) is list else v
    if not math.isfinite(total):  # some value is not finite, or the sum overflowed: look closer
        _validate(type(msg), _VALUES[msg.TAG](msg))
