"""MCAP recording of a run: every agent-to-agent message, every event, and state telemetry.

``log_time`` and ``publish_time`` are virtual time in ns. Channels are JSON with JSON Schemas
(Foxglove cannot decode msgpack):

- ``/agent_<i>/message``: one record per message agent i sent (sender, receiver, kind, bytes);
- ``/agent_<i>/event``: one record per sample of p_i (condition, ||p||, ||e||, ||eps||, next);
- ``/agent_<i>/state``: telemetry on the recording grid (x, x_hat, z, ||e||, ||p||, ||eps||);
- ``/formation``: D(t) = max_ij ||z_i - z_j|| on the grid;
- ``/run/error``: why a run failed, if it did.

Metadata ``scenario``, ``design`` (JSON) are written first; ``tallies`` (the counts that
``count`` prints) and ``run_info`` (wall-clock figures, kept out of the messages) at the end.
No wall-clock time is in any message, so the same scenario and seed give the same messages.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol

from mcap.writer import CompressionType, Writer

from agent.records import (AGENT_CHANNELS, FATES, TOPIC_ERROR, TOPIC_FORMATION, ErrorRecord, EventRecord,
                           MESSAGE_KINDS, FormationRecord, MessageRecord, StateRecord, dumps,
                           topic)

NUM = {"type": "number"}
INT = {"type": "integer"}
VEC = {"type": "array", "items": {"type": "number"}}

SCHEMAS: dict[str, dict] = {
    "formation_cosim.Message": {
        "title": "formation_cosim.Message",
        "description": "One payload that crossed from one agent to another.",
        "type": "object",
        "properties": {"t": NUM, "t_ns": INT, "sender": INT, "receiver": INT,
                       "kind": {"type": "string", "enum": list(MESSAGE_KINDS)},
                       "bytes": INT,
                       # under a network only: what became of it, and when it arrived (-1: never)
                       "fate": {"type": "string", "enum": list(FATES)}, "arrival_ns": INT,
                       "resent": {"type": "boolean"}},
        "required": ["t", "t_ns", "sender", "receiver", "kind", "bytes"],
        "additionalProperties": False,
    },
    "formation_cosim.Event": {
        "title": "formation_cosim.Event",
        "description": "Agent i sampled p_i and updated its control; condition is the paper's "
                       "equation number ('init' for the sample at t = 0).",
        "type": "object",
        "properties": {"t": NUM, "t_ns": INT, "agent": INT, "condition": {"type": "string"},
                       "p_norm": NUM, "e_norm": NUM, "eps_norm": NUM,
                       "details": {"type": "object", "properties": {"T1": NUM, "T2": NUM, "phi1": NUM,
                                                                    "eps_watched": NUM},
                                   "additionalProperties": NUM},
                       # under a network only: the instant asked (or checked), and the age of
                       # neighbour value used, neighbour by neighbour (-1: never heard from it)
                       "t_sample_ns": INT, "neighbours": {"type": "array", "items": INT},
                       "ages_ns": {"type": "array", "items": INT}},
        # Nullable fields (null for ET) are pattern properties: Foxglove's JSON Schema reader
        # rejects a channel whose properties have a list of types ("type": ["number", "null"]).
        "patternProperties": {"^(next_t|T1|T2)$": {"type": ["number", "null"]}},
        "required": ["t", "t_ns", "agent", "condition", "p_norm", "e_norm", "eps_norm", "next_t"],
        "additionalProperties": False,
    },
    "formation_cosim.State": {
        "title": "formation_cosim.State",
        "description": "Telemetry of agent i on the recording grid (not agent communication).",
        "type": "object",
        "properties": {"t": NUM, "t_ns": INT, "agent": INT, "x": VEC, "x_hat": VEC, "z": VEC,
                       "p_norm": NUM, "e_norm": NUM, "eps_norm": NUM},
        "required": ["t", "t_ns", "agent", "x", "x_hat", "z", "p_norm", "e_norm", "eps_norm"],
        "additionalProperties": False,
    },
    "formation_cosim.Formation": {
        "title": "formation_cosim.Formation",
        "description": "Formation error D(t) = max_ij ||z_i - z_j|| on the recording grid.",
        "type": "object",
        "properties": {"t": NUM, "t_ns": INT, "D": NUM},
        "required": ["t", "t_ns", "D"],
        "additionalProperties": False,
    },
    "formation_cosim.Error": {
        "title": "formation_cosim.Error",
        "description": "Why the run failed.",
        "type": "object",
        "properties": {"t": NUM, "t_ns": INT, "message": {"type": "string"}},
        "patternProperties": {"^agent$": {"type": ["integer", "null"]}},  # null: not an agent's fault
        "required": ["t", "t_ns", "agent", "message"],
        "additionalProperties": False,
    },
}

PROFILE = "formation-cosim"

#: The schema of each channel (`agent.records` names the topics and encodes the records).
_CHANNEL_SCHEMA = {"message": "formation_cosim.Message", "event": "formation_cosim.Event",
                   "state": "formation_cosim.State"}


class Tee(Protocol):
    """Something that sees every record as it is written (the live view): each channel once,
    then each message with its log time (virtual ns) and its JSON bytes."""

    def channel(self, topic: str, schema_name: str, schema: bytes) -> None: ...

    def message(self, topic: str, t_ns: int, data: bytes) -> None: ...


class Recorder:
    """Writes one run's MCAP file. Always call `finish` (it is safe after a failure).
    ``tee``, when given, sees every channel and record too (see `Tee`)."""

    def __init__(self, path: str | Path, n_agents: int, metadata: dict[str, Any],
                 tee: Tee | None = None) -> None:
        self.path = Path(path)
        self._tee = tee
        self._topic_of: dict[int, str] = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._w = Writer(self._f, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="formation-cosim")
        self._schema = {name: self._w.register_schema(name, "jsonschema", dumps(s))
                        for name, s in SCHEMAS.items()}
        self._chan: dict[str, int] = {}
        for i in range(1, n_agents + 1):
            for chan in AGENT_CHANNELS:
                self._channel(topic(i, chan), _CHANNEL_SCHEMA[chan])
        self._channel(TOPIC_FORMATION, "formation_cosim.Formation")
        self._channel(TOPIC_ERROR, "formation_cosim.Error")
        # per-agent channel ids, looked up once (the hot path writes every message of a run)
        self._msg = {i: self._chan[topic(i, "message")] for i in range(1, n_agents + 1)}
        self._evt = {i: self._chan[topic(i, "event")] for i in range(1, n_agents + 1)}
        self._st = {i: self._chan[topic(i, "state")] for i in range(1, n_agents + 1)}
        for name, value in metadata.items():
            self.metadata(name, value)
        self.finished = False

    def _channel(self, name: str, schema: str) -> int:
        cid = self._w.register_channel(name, "json", self._schema[schema])
        self._chan[name] = cid
        self._topic_of[cid] = name
        if self._tee is not None:
            self._tee.channel(name, schema, dumps(SCHEMAS[schema]))
        return cid

    def metadata(self, name: str, value: Any) -> None:
        """A metadata record ``name`` holding ``{"json": <value as JSON>}``."""
        self._w.add_metadata(name, {"json": json.dumps(value, allow_nan=False, sort_keys=True)})

    def _put(self, cid: int, t_ns: int, data: bytes) -> None:
        self._w.add_message(cid, log_time=t_ns, data=data, publish_time=t_ns)
        if self._tee is not None:
            self._tee.message(self._topic_of[cid], t_ns, data)

    def message(self, m: MessageRecord) -> None:
        self._put(self._msg[m.sender], m.t_ns, m.json_bytes())

    def event(self, ev: EventRecord) -> None:
        self._put(self._evt[ev.agent], ev.t_ns, dumps(ev.to_json()))

    def state(self, st: StateRecord) -> None:
        self._put(self._st[st.agent], st.t_ns, dumps(st.to_json()))

    def formation(self, f: FormationRecord) -> None:
        self._put(self._chan[TOPIC_FORMATION], f.t_ns, dumps(f.to_json()))

    def error(self, e: ErrorRecord) -> None:
        self._put(self._chan[TOPIC_ERROR], e.t_ns, dumps(e.to_json()))

    def finish(self, final_metadata: dict[str, Any] | None = None) -> None:
        """Write the closing metadata and the summary (channel statistics, indexes), close the file."""
        if self.finished:
            return
        for name, value in (final_metadata or {}).items():
            self.metadata(name, value)
        self._w.finish()
        self._f.close()
        self.finished = True
