"""The record vocabulary of a run: what agents report and what the log holds, defined once.

An agent reports three kinds of records to the orchestrator (inside a `wire.Report`, as compact
positional lists: their *wire* form); the orchestrator writes five kinds to the MCAP log (as JSON
objects with a JSON Schema: their *log* form) on the topics named here:

==================  ==========================  ==============================================
record              topic                       what
==================  ==========================  ==============================================
`EventRecord`       ``/agent_<i>/event``        agent i sampled p_i and updated its control
`MessageRecord`     ``/agent_<i>/message``      one payload agent i sent to a neighbour
`StateRecord`       ``/agent_<i>/state``        agent i on the recording grid (telemetry)
`FormationRecord`   ``/formation``              D(t) = max_ij ||z_i - z_j|| on the grid
`ErrorRecord`       ``/run/error``              why a run failed
==================  ==========================  ==============================================

`Sample` is an agent's raw grid sample (its wire form); the orchestrator turns the samples of all
agents at one grid instant into `StateRecord`s and a `FormationRecord` (p_i needs the neighbours).

Every conversion lives here, so the agent core, the recorder, the log reader, replay, sweep and
the plots agree on field names and order. The log form of each record is byte-for-byte what
``json.dumps(obj, separators=(",", ":"))`` gives for its fields in the order of `to_json`; its
fields and their types are declared once in `orchestrator.log.schema` (the JSON Schemas, the
reader's checks and `load_run`'s columns come from there), and the reader checks every record
against that declaration.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Iterable

from .units import NS

#: The sample every agent takes at t = 0; it is not a triggering event in the tallies.
COND_INIT = "init"

#: Kinds of agent-to-agent messages.
KIND_QUERY = "query"
KIND_REPLY = "reply"
KIND_PUBLICATION = "publication"
KIND_PUSH = "push"          # predictive rules: an agent's state told to its neighbours
MESSAGE_KINDS = (KIND_QUERY, KIND_REPLY, KIND_PUBLICATION, KIND_PUSH)

#: What became of a message under a network (`MessageRecord.fate`); without one every message is
#: delivered at the instant it is sent and its record has no fate.
FATE_DELIVERED = "delivered"
FATE_LOST = "lost"          # lost on the link (Bernoulli or Gilbert-Elliott draw)
FATE_OUTAGE = "outage"      # its link was down while it was under way
FATE_DROPPED = "dropped"    # replaced in a one-slot send queue by a newer message
FATES = (FATE_DELIVERED, FATE_LOST, FATE_OUTAGE, FATE_DROPPED)

#: Which bound of a self-triggered rule set an event's next instant (`EventRecord`'s ``bound``):
#: T1 (56), T2 (59), st-local's T_local, or none of them: both lay beyond the horizon, where the
#: step is capped ("horizon"), or the step was lengthened by ``[rule] min_interval``.
BOUNDS = ("T1", "T2", "T_local", "horizon", "min_interval")

#: The per-agent channels of a log, and the run-wide ones.
AGENT_CHANNELS = ("message", "event", "state")
TOPIC_FORMATION = "/formation"
TOPIC_ERROR = "/run/error"

_ENCODE = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode  # built once


def dumps(obj: Any) -> bytes:
    """Compact JSON bytes, NaN refused: the encoding of every record and schema in a log."""
    return _ENCODE(obj).encode()


# ---------------------------------------------------------------------------- topics
def topic(agent: int, channel: str) -> str:
    """``/agent_<agent>/<channel>``, channel one of `AGENT_CHANNELS`."""
    return f"/agent_{agent}/{channel}"


def agent_topics(n_agents: int, channels: Iterable[str] = AGENT_CHANNELS,
                 agents: Iterable[int] | None = None) -> list[str]:
    """The topics of ``channels`` for agents 1..n (or only ``agents``), agent by agent."""
    ids = range(1, n_agents + 1) if agents is None else sorted(agents)
    chans = tuple(channels)
    return [topic(i, c) for i in ids for c in chans]


def parse_topic(name: str) -> tuple[int | None, str]:
    """(agent, channel) of a topic: ``/agent_3/event`` -> (3, "event"), ``/formation`` ->
    (None, "formation"), ``/run/error`` -> (None, "error"); anything else -> (None, name)."""
    if name.startswith("/agent_"):
        head, _, chan = name[7:].partition("/")
        if head.isdigit() and chan:
            return int(head), chan
    if name == TOPIC_FORMATION:
        return None, "formation"
    if name == TOPIC_ERROR:
        return None, "error"
    return None, name


# ---------------------------------------------------------------------------- records
@dataclass(frozen=True, slots=True)
class EventRecord:
    """Agent ``agent`` sampled p_i at ``t_ns`` under ``condition`` (a declared condition of its
    rule, the paper's equation number, or ``"init"``); ``next_ns`` is the instant it scheduled
    (-1 for monitored rules); ``details`` what the rule measured (T1, T2, phi1, ...; -1.0 stands
    for an infinite value). The log form of a self-triggered rule's event also names the bound
    that set ``next_ns`` (`decided_bound`) and copies ``details["clamped"]``: how many
    neighbours' p_j the clamp (50) shortened in Phi_1.

    Under a network (only then): ``t_sample_ns`` is the instant t_k the agent asked (ST) or
    checked (ET), ``t_ns`` the instant t_a it applied, and ``ages_ns`` the age at t_a of each
    neighbour value it used, as ``((j, age_ns), ...)`` (-1: never heard from j)."""

    t_ns: int
    agent: int
    condition: str
    p_norm: float
    e_norm: float
    eps_norm: float
    next_ns: int = -1
    details: dict = field(default_factory=dict)
    t_sample_ns: int = -1
    ages_ns: tuple = ()

    def to_wire(self) -> list:
        return event_wire(self.t_ns, self.condition, self.p_norm, self.e_norm, self.eps_norm,
                          self.next_ns, self.details, self.t_sample_ns, self.ages_ns)

    @classmethod
    def from_wire(cls, agent: int, v: list) -> "EventRecord":
        if len(v) == 9:
            t_ns, cond, n_p, n_e, n_eps, next_ns, details, t_k, ages = v
            return cls(t_ns, agent, cond, n_p, n_e, n_eps, next_ns, details, t_k,
                       tuple((int(j), int(a)) for j, a in ages))
        t_ns, cond, n_p, n_e, n_eps, next_ns, details = v
        return cls(t_ns, agent, cond, n_p, n_e, n_eps, next_ns, details)

    def to_json(self) -> dict:
        d = self.details
        out = {"t": self.t_ns / NS, "t_ns": self.t_ns, "agent": self.agent,
               "condition": self.condition, "p_norm": self.p_norm, "e_norm": self.e_norm,
               "eps_norm": self.eps_norm,
               "next_t": self.next_ns / NS if self.next_ns >= 0 else None,
               "T1": d.get("T1"), "T2": d.get("T2"), "details": d}
        bound = decided_bound(d, self.next_ns - self.t_ns) if self.next_ns >= 0 else None
        if bound is not None:
            out["bound"] = bound
        if "clamped" in d:
            out["clamped"] = int(d["clamped"])
        if self.t_sample_ns >= 0:
            out["t_sample_ns"] = self.t_sample_ns
            out["neighbours"] = [j for j, _ in self.ages_ns]
            out["ages_ns"] = [a for _, a in self.ages_ns]
        return out

    @classmethod
    def from_json(cls, r: dict) -> "EventRecord":
        nt = r.get("next_t")
        ages = zip(r.get("neighbours") or (), r.get("ages_ns") or ())
        return cls(int(r["t_ns"]), int(r["agent"]), str(r["condition"]), float(r["p_norm"]),
                   float(r["e_norm"]), float(r["eps_norm"]),
                   -1 if nt is None else int(round(float(nt) * NS)), dict(r.get("details") or {}),
                   int(r.get("t_sample_ns", -1)),
                   tuple((int(j), int(a)) for j, a in ages))


@dataclass(frozen=True, slots=True)
class MessageRecord:
    """One payload of ``nbytes`` bytes that ``sender`` sent to ``receiver`` at ``t_ns``.

    Without a network it arrives at ``t_ns`` and ``fate`` is empty. Under one, ``fate`` is one of
    `FATES` and ``arrival_ns`` its arrival instant (-1 when it did not arrive); ``resent`` marks
    a query sent again after a reply timeout."""

    t_ns: int
    sender: int
    receiver: int
    kind: str
    nbytes: int
    arrival_ns: int = -1
    fate: str = ""
    resent: bool = False

    def to_wire(self) -> list:
        if self.fate:
            return [self.t_ns, self.sender, self.receiver, self.kind, self.nbytes,
                    self.arrival_ns, self.fate, self.resent]
        return [self.t_ns, self.sender, self.receiver, self.kind, self.nbytes]

    @classmethod
    def from_wire(cls, v: list) -> "MessageRecord":
        return cls(*v)

    @property
    def delivered(self) -> bool:
        """Whether it reached its receiver (always, without a network)."""
        return not self.fate or self.fate == FATE_DELIVERED

    def to_json(self) -> dict:
        out = {"t": self.t_ns / NS, "t_ns": self.t_ns, "sender": self.sender,
               "receiver": self.receiver, "kind": self.kind, "bytes": self.nbytes}
        if self.fate:
            out["fate"] = self.fate
            out["arrival_ns"] = self.arrival_ns
            if self.resent:
                out["resent"] = True
        return out

    def json_bytes(self) -> bytes:
        """`dumps(self.to_json())`, formatted directly: the hot path of a run's recording."""
        t_ns, sender, receiver, kind, nbytes, fate = (self.t_ns, self.sender, self.receiver,
                                                      self.kind, self.nbytes, self.fate)
        if not fate:
            return (f'{{"t":{t_ns / NS!r},"t_ns":{t_ns},"sender":{sender},'
                    f'"receiver":{receiver},"kind":"{kind}","bytes":{nbytes}}}').encode()
        arrival, resent = self.arrival_ns, self.resent
        if type(t_ns) is int and type(sender) is int and type(receiver) is int and \
                type(nbytes) is int and type(arrival) is int and type(kind) is str and \
                type(fate) is str and (resent is False or resent is True):
            return (f'{{"t":{_FLOAT(t_ns / NS)},"t_ns":{t_ns},"sender":{sender},'
                    f'"receiver":{receiver},"kind":{_STR(kind)},"bytes":{nbytes},'
                    f'"fate":{_STR(fate)},"arrival_ns":{arrival}'
                    + (',"resent":true}' if resent else '}')).encode()
        return dumps(self.to_json())

    @classmethod
    def from_json(cls, r: dict) -> "MessageRecord":
        fate = str(r.get("fate", ""))
        return cls(int(r["t_ns"]), int(r["sender"]), int(r["receiver"]), str(r["kind"]),
                   int(r["bytes"]), int(r.get("arrival_ns", -1)), fate, bool(r.get("resent", False)))


def decided_bound(details: dict, step_ns: int) -> str | None:
    """Which of a self-triggered rule's bounds set its next instant, ``step_ns`` after the event:
    of its details T1 (56) and T2 (59) (or st-local's T_local), in s with -1.0 for infinite, the
    smaller (T1 on a tie, as the rules choose); "horizon" when the step is shorter than that
    bound gives (both bounds beyond the horizon: the agent caps the step there); "min_interval" when
    the step is longer (time regularisation lengthened it). None when the
    details hold no such pair (event-triggered and predictive rules, the initial sample)."""
    other = "T2" if "T2" in details else "T_local" if "T_local" in details else None
    if "T1" not in details or other is None:
        return None
    t1, t2 = (math.inf if details[k] == -1.0 else float(details[k]) for k in ("T1", other))
    name, dt = ("T1", t1) if t1 <= t2 else (other, t2)
    if not math.isfinite(dt) or step_ns < max(1, math.floor(dt * 1e9)):
        return "horizon"
    if step_ns > math.floor(dt * 1e9) + 1:     # lengthened by the rule's [rule] min_interval
        return "min_interval"
    return name


# The wire forms an agent reports, made without the records (an agent makes several per event).
def event_wire(t_ns: int, condition: str, p_norm: float, e_norm: float, eps_norm: float,
               next_ns: int = -1, details: dict | None = None, t_sample_ns: int = -1,
               ages_ns: tuple = ()) -> list:
    """The wire form of the `EventRecord` of these fields (its agent is the reporting one)."""
    w = [t_ns, condition, p_norm, e_norm, eps_norm, next_ns, {} if details is None else details]
    if t_sample_ns >= 0:
        w += [t_sample_ns, [list(a) for a in ages_ns]]
    return w


def message_wire(t_ns: int, sender: int, receiver: int, kind: str, nbytes: int) -> list:
    """The wire form of ``MessageRecord(t_ns, sender, receiver, kind, nbytes)`` (no fate: an
    agent reports its messages as sent)."""
    return [t_ns, sender, receiver, kind, nbytes]


def sample_wire(t_ns: int, x: list, x_hat: list, z: list, p_held: list, eps: list) -> list:
    """The wire form of ``Sample(t_ns, x, x_hat, z, p_held, eps)``."""
    return [t_ns, x, x_hat, z, p_held, eps]


@dataclass(frozen=True, slots=True)
class Sample:
    """An agent's grid sample at ``t_ns`` (wire form only): its x, x_hat, z = x_hat - h, the p_i
    it holds in its control, and eps_i = y_i - C x_hat_i."""

    t_ns: int
    x: list
    x_hat: list
    z: list
    p_held: list
    eps: list

    def to_wire(self) -> list:
        return sample_wire(self.t_ns, self.x, self.x_hat, self.z, self.p_held, self.eps)

    @classmethod
    def from_wire(cls, v: list) -> "Sample":
        return cls(*v)


@dataclass(frozen=True, slots=True)
class StateRecord:
    """Agent ``agent`` on the recording grid: x, x_hat, z and the norms of p_i (from the
    neighbours' z at that instant), e_i = p_i(t_k) - p_i and eps_i."""

    t_ns: int
    agent: int
    x: list
    x_hat: list
    z: list
    p_norm: float
    e_norm: float
    eps_norm: float

    def to_json(self) -> dict:
        return {"t": self.t_ns / NS, "t_ns": self.t_ns, "agent": self.agent, "x": self.x,
                "x_hat": self.x_hat, "z": self.z, "p_norm": self.p_norm, "e_norm": self.e_norm,
                "eps_norm": self.eps_norm}

    @classmethod
    def from_json(cls, r: dict) -> "StateRecord":
        return cls(int(r["t_ns"]), int(r["agent"]), list(r["x"]), list(r["x_hat"]), list(r["z"]),
                   float(r["p_norm"]), float(r["e_norm"]), float(r["eps_norm"]))


@dataclass(frozen=True, slots=True)
class FormationRecord:
    """The formation error D at grid instant ``t_ns``."""

    t_ns: int
    D: float

    def to_json(self) -> dict:
        return {"t": self.t_ns / NS, "t_ns": self.t_ns, "D": self.D}

    @classmethod
    def from_json(cls, r: dict) -> "FormationRecord":
        return cls(int(r["t_ns"]), float(r["D"]))


@dataclass(frozen=True, slots=True)
class ErrorRecord:
    """Why the run failed at virtual time ``t_ns``; ``agent`` the one at fault (None: no agent's)."""

    t_ns: int
    agent: int | None
    message: str

    def to_json(self) -> dict:
        return {"t": self.t_ns / NS, "t_ns": self.t_ns, "agent": self.agent, "message": self.message}

    @classmethod
    def from_json(cls, r: dict) -> "ErrorRecord":
        a = r.get("agent")
        return cls(int(r["t_ns"]), None if a is None else int(a), str(r["message"]))


Record = EventRecord | MessageRecord | StateRecord | FormationRecord | ErrorRecord

_BY_CHANNEL: dict[str, Any] = {"event": EventRecord, "message": MessageRecord, "state": StateRecord,
                               "formation": FormationRecord, "error": ErrorRecord}


def from_log(topic_name: str, obj: dict) -> Record:
    """The typed record of a log entry on ``topic_name`` (its JSON already decoded)."""
    _, chan = parse_topic(topic_name)
    cls = _BY_CHANNEL.get(chan)
    if cls is None:
        raise ValueError(f"{topic_name!r} is not a topic of a formation-cosim log")
    return cls.from_json(obj)


# ---------------------------------------------------------------------------- log bytes, directly
# The hot path of a run's recording: the log form's bytes formatted from the fields, exactly as
# `dumps` writes them (a float by ``float.__repr__``, an int by ``int.__repr__``, a string by
# json's ASCII escaping; NaN and infinities refused); any other value falls back to `dumps`.
class _Slow(Exception):
    """A value the direct formatting does not take: the record is made by `dumps` instead."""


_FLOAT = float.__repr__
_INT = int.__repr__
_STR = json.encoder.encode_basestring_ascii


def _j(x: Any) -> str:
    """``x`` as `dumps` writes it: a finite float, an int or None (else `_Slow`)."""
    t = type(x)
    if t is float:
        if x - x == 0.0:   # finite (inf - inf and NaN - NaN are NaN)
            return _FLOAT(x)
    elif t is int:
        return _INT(x)
    elif x is None:
        return "null"
    raise _Slow


def _floats(v: Any) -> str:
    """A list of finite floats as `dumps` writes it."""
    if type(v) is not list:
        raise _Slow
    return "[" + ",".join([_j(x) for x in v]) + "]"


def _event_bytes(agent: int, t_ns: Any, cond: Any, n_p: Any, n_e: Any, n_eps: Any, next_ns: Any,
                 d: Any, t_sample_ns: Any = -1, ages: Any = ()) -> bytes:
    """``dumps`` of the log form of the `EventRecord` of these fields (``ages``: (j, age) pairs),
    formatted directly; `_Slow` (or a TypeError, ...) for a value it does not take."""
    if type(t_ns) is not int or type(next_ns) is not int or type(d) is not dict or \
            type(t_sample_ns) is not int:
        raise _Slow
    js = {}   # each detail's JSON, once (T1 and T2 are written twice)
    for k, x in d.items():
        if type(k) is not str:
            raise _Slow
        js[k] = _j(x)
    items = ",".join([f"{_STR(k)}:{x}" for k, x in js.items()])
    out = (f'{{"t":{_j(t_ns / NS)},"t_ns":{_INT(t_ns)},"agent":{_j(agent)},'
           f'"condition":{_STR(cond)},"p_norm":{_j(n_p)},"e_norm":{_j(n_e)},'
           f'"eps_norm":{_j(n_eps)},"next_t":{_j(next_ns / NS) if next_ns >= 0 else "null"},'
           f'"T1":{js.get("T1", "null")},"T2":{js.get("T2", "null")},"details":{{{items}}}')
    bound = decided_bound(d, next_ns - t_ns) if next_ns >= 0 else None
    if bound is not None:
        out += f',"bound":{_STR(bound)}'
    if "clamped" in d:
        out += f',"clamped":{_INT(int(d["clamped"]))}'
    if t_sample_ns >= 0:
        neighbours, ages_ns = [], []
        for j, a in ages:
            if type(j) is not int or type(a) is not int:
                raise _Slow
            neighbours.append(_INT(j))
            ages_ns.append(_INT(a))
        out += (f',"t_sample_ns":{_INT(t_sample_ns)},"neighbours":[{",".join(neighbours)}],'
                f'"ages_ns":[{",".join(ages_ns)}]')
    return (out + "}").encode()


_SLOW = (_Slow, TypeError, ValueError, AttributeError, OverflowError)


def event_json(agent: int, v: list) -> bytes:
    """``dumps(EventRecord.from_wire(agent, v).to_json())``, formatted directly."""
    try:
        if len(v) == 7:
            return _event_bytes(agent, *v)
        if len(v) == 9:
            t_ns, cond, n_p, n_e, n_eps, next_ns, d, t_k, ages = v
            if type(ages) is not list or not all(type(a) is list and len(a) == 2 for a in ages):
                raise _Slow
            return _event_bytes(agent, t_ns, cond, n_p, n_e, n_eps, next_ns, d, t_k, ages)
        raise _Slow
    except _SLOW:
        return dumps(EventRecord.from_wire(agent, v).to_json())


def event_record_json(ev: EventRecord) -> bytes:
    """``dumps(ev.to_json())``, formatted directly."""
    try:
        ages = ev.ages_ns
        if type(ages) is not tuple or not all(type(a) is tuple and len(a) == 2 for a in ages):
            raise _Slow
        return _event_bytes(ev.agent, ev.t_ns, ev.condition, ev.p_norm, ev.e_norm, ev.eps_norm,
                            ev.next_ns, ev.details, ev.t_sample_ns, ev.ages_ns)
    except _SLOW:
        return dumps(ev.to_json())


def message_json(v: list) -> bytes:
    """``dumps(MessageRecord.from_wire(v).to_json())`` of a message's wire form, formatted
    directly when it has no fate (`MessageRecord.json_bytes`)."""
    if len(v) == 5:
        t_ns, sender, receiver, kind, nbytes = v
        if type(t_ns) is int and type(sender) is int and type(receiver) is int and \
                type(nbytes) is int and type(kind) is str:
            return (f'{{"t":{_FLOAT(t_ns / NS)},"t_ns":{t_ns},"sender":{sender},'
                    f'"receiver":{receiver},"kind":{_STR(kind)},"bytes":{nbytes}}}').encode()
    return MessageRecord.from_wire(v).json_bytes()


def state_json(t_ns: int, agent: int, x: list, x_hat: list, z: list, p_norm: float,
               e_norm: float, eps_norm: float) -> bytes:
    """``dumps(StateRecord(...).to_json())`` of these fields, formatted directly."""
    try:
        if type(t_ns) is not int:
            raise _Slow
        return (f'{{"t":{_j(t_ns / NS)},"t_ns":{_INT(t_ns)},"agent":{_j(agent)},'
                f'"x":{_floats(x)},"x_hat":{_floats(x_hat)},"z":{_floats(z)},'
                f'"p_norm":{_j(p_norm)},"e_norm":{_j(e_norm)},"eps_norm":{_j(eps_norm)}}}').encode()
    except (_Slow, TypeError, ValueError, OverflowError):
        return dumps(StateRecord(t_ns, agent, x, x_hat, z, p_norm, e_norm, eps_norm).to_json())


def finite_or_minus_one(details: dict) -> dict:
    """A rule's details as log values: floats, an infinite or NaN value as -1.0 (JSON has no inf)."""
    isfinite = math.isfinite
    return {k: (float(v) if isfinite(v) else -1.0) for k, v in details.items()}
