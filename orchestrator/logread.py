"""Reading this tool's MCAP logs: metadata, records in virtual-time order, and tallies, all checked.

Nothing is taken on trust. Every read checks what the file offers:

- a *finished* log (the recorder called ``finish``) ends with a footer and the closing magic:
  its summary section is checked against the footer's CRC, its data section against the DataEnd
  record's CRC (when the writer computed one) as soon as the file is opened;
- every chunk read is checked against its own CRC, its sizes, its time range and, in a finished
  log, its chunk index; each message index against the chunk before it; each metadata record
  against its own checksum (``crc32``, written by this tool's recorder);
- every record decoded is checked against the run's metadata: agent ids in 1..N, a message's
  sender the agent of its channel, its kind one of ``MESSAGE_KINDS``, an event's condition one
  its rule declares (or ``init``), finite numbers, ``t_ns`` its log time within the horizon.

A log whose summary, footer or data section is damaged, or that is cut inside a record, raises
`LogError` with one line naming the file and where the damage is (a byte offset, a chunk). The
one exception: `tallies` (``count``) of a finished log whose summary is intact but whose data
section is damaged answers from the run's own ``tallies`` metadata, when that record passes its
own checksum, and says on stderr that the data section is damaged.

A log without a summary (the run was killed before ``finish``) ends at a record boundary: it is
read record by record, up to its last chunk, and reported as unfinished. The recorder closes a
chunk at least every second of wall time, so such a file holds the run up to about a second
before it stopped; `completion` says how far the run got.

Every problem with the file itself is a `LogError` with a one-line message; the CLI turns it into
``error: ...`` and exit code 2.
"""

from __future__ import annotations

import heapq
import io
import json
import logging
import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (AttachmentIndex, Channel, ChunkIndex, Metadata, MetadataIndex, Schema,
                          Statistics, SummaryOffset)
from mcap.summary import Summary

from agent.records import (COND_INIT, FATES, MESSAGE_KINDS, NS, TOPIC_ERROR, TOPIC_FORMATION,
                           Record, from_log, parse_topic)
from agent.records import topic as agent_topic

from .errors import LogError
from .recorder import CHECKSUM_KEY, LIBRARY, PROFILE, metadata_checksum
from .tallies import Tally

MAGIC = b"\x89MCAP0\r\n"
#: Bytes of the footer record (opcode, length, summary_start, summary_offset_start, summary_crc)
#: and of the DataEnd record (opcode, length, data_section_crc).
FOOTER_BYTES = 1 + 8 + 8 + 8 + 4
DATA_END_BYTES = 1 + 8 + 4
#: A chunk claiming more uncompressed bytes than this is damaged (the recorder closes chunks at
#: 1 MiB; the bound keeps a damaged size field from allocating gigabytes).
MAX_CHUNK_BYTES = 256 * 1024 * 1024
#: What can go wrong while decoding damaged bytes (besides our own `_Damaged`).
_DECODE_ERRORS = (McapError, ValueError, KeyError, IndexError, TypeError, struct.error, EOFError, OverflowError,
                  UnicodeDecodeError, MemoryError, RecursionError, AttributeError)
#: Records of the data section (outside chunks) a log may hold, and those inside chunks.
_DATA_OPS = {Opcode.HEADER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK,
             Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT, Opcode.METADATA, Opcode.DATA_END}
_OP_NAMES = {int(op): op.name.lower().replace("_", " ") for op in Opcode}

_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")

log = logging.getLogger(__name__)


def _warn(msg: str) -> None:
    log.warning(msg)


def _why(exc: BaseException) -> str:
    """An exception as a short phrase (some of the mcap library's have no message)."""
    return _one_line(str(exc) or type(exc).__name__, 160)


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


class _Damaged(Exception):
    """Where the bytes of a log stop making sense: ``offset`` (a byte of the file), ``what``."""

    def __init__(self, offset: int, what: str, truncated: bool = False) -> None:
        super().__init__(what)
        self.offset = offset
        self.what = what
        self.truncated = truncated


@dataclass
class _Chunk:
    """A chunk, decoded and checked: its messages as (log_time, channel id, JSON bytes)."""

    offset: int
    messages: list[tuple[int, int, bytes]]
    channels: list[Channel]
    index: dict[int, list[tuple[int, int]]]   # channel id -> [(log_time, offset in the chunk)]


@dataclass(frozen=True)
class Completion:
    """How far a run got: ``completed``, the virtual time reached and the horizon (s), and why
    it stopped when it did not complete (``interrupted``, ``failed: <reason>``, or ``unfinished
    log (no summary)`` for a log without run_info)."""

    completed: bool
    virtual_time_reached_s: float | None
    horizon_s: float | None
    why: str | None = None

    @property
    def label(self) -> str | None:
        """``incomplete: stopped at X s of Y s (why)``, or None for a completed run."""
        if self.completed:
            return None
        reached = "?" if self.virtual_time_reached_s is None else f"{self.virtual_time_reached_s:.6g}"
        horizon = "?" if self.horizon_s is None else f"{self.horizon_s:.6g}"
        return f"incomplete: stopped at {reached} s of {horizon} s ({self.why})"

    def to_json(self) -> dict[str, Any]:
        return {"completed": self.completed, "virtual_time_reached_s": self.virtual_time_reached_s,
                "incomplete": self.label}


# ---------------------------------------------------------------------- record checks
def _finite(v: Any) -> bool:
    return (type(v) is float and math.isfinite(v)) or type(v) is int


def _norm(v: Any) -> bool:
    return _finite(v) and v >= 0


def _vector(v: Any) -> bool:
    return type(v) is list and 0 < len(v) <= 4096 and all(map(_finite, v))


_MESSAGE_KEYS = frozenset(("t", "t_ns", "sender", "receiver", "kind", "bytes"))
_MESSAGE_OPTIONAL = frozenset(("fate", "arrival_ns", "resent"))
_EVENT_KEYS = frozenset(("t", "t_ns", "agent", "condition", "p_norm", "e_norm", "eps_norm", "next_t"))
_EVENT_OPTIONAL = frozenset(("T1", "T2", "details", "t_sample_ns", "neighbours", "ages_ns"))
_STATE_KEYS = frozenset(("t", "t_ns", "agent", "x", "x_hat", "z", "p_norm", "e_norm", "eps_norm"))
_FORMATION_KEYS = frozenset(("t", "t_ns", "D"))
_ERROR_KEYS = frozenset(("t", "t_ns", "agent", "message"))


class _Checker:
    """Checks decoded records against what the run can hold (see the module's doc).

    ``conditions`` None: the run's conditions are not known (any string passes);
    ``horizon_ns`` None: no upper bound on time."""

    def __init__(self, n: int, conditions: frozenset[str] | None, horizon_ns: int | None) -> None:
        self.n = n
        self.conditions = conditions
        self.horizon_ns = horizon_ns
        self._topics: dict[str, tuple[int | None, str]] = {}
        self._by_chan: dict[str, Callable[[int | None, dict], str | None]] = {
            "message": self._message, "event": self._event, "state": self._state,
            "formation": self._formation, "error": self._error}

    def topic(self, name: str) -> str | None:
        """Why ``name`` is not a topic of this run, or None."""
        if name in self._topics:
            return None
        agent, chan = parse_topic(name)
        if name in (TOPIC_FORMATION, TOPIC_ERROR):
            pass
        elif agent is None or chan not in ("message", "event", "state"):
            return f"{name!r} is not a topic of this tool's logs"
        elif not 1 <= agent <= self.n:
            return f"{name!r} names agent {agent}; the run has agents 1..{self.n}"
        self._topics[name] = (agent, chan)
        return None

    def __call__(self, name: str, t_ns: int, obj: Any) -> str | None:
        """Why the record ``obj`` (decoded JSON) on ``name`` at log time ``t_ns`` cannot be, or None."""
        if name not in self._topics:
            problem = self.topic(name)
            if problem:
                return problem
        agent, chan = self._topics[name]
        if type(obj) is not dict:
            return f"a JSON {type(obj).__name__}, not an object"
        t = obj.get("t_ns")
        if type(t) is not int or t != t_ns:
            return f"t_ns = {_one_line(repr(t), 40)}, its log time is {t_ns}"
        if t < 0 or (self.horizon_ns is not None and t > self.horizon_ns):
            return f"t_ns = {t} is outside the run's horizon [0, {self.horizon_ns}]"
        ts = obj.get("t")
        if type(ts) is not float or ts != t / NS:
            return f"t = {_one_line(repr(ts), 40)} is not t_ns in s"
        return self._by_chan[chan](agent, obj)

    def _agent(self, v: Any, what: str) -> str | None:
        if type(v) is not int or not 1 <= v <= self.n:
            return f"{what} = {_one_line(repr(v), 40)}; the run has agents 1..{self.n}"
        return None

    @staticmethod
    def _keys(obj: dict, required: frozenset, optional: frozenset = frozenset()) -> str | None:
        keys = obj.keys()
        if not required <= keys:
            return f"missing field(s) {sorted(required - keys)}"
        if not keys <= required | optional:
            return f"unknown field(s) {sorted(keys - required - optional)[:4]}"
        return None

    def _message(self, agent: int | None, m: dict) -> str | None:
        problem = self._keys(m, _MESSAGE_KEYS, _MESSAGE_OPTIONAL)
        if problem:
            return problem
        if m["sender"] != agent or type(m["sender"]) is not int:
            return f"sender = {_one_line(repr(m['sender']), 40)} on the channel of agent {agent}"
        problem = self._agent(m["receiver"], "receiver")
        if problem:
            return problem
        if m["receiver"] == agent:
            return f"agent {agent} sends to itself"
        if m["kind"] not in MESSAGE_KINDS:
            return f"kind = {_one_line(repr(m['kind']), 40)}; expected one of {', '.join(MESSAGE_KINDS)}"
        if type(m["bytes"]) is not int or m["bytes"] < 0:
            return f"bytes = {_one_line(repr(m['bytes']), 40)}"
        if "fate" in m and m["fate"] not in FATES:
            return f"fate = {_one_line(repr(m['fate']), 40)}; expected one of {', '.join(FATES)}"
        if "arrival_ns" in m and (type(m["arrival_ns"]) is not int or m["arrival_ns"] < -1):
            return f"arrival_ns = {_one_line(repr(m['arrival_ns']), 40)}"
        if "resent" in m and type(m["resent"]) is not bool:
            return f"resent = {_one_line(repr(m['resent']), 40)}"
        return None

    def _event(self, agent: int | None, e: dict) -> str | None:
        problem = self._keys(e, _EVENT_KEYS, _EVENT_OPTIONAL)
        if problem:
            return problem
        if e["agent"] != agent or type(e["agent"]) is not int:
            return f"agent = {_one_line(repr(e['agent']), 40)} on the channel of agent {agent}"
        c = e["condition"]
        if type(c) is not str or (self.conditions is not None and c not in self.conditions):
            known = ", ".join(sorted(self.conditions or ()))
            return f"condition = {_one_line(repr(c), 40)}; the rule's conditions are {known}"
        for k in ("p_norm", "e_norm", "eps_norm"):
            if not _norm(e[k]):
                return f"{k} = {_one_line(repr(e[k]), 40)}"
        for k in ("next_t", "T1", "T2"):
            v = e.get(k)
            if v is not None and not _finite(v):
                return f"{k} = {_one_line(repr(v), 40)}"
        d = e.get("details")
        if d is not None and (type(d) is not dict or not all(_finite(v) for v in d.values())):
            return f"details = {_one_line(repr(d), 60)}"
        if "t_sample_ns" in e and (type(e["t_sample_ns"]) is not int or e["t_sample_ns"] < 0):
            return f"t_sample_ns = {_one_line(repr(e['t_sample_ns']), 40)}"
        nb, ages = e.get("neighbours", []), e.get("ages_ns", [])
        if type(nb) is not list or type(ages) is not list or len(nb) != len(ages) \
                or any(self._agent(j, "neighbour") for j in nb) \
                or not all(type(a) is int and a >= -1 for a in ages):
            return f"neighbours = {_one_line(repr(nb), 40)}, ages_ns = {_one_line(repr(ages), 40)}"
        return None

    def _state(self, agent: int | None, s: dict) -> str | None:
        problem = self._keys(s, _STATE_KEYS)
        if problem:
            return problem
        if s["agent"] != agent or type(s["agent"]) is not int:
            return f"agent = {_one_line(repr(s['agent']), 40)} on the channel of agent {agent}"
        for k in ("x", "x_hat", "z"):
            if not _vector(s[k]):
                return f"{k} = {_one_line(repr(s[k]), 60)}"
        for k in ("p_norm", "e_norm", "eps_norm"):
            if not _norm(s[k]):
                return f"{k} = {_one_line(repr(s[k]), 40)}"
        return None

    def _formation(self, _agent: int | None, f: dict) -> str | None:
        problem = self._keys(f, _FORMATION_KEYS)
        if problem:
            return problem
        if not _norm(f["D"]):
            return f"D = {_one_line(repr(f['D']), 40)}"
        return None

    def _error(self, _agent: int | None, r: dict) -> str | None:
        problem = self._keys(r, _ERROR_KEYS)
        if problem:
            return problem
        if r["agent"] is not None and self._agent(r["agent"], "agent"):
            return self._agent(r["agent"], "agent")
        if type(r["message"]) is not str:
            return f"message = {_one_line(repr(r['message']), 40)}"
        return None


# ---------------------------------------------------------------------- the file
class Log:
    """One MCAP log of this tool, opened and checked: magic, header profile, summary and data
    section CRCs.

    Use `open_log`. Attributes: ``path``, ``size`` (bytes), ``finished`` (True when the file has
    an intact summary section), ``summary`` (the `mcap` Summary or None), ``damage`` (where the
    data section of a finished log is damaged, or None; every read of records then raises).
    """

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        self.path = p
        if not p.exists():
            raise LogError(f"{p}: no such file")
        if p.is_dir():
            raise LogError(f"{p}: is a directory; expected an MCAP file")
        self.size = p.stat().st_size
        self.summary: Summary | None = None
        self.damage: str | None = None
        self._data_end: int | None = None    # offset of the DataEnd record (finished logs)
        self._data_crc = 0
        self._metadata: dict[str, Any] | None = None
        self._checker_: _Checker | None = None
        self._channels: dict[int, str] | None = None
        self._last_ns: int | None = None
        self._verified = False
        try:
            with open(p, "rb") as f:
                magic = f.read(8)
                if magic != MAGIC:
                    raise LogError(f"{p}: not an MCAP file (it does not start with the MCAP magic bytes)")
                head = f.read(9)
                if len(head) < 9:
                    raise LogError(f"{p}: truncated MCAP file ({self.size} bytes, no header record)")
                op, length = _HEAD.unpack(head)
                if op != Opcode.HEADER or length > self.size - 17:
                    raise LogError(f"{p}: damaged MCAP file (no header record after the magic bytes)")
                body = ReadDataStream(io.BytesIO(f.read(length)))
                try:
                    self.profile = body.read_prefixed_string()
                    self.library = body.read_prefixed_string()
                except _DECODE_ERRORS as exc:
                    raise LogError(f"{p}: damaged MCAP file: the header record at byte 8 is damaged "
                                   f"({_why(exc)})") from None
                self._read_summary(f)
                if self.summary is not None and self._data_crc:
                    if self._crc(f, 0, self._data_end) != self._data_crc:  # type: ignore[arg-type]
                        self.damage = self._locate(f)
        except OSError as exc:
            raise LogError(f"{p}: cannot read: {_one_line(exc)}") from None
        if self.damage is None and self.profile != PROFILE:
            raise LogError(f"{p}: an MCAP log of another tool (profile {self.profile!r}, "
                           f"library {self.library!r}; expected profile {PROFILE!r})")
        self.finished = self.summary is not None

    # ------------------------------------------------------------------ errors
    def _error(self, d: _Damaged) -> LogError:
        kind = "truncated" if d.truncated else "damaged"
        return LogError(f"{self.path}: {kind} MCAP file: {_one_line(d.what)}")

    def _require_intact(self) -> None:
        if self.damage is not None:
            raise LogError(f"{self.path}: damaged MCAP file: {self.damage}")

    # ------------------------------------------------------------------ summary
    def _read_summary(self, f) -> None:
        """The summary section, checked against the footer's CRC; None when the file has none
        (it does not end with the closing magic: the writer never finished)."""
        p = self.path
        if self.size < 8 + 9 + DATA_END_BYTES + FOOTER_BYTES + 8:
            return
        f.seek(self.size - 8)
        if f.read(8) != MAGIC:  # no closing magic: the writer never finished
            return
        foot = self.size - 8 - FOOTER_BYTES
        f.seek(foot)
        raw = f.read(FOOTER_BYTES)
        op, length, start, offsets, crc = struct.unpack("<BQQQI", raw)
        if op != Opcode.FOOTER or length != FOOTER_BYTES - 9:
            raise LogError(f"{p}: damaged MCAP file: no footer record at byte {foot}, before the "
                           "closing magic bytes")
        if start == 0:
            return  # finished without a summary section: read as a stream
        if not 8 + 9 + DATA_END_BYTES <= start <= foot or (offsets and not start <= offsets <= foot):
            raise LogError(f"{p}: damaged MCAP file: the footer at byte {foot} points outside the "
                           f"file (summary at byte {start}, summary offsets at byte {offsets})")
        f.seek(start)
        data = f.read(foot - start)
        if crc and zlib.crc32(raw[:FOOTER_BYTES - 4], zlib.crc32(data)) != crc:
            raise LogError(f"{p}: damaged MCAP file: the summary section (bytes {start}-{foot + 25}) "
                           "fails its CRC")
        summary = Summary()
        pos = 0
        try:
            while pos < len(data):
                rop, rlen = _HEAD.unpack_from(data, pos)
                body = data[pos + 9:pos + 9 + rlen]
                if len(body) != rlen:
                    raise ValueError(f"the record at byte {start + pos} runs past the footer")
                s = ReadDataStream(io.BytesIO(body))
                if rop == Opcode.SCHEMA:
                    r = Schema.read(s)
                    summary.schemas[r.id] = r
                elif rop == Opcode.CHANNEL:
                    c = Channel.read(s)
                    summary.channels[c.id] = c
                elif rop == Opcode.STATISTICS:
                    summary.statistics = Statistics.read(s)
                elif rop == Opcode.CHUNK_INDEX:
                    summary.chunk_indexes.append(ChunkIndex.read(s))
                elif rop == Opcode.METADATA_INDEX:
                    summary.metadata_indexes.append(MetadataIndex.read(s))
                elif rop == Opcode.ATTACHMENT_INDEX:
                    summary.attachment_indexes.append(AttachmentIndex.read(s))
                elif rop == Opcode.SUMMARY_OFFSET:
                    SummaryOffset.read(s)
                pos += 9 + rlen
        except _DECODE_ERRORS as exc:
            raise LogError(f"{p}: damaged MCAP summary section: {_why(exc)}") from None
        de = start - DATA_END_BYTES
        f.seek(de)
        dop, dlen, dcrc = struct.unpack("<BQI", f.read(DATA_END_BYTES))
        if dop != Opcode.DATA_END or dlen != 4:
            raise LogError(f"{p}: damaged MCAP file: no DataEnd record at byte {de}, before the "
                           f"summary section at byte {start}")
        for ci in summary.chunk_indexes:
            if not 17 <= ci.chunk_start_offset < ci.chunk_start_offset + ci.chunk_length <= de:
                raise LogError(f"{p}: damaged MCAP summary section: a chunk index points outside "
                               f"the data section (byte {ci.chunk_start_offset})")
        for mi in summary.metadata_indexes:
            if not 17 <= mi.offset < mi.offset + mi.length <= de:
                raise LogError(f"{p}: damaged MCAP summary section: a metadata index points outside "
                               f"the data section (byte {mi.offset})")
        self.summary, self._data_end, self._data_crc = summary, de, dcrc

    @staticmethod
    def _crc(f, start: int, end: int) -> int:
        f.seek(start)
        crc, left = 0, end - start
        while left > 0:
            block = f.read(min(left, 1 << 20))
            if not block:
                break
            crc = zlib.crc32(block, crc)
            left -= len(block)
        return crc

    def _locate(self, f, crc_failed: bool = True) -> str | None:
        """Where the data section of a finished log that fails its CRC is damaged (with
        ``crc_failed=False``: None when no record is found damaged)."""
        assert self.summary is not None and self._data_end is not None
        chunks = {ci.chunk_start_offset: ci for ci in self.summary.chunk_indexes}
        metas = {mi.offset: mi for mi in self.summary.metadata_indexes}
        seen_chunks: set[int] = set()
        seen_metas: set[int] = set()
        try:
            for off, op, rec in self._walk(f, decode=True, end=self._data_end, chunk_indexes=chunks):
                if op == Opcode.HEADER and rec != (PROFILE, LIBRARY):
                    raise _Damaged(off, f"the header record at byte {off} is damaged (profile "
                                        f"{_one_line(repr(rec[0]), 40)}, library "
                                        f"{_one_line(repr(rec[1]), 40)})")
                if op == Opcode.CHUNK:
                    seen_chunks.add(off)
                elif op == Opcode.METADATA:
                    mi = metas.get(off)
                    if mi is None or mi.name != rec[0]:
                        raise _Damaged(off, f"the metadata record at byte {off} is not the one "
                                            "the summary's metadata index names")
                    seen_metas.add(off)
        except _Damaged as d:
            return _one_line(d.what)
        missing = sorted(set(chunks) - seen_chunks) + sorted(set(metas) - seen_metas)
        if missing:
            return f"the summary indexes a record at byte {missing[0]} that the data section does not hold"
        if not crc_failed:
            return None
        return (f"the data section (bytes 0-{self._data_end}) fails its CRC, though every record in "
                "it that has a checksum of its own is intact (the damage is in the header or in the "
                f"DataEnd record at byte {self._data_end})")

    def verify(self) -> None:
        """Check the data section of a finished log whose writer gave it no CRC (logs of older
        versions of this tool) chunk by chunk, as `_locate` does; sets ``damage``. (A log with a
        data section CRC was checked when opened; one without a summary is checked as read.)"""
        if self.summary is None or self._data_crc or self._verified:
            return
        self._verified = True
        with open(self.path, "rb") as f:
            where = self._locate(f, crc_failed=False)
        if where is not None:
            self.damage = where

    def channel_counts(self) -> dict[str, int] | None:
        """Messages per topic from the summary's statistics (None without a summary)."""
        if self.summary is None or self.summary.statistics is None:
            return None
        by_id = self.summary.statistics.channel_message_counts
        return {ch.topic: int(by_id.get(cid, 0)) for cid, ch in self.summary.channels.items()}

    # ------------------------------------------------------------------ the data section
    def _walk(self, f, *, decode: bool, end: int | None = None,
              chunk_indexes: dict[int, ChunkIndex] | None = None) -> Iterator[tuple[int, int, Any]]:
        """The records of the data section read one by one from the start: (offset, opcode, what).

        ``what``: (profile, library) for the header, (name, value, checksummed) for metadata, a
        `_Chunk` for a chunk when ``decode`` (else None), the record for a schema or channel, the
        CRC for DataEnd (the walk stops there). Raises `_Damaged` where the bytes stop making
        sense, or where a record runs past ``end`` (default: the end of the file)."""
        end = self.size if end is None else end
        f.seek(8)
        off = 8
        index: dict[int, list[tuple[int, int]]] = {}  # the message index the last chunk implies
        index_of = 0
        while off < end:
            head = f.read(9)
            if len(head) < 9:
                raise _Damaged(off, f"the record at byte {off} is cut off by the end of the file "
                                    f"({self.size} bytes)", truncated=True)
            op, length = _HEAD.unpack(head)
            name = _OP_NAMES.get(op, f"opcode 0x{op:02x}")
            if op not in _DATA_OPS or (op == Opcode.HEADER) != (off == 8):
                raise _Damaged(off, f"no valid record at byte {off} (a {name} record there)")
            if length > end - off - 9:
                if end == self.size:
                    raise _Damaged(off, f"the {name} record at byte {off} runs past the end of the "
                                        f"file ({self.size} bytes)", truncated=True)
                raise _Damaged(off, f"the {name} record at byte {off} ({length} bytes) runs past "
                                    f"the end of the data section (byte {end})")
            if op == Opcode.CHUNK and not decode:
                f.seek(length, io.SEEK_CUR)
                off += 9 + length
                continue
            body = f.read(length)
            if len(body) < length:
                raise _Damaged(off, f"the {name} record at byte {off} runs past the end of the "
                                    f"file ({self.size} bytes)", truncated=True)
            if op != Opcode.MESSAGE_INDEX:
                index = {}
            if op == Opcode.HEADER:
                try:
                    s = ReadDataStream(io.BytesIO(body))
                    yield off, op, (s.read_prefixed_string(), s.read_prefixed_string())
                except _DECODE_ERRORS as exc:
                    raise _Damaged(off, f"the header record is damaged: {_why(exc)}") from None
            elif op == Opcode.METADATA:
                yield off, op, _metadata_record(off, body)
            elif op == Opcode.CHUNK:
                ci = None
                if chunk_indexes is not None:
                    ci = chunk_indexes.get(off)
                    if ci is None:
                        raise _Damaged(off, f"the chunk at byte {off} is not in the summary's "
                                            "chunk index")
                chunk = _decode_chunk(off, body, ci)
                index, index_of = chunk.index, off
                yield off, op, chunk
            elif op == Opcode.MESSAGE_INDEX and decode:
                _check_message_index(off, body, index, index_of)
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                try:
                    s = ReadDataStream(io.BytesIO(body))
                    yield off, op, (Schema.read(s) if op == Opcode.SCHEMA else Channel.read(s))
                except _DECODE_ERRORS as exc:
                    raise _Damaged(off, f"the {name} record at byte {off} is damaged: {_why(exc)}") from None
            elif op == Opcode.MESSAGE:
                raise _Damaged(off, f"a message record outside any chunk at byte {off}")
            elif op == Opcode.DATA_END:
                if length < 4:
                    raise _Damaged(off, f"the DataEnd record at byte {off} is damaged")
                yield off, op, struct.unpack_from("<I", body)[0]
                return
            off += 9 + length

    def _stream_messages(self, f) -> tuple[list[tuple[int, int, int, int, bytes]], dict[int, str]]:
        """The messages of a log without a summary, as (log_time, chunk offset, index in the
        chunk, channel id, JSON bytes) in the order written, and its channels."""
        messages: list[tuple[int, int, int, int, bytes]] = []
        channels: dict[int, str] = {}
        for off, op, rec in self._unfinished(f, decode=True):
            if op == Opcode.CHUNK:
                for c in rec.channels:
                    channels[c.id] = c.topic
                for k, (t, cid, data) in enumerate(rec.messages):
                    if cid not in channels:
                        raise _Damaged(off, f"the chunk at byte {off} holds a message on channel "
                                            f"{cid}, which no channel record declares")
                    messages.append((t, off, k, cid, data))
            elif op == Opcode.CHANNEL:
                channels[rec.id] = rec.topic
        self._channels = channels
        return messages, channels

    def _unfinished(self, f, *, decode: bool) -> Iterator[tuple[int, int, Any]]:
        """`_walk` of a log without a summary; a DataEnd record there means its end is damaged."""
        for off, op, rec in self._walk(f, decode=decode):
            if op == Opcode.DATA_END:
                foot = self.size - 8 - FOOTER_BYTES
                f.seek(max(foot, 0))
                if foot > off and f.read(1) == bytes([Opcode.FOOTER]):
                    raise _Damaged(self.size - 8, f"the closing magic bytes (at byte "
                                                  f"{self.size - 8}) are damaged")
                raise _Damaged(off, f"the file ends ({self.size} bytes) after its data section "
                                    f"(which ends at byte {off}) without a complete summary and "
                                    "footer", truncated=True)
            yield off, op, rec

    # ------------------------------------------------------------------ metadata
    def metadata(self) -> dict[str, Any]:
        """Every metadata record, ``{"json": ...}`` decoded (from the summary's index if any)."""
        if self._metadata is not None:
            return self._metadata
        out: dict[str, Any] = {}
        try:
            with open(self.path, "rb") as f:
                if self.summary is not None:
                    for mi in self.summary.metadata_indexes:
                        f.seek(mi.offset)
                        raw = f.read(mi.length)
                        if len(raw) < 9 or _HEAD.unpack_from(raw)[0] != Opcode.METADATA:
                            raise _Damaged(mi.offset, f"no metadata record at byte {mi.offset}, "
                                                      "where the summary's metadata index points")
                        name, value, checked = _metadata_record(mi.offset, raw[9:])
                        if name != mi.name:
                            raise _Damaged(mi.offset, f"the metadata record at byte {mi.offset} is "
                                                      f"named {name!r}; its index says {mi.name!r}")
                        if self.damage is not None and not checked:
                            self._require_intact()
                        out[name] = value
                else:
                    for _off, op, rec in self._unfinished(f, decode=False):
                        if op == Opcode.METADATA:
                            out[rec[0]] = rec[1]
        except _Damaged as d:
            if self.damage is not None:
                self._require_intact()
            raise self._error(d) from None
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read: {_one_line(exc)}") from None
        self._metadata = out
        return out

    def require(self, name: str) -> Any:
        """Metadata record ``name``; a `LogError` naming it when the log lacks it."""
        meta = self.metadata()
        if name not in meta:
            raise LogError(f"{self.path}: no {name!r} metadata in the log (has {sorted(meta)}); "
                           "was it written by `python -m orchestrator run`?")
        return meta[name]

    def channels(self) -> dict[int, str]:
        """Channel id -> topic (from the summary; from the chunks of a log without one)."""
        if self._channels is None:
            if self.summary is not None:
                self._channels = {cid: c.topic for cid, c in self.summary.channels.items()}
            else:
                self._require_intact()
                try:
                    with open(self.path, "rb") as f:
                        chans: dict[int, str] = {}
                        for _off, op, rec in self._unfinished(f, decode=True):
                            if op == Opcode.CHUNK:
                                chans.update((c.id, c.topic) for c in rec.channels)
                            elif op == Opcode.CHANNEL:
                                chans[rec.id] = rec.topic
                except _Damaged as d:
                    raise self._error(d) from None
                self._channels = chans
        return self._channels

    def _checker(self) -> _Checker:
        """The checks of this run's records (agents, conditions and horizon from the metadata)."""
        if self._checker_ is not None:
            return self._checker_
        meta = self.metadata()
        sc = meta.get("scenario")
        n = None
        horizon_ns = None
        if isinstance(sc, dict):
            graph = sc.get("graph")
            if isinstance(graph, dict) and type(graph.get("n")) is int and graph["n"] >= 1:
                n = graph["n"]
            h = (sc.get("run") or {}).get("horizon") if isinstance(sc.get("run"), dict) else None
            if _finite(h) and h > 0:
                horizon_ns = int(round(h * NS))
        if n is None:
            ids = [parse_topic(t)[0] for t in self.channels().values()]
            n = max([i for i in ids if i is not None] or [0])
        conditions = _declared_conditions(meta.get("run"))
        checker = _Checker(n, None if conditions is None else frozenset(conditions) | {COND_INIT},
                           horizon_ns)
        if self.summary is not None:  # (a log without one: each record's topic is checked)
            for name in self.channels().values():
                problem = checker.topic(name)
                if problem:
                    raise LogError(f"{self.path}: a channel that does not belong to this run: {problem}")
        self._checker_ = checker
        return checker

    # ------------------------------------------------------------------ records
    def _messages(self, want: set[str] | None, start_ns: int | None,
                  end_ns: int | None) -> Iterator[tuple[str, int, bytes, int]]:
        """(topic, log_time, JSON bytes, offset of its chunk) in log-time order (ties in the
        order written), every chunk checked."""
        lo = -1 if start_ns is None else start_ns
        hi = (1 << 64) if end_ns is None else end_ns
        with open(self.path, "rb") as f:
            if self.summary is None:
                messages, channels = self._stream_messages(f)
                messages.sort(key=lambda m: (m[0], m[1], m[2]))
                self._last_ns = messages[-1][0] if messages else 0
                for t, off, _k, cid, data in messages:
                    topic = channels[cid]
                    if lo <= t <= hi and (want is None or topic in want):
                        yield topic, t, data, off
                return
            channels = self.channels()
            wanted_ids = None if want is None else {cid for cid, tp in channels.items() if tp in want}
            cis = [ci for ci in self.summary.chunk_indexes
                   if ci.message_end_time >= lo and ci.message_start_time <= hi
                   and (wanted_ids is None or not ci.message_index_offsets
                        or wanted_ids & ci.message_index_offsets.keys())]
            cis.sort(key=lambda ci: (ci.message_start_time, ci.chunk_start_offset))
            heap: list[tuple[int, int, int, int, bytes]] = []
            k = 0
            while k < len(cis) or heap:
                while k < len(cis) and (not heap or cis[k].message_start_time <= heap[0][0]):
                    ci = cis[k]
                    k += 1
                    f.seek(ci.chunk_start_offset)
                    raw = f.read(ci.chunk_length)
                    off = ci.chunk_start_offset
                    if len(raw) != ci.chunk_length or _HEAD.unpack_from(raw)[0] != Opcode.CHUNK \
                            or _HEAD.unpack_from(raw)[1] != ci.chunk_length - 9:
                        raise _Damaged(off, f"no chunk at byte {off}, where the summary's chunk "
                                            "index points")
                    chunk = _decode_chunk(off, raw[9:], ci)
                    for j, (t, cid, data) in enumerate(chunk.messages):
                        if cid not in channels:
                            raise _Damaged(off, f"the chunk at byte {off} holds a message on "
                                                f"channel {cid}, which the summary does not declare")
                        if lo <= t <= hi and (wanted_ids is None or cid in wanted_ids):
                            heapq.heappush(heap, (t, off, j, cid, data))
                if heap:
                    t, off, _j, cid, data = heapq.heappop(heap)
                    yield channels[cid], t, data, off

    def checked_records(self, topics: list[str] | None = None, start_ns: int | None = None,
                        end_ns: int | None = None) -> Iterator[tuple[str, int, bytes, dict]]:
        """(topic, log_time, JSON bytes, decoded record) in log-time order, every record checked
        against the run (see the module's doc); ``start_ns``, ``end_ns``: inclusive bounds."""
        self._require_intact()
        check = self._checker()
        want = set(topics) if topics is not None else None
        try:
            for topic, t, data, off in self._messages(want, start_ns, end_ns):
                try:
                    obj = json.loads(data)
                except (ValueError, UnicodeDecodeError, RecursionError) as exc:
                    raise _Damaged(off, f"the record on {topic} at {t} ns (in the chunk at byte "
                                        f"{off}) is not JSON: {_why(exc)}") from None
                problem = check(topic, t, obj)
                if problem:
                    raise LogError(f"{self.path}: the record on {topic} at {t} ns (in the chunk at "
                                   f"byte {off}) is not a record of this run: {_one_line(problem)}")
                yield topic, t, data, obj
        except _Damaged as d:
            raise self._error(d) from None
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read: {_one_line(exc)}") from None

    def raw_records(self, topics: list[str] | None = None, start_ns: int | None = None,
                    end_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log_time, JSON bytes) in log-time order (ties in the order written), checked.

        ``start_ns`` and ``end_ns`` are inclusive bounds on log_time.
        """
        for topic, t, data, _obj in self.checked_records(topics, start_ns, end_ns):
            yield topic, t, data

    def records(self, topics: list[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[tuple[str, int, dict]]:
        """(topic, log_time, decoded JSON) in log-time order, checked."""
        for topic, t, _data, obj in self.checked_records(topics, start_ns, end_ns):
            yield topic, t, obj

    def typed_records(self, topics: list[str] | None = None, start_ns: int | None = None,
                      end_ns: int | None = None) -> Iterator[Record]:
        """The records as `agent.records` objects, in log-time order, checked."""
        for name, t, obj in self.records(topics, start_ns, end_ns):
            try:
                yield from_log(name, obj)
            except (KeyError, TypeError, ValueError) as exc:
                raise LogError(f"{self.path}: the record on {name} at {t} ns is not a record of "
                               f"this tool: {type(exc).__name__}: {exc}") from None

    def last_time_ns(self) -> int:
        """The largest log time recorded (0 for a log without records): from the summary's
        statistics, else by a pass over the records."""
        if self.summary is not None and self.summary.statistics is not None:
            return int(self.summary.statistics.message_end_time)
        if self._last_ns is None:  # (a pass over the records of an unfinished log sets it)
            for _ in self.checked_records([]):
                pass
        return self._last_ns or 0


# ---------------------------------------------------------------------- decoding helpers
def _metadata_record(off: int, body: bytes) -> tuple[str, Any, bool]:
    """(name, value, checksummed) of a metadata record's body; its checksum checked if it has one."""
    try:
        m = Metadata.read(ReadDataStream(io.BytesIO(body)))
    except _DECODE_ERRORS as exc:
        raise _Damaged(off, f"the metadata record at byte {off} is damaged: {_why(exc)}") from None
    checked = False
    if CHECKSUM_KEY in m.metadata:
        if m.metadata[CHECKSUM_KEY] != metadata_checksum(m.name, m.metadata.get("json", "")):
            raise _Damaged(off, f"the metadata record {_one_line(repr(m.name), 60)} at byte {off} "
                                "fails its checksum")
        checked = True
    if "json" not in m.metadata:
        return m.name, dict(m.metadata), checked
    try:
        return m.name, json.loads(m.metadata["json"]), checked
    except (ValueError, RecursionError) as exc:
        raise _Damaged(off, f"the metadata record {_one_line(repr(m.name), 60)} at byte {off} is "
                            f"not JSON: {_why(exc)}") from None


def _decompress(off: int, compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().stream_reader(data).read(size + 1)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
    raise _Damaged(off, f"the chunk at byte {off} names an unknown compression "
                        f"{_one_line(repr(compression), 40)}")


def _decode_chunk(off: int, body: bytes, index: ChunkIndex | None) -> _Chunk:
    """A chunk record's body, decompressed and checked (sizes, CRC, records, time range, and its
    entry ``index`` of the summary's chunk index when there is one)."""
    where = f"the chunk at byte {off}"
    try:
        start, end, usize, ucrc = _CHUNK_HEAD.unpack_from(body, 0)
        (clen,) = struct.unpack_from("<I", body, 28)
        if clen > 16:
            raise ValueError(f"a compression name of {clen} bytes")
        compression = body[32:32 + clen].decode("ascii")
        (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
    except _DECODE_ERRORS as exc:
        raise _Damaged(off, f"{where} is damaged: {_why(exc)}") from None
    if 40 + clen + dlen != len(body):
        raise _Damaged(off, f"{where} is damaged: its lengths do not add up ({dlen} bytes of data "
                            f"in a record of {len(body) + 9})")
    if usize > MAX_CHUNK_BYTES:
        raise _Damaged(off, f"{where} is damaged: it claims {usize} bytes uncompressed")
    if index is not None and (index.message_start_time, index.message_end_time, index.uncompressed_size,
                              index.compression, index.compressed_size) != (start, end, usize,
                                                                            compression, dlen):
        raise _Damaged(off, f"{where} does not match its entry in the summary's chunk index")
    try:
        data = _decompress(off, compression, body[40 + clen:], usize)
    except _Damaged:
        raise
    except Exception as exc:  # zstandard and lz4 raise their own error types
        raise _Damaged(off, f"{where} cannot be decompressed: {_why(exc)}") from None
    if len(data) != usize:
        raise _Damaged(off, f"{where} is damaged: {len(data)} bytes uncompressed, it claims {usize}")
    if ucrc and zlib.crc32(data) != ucrc:
        raise _Damaged(off, f"{where} fails its CRC")
    messages: list[tuple[int, int, bytes]] = []
    channels: list[Channel] = []
    idx: dict[int, list[tuple[int, int]]] = {}
    pos, n = 0, len(data)
    unpack_head, unpack_msg = _HEAD.unpack_from, _MSG.unpack_from
    try:
        while pos < n:
            op, ln = unpack_head(data, pos)
            b = pos + 9
            e = b + ln
            if e > n:
                raise ValueError(f"its record at {pos} runs past its end")
            if op == Opcode.MESSAGE:
                if ln < 22:
                    raise ValueError(f"a message record of {ln} bytes at {pos}")
                cid, _seq, t, _pub = unpack_msg(data, b)
                messages.append((t, cid, data[b + 22:e]))
                lst = idx.get(cid)
                if lst is None:
                    lst = idx[cid] = []
                lst.append((t, pos))
            elif op == Opcode.CHANNEL:
                channels.append(Channel.read(ReadDataStream(io.BytesIO(data[b:e]))))
            elif op == Opcode.SCHEMA:
                Schema.read(ReadDataStream(io.BytesIO(data[b:e])))
            else:
                raise ValueError(f"a {_OP_NAMES.get(op, f'0x{op:02x}')} record at {pos}")
            pos = e
    except _DECODE_ERRORS as exc:
        raise _Damaged(off, f"{where} passes its CRC but its records are damaged: {_why(exc)}") from None
    if messages:
        times = [m[0] for m in messages]
        if min(times) != start or max(times) != end:
            raise _Damaged(off, f"{where} is damaged: it claims messages from {start} to {end} ns, "
                                f"it holds {min(times)} to {max(times)} ns")
    return _Chunk(off, messages, channels, idx)


def _check_message_index(off: int, body: bytes, index: dict[int, list[tuple[int, int]]],
                         chunk_off: int) -> None:
    """A message index record against the chunk before it."""
    try:
        cid, n = struct.unpack_from("<HI", body)
        if n != len(body) - 6 or n % 16:
            raise ValueError("its length does not add up")
        entries = list(struct.iter_unpack("<QQ", body[6:]))
    except _DECODE_ERRORS as exc:
        raise _Damaged(off, f"the message index at byte {off} is damaged: {_why(exc)}") from None
    if index.get(cid) != entries:
        raise _Damaged(off, f"the message index at byte {off} does not match the chunk at byte "
                            f"{chunk_off}")


def _declared_conditions(run: Any) -> list[str] | None:
    """The conditions a log's ``run`` metadata declares (else those of its rule, if registered)."""
    if isinstance(run, dict):
        c = run.get("conditions")
        if isinstance(c, list) and c and all(isinstance(x, str) and x for x in c):
            return list(c)
        rule = run_rule(run)
        if rule:
            try:
                from agent import rules

                return list(rules.get_rule(rule).conditions)
            except Exception:  # an unknown rule, or a plugin that is not loaded
                return None
    return None


def open_log(path: str | Path | Log) -> Log:
    """Open and check a log (`LogError` with a one-line message when it is not one of ours)."""
    return path if isinstance(path, Log) else Log(path)


# ---------------------------------------------------------------------- module-level helpers
def metadata(path: str | Path | Log) -> dict[str, Any]:
    """Every metadata record of the log, its JSON decoded (via the summary when there is one)."""
    return open_log(path).metadata()


def has_summary(path: str | Path | Log) -> bool:
    return open_log(path).finished


def iter_records(path: str | Path | Log, topics: list[str] | None = None,
                 start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[str, int, dict]]:
    """(topic, log_time, decoded JSON) in log-time order; works on files without a summary."""
    return open_log(path).records(topics, start_ns, end_ns)


def n_agents(log: Log) -> int:
    """The number of agents of the run, from the scenario metadata or the channel names."""
    log = open_log(log)
    sc = log.metadata().get("scenario")
    if isinstance(sc, dict):
        try:
            n = sc["graph"]["n"]
            if type(n) is int and n >= 1:
                return n
        except (KeyError, TypeError):
            pass
    ids = {parse_topic(name)[0] for name in log.channels().values()} - {None}
    return max(ids) if ids else 0  # type: ignore[type-var]


def horizon_s(log: Log) -> float | None:
    """The run's horizon in s, from the scenario metadata (None when the log has none)."""
    sc = open_log(log).metadata().get("scenario")
    h = (sc.get("run") or {}).get("horizon") if isinstance(sc, dict) and isinstance(sc.get("run"), dict) else None
    return float(h) if _finite(h) and h > 0 else None


# ---------------------------------------------------------------------- completion
def completion(path: str | Path | Log, last_ns: int | None = None) -> Completion:
    """How far the run of a log got (see `Completion`).

    From the ``run_info`` metadata when the log has it (a finished log), with the reason from its
    ``error`` or the log's error record; for a log without a summary (killed hard), the last
    recorded time (``last_ns`` if the caller has it, else by a pass over the records) and
    "unfinished log (no summary)". `Completion.label` is the line to show, None when complete."""
    log = open_log(path)
    meta = log.metadata()
    horizon = horizon_s(log)
    info = meta.get("run_info")
    if not log.finished:
        if last_ns is None:
            last_ns = log.last_time_ns()
        return Completion(False, last_ns / NS, horizon, "unfinished log (no summary)")
    if not isinstance(info, dict):
        if last_ns is None:
            last_ns = log.last_time_ns()
        return Completion(True, last_ns / NS, horizon)
    done = info.get("completed", True) is not False
    reached = info.get("virtual_time_reached_s")
    reached = float(reached) if _finite(reached) else None
    if done:
        return Completion(True, reached, horizon)
    message = info.get("error")
    if not isinstance(message, str) and log.damage is None:
        errors = [r.get("message") for _tp, _t, r in log.records([TOPIC_ERROR])]
        message = errors[-1] if errors else None
    if message == "interrupted":
        why = "interrupted"
    elif isinstance(message, str):
        why = f"failed: {_one_line(message, 200)}"
    else:
        why = "failed"
    return Completion(False, reached, horizon, why)


def completion_label(path: str | Path | Log) -> str | None:
    """``incomplete: stopped at X s of Y s (why)`` for a run that did not complete, else None
    (for a figure's title, a table's footer)."""
    return completion(path).label


# ---------------------------------------------------------------------- tallies
def tallies(path: str | Path | Log, *, summary_if_damaged: bool = False) -> dict[str, Any]:
    """The counts of a run (the object `count --json` prints), with ``completed``,
    ``virtual_time_reached_s`` and ``incomplete`` (the `Completion` label or None).

    From the ``tallies`` metadata the recorder writes when it finishes, checked against the
    summary's channel statistics (messages and events per agent) and the run's agents and
    conditions; by a scan of every record, with a warning on stderr, for a file without a summary
    or whose tallies do not agree. ``summary_if_damaged``: for a finished log whose data section
    is damaged (``Log.damage``), answer from the ``tallies`` metadata when that record and the
    summary are intact, with ``damage`` saying where and a warning on stderr (else `LogError`).
    """
    log = open_log(path)
    log.verify()
    if log.damage is not None:
        if not summary_if_damaged:
            log._require_intact()
        return _tallies_despite_damage(log)
    meta = log.metadata()
    t = meta.get("tallies")
    if not log.finished:
        _warn(f"{log.path}: unfinished log (no summary: an interrupted run?); counting by a full "
              "scan of its records")
    elif t is None:
        _warn(f"{log.path} has no 'tallies' metadata; counting by a full scan")
    else:
        problem = _disagreement(t, log.channel_counts()) or _tallies_problem(t, log)
        if problem is None:
            return {**t, **completion(log).to_json(), "damage": None}
        _warn(f"{log.path}: the 'tallies' metadata disagree with the log "
              f"({problem}); counting by a full scan")
    return scan_tallies(log)


def _tallies_despite_damage(log: Log) -> dict[str, Any]:
    meta = log.metadata()  # only records that pass their own checksums
    t = meta.get("tallies")
    problem = "it has no 'tallies' metadata" if t is None else (
        _disagreement(t, log.channel_counts()) or _tallies_problem(t, log))
    if problem is not None:
        raise LogError(f"{log.path}: damaged MCAP file: {log.damage} (and the summary cannot stand "
                       f"in for the records: {_one_line(problem, 120)})")
    _warn(f"{log.path}: damaged MCAP file: {log.damage}; the counts are the run's own tallies, "
          "read through the intact summary (its records were not read)")
    return {**t, **completion(log).to_json(), "damage": log.damage}


def _disagreement(t: Any, counts: dict[str, int] | None) -> str | None:
    if not isinstance(t, dict):
        return "malformed tallies: not an object"
    if counts is None:
        return None
    try:
        for a in t["agents"]:
            i = a["id"]
            sent = counts.get(agent_topic(i, "message"), 0)
            if sent != a["messages"]["sent"]:
                return f"agent {i}: {sent} message records, tallies say {a['messages']['sent']} sent"
            events = counts.get(agent_topic(i, "event"), 0)
            if events and events != a["triggers"]["total"] + 1:
                return (f"agent {i}: {events} event records, tallies say {a['triggers']['total']} "
                        "triggers plus the initial sample")
    except (KeyError, TypeError) as exc:
        return f"malformed tallies: {exc!r}"
    return None


def _count(v: Any) -> bool:
    return type(v) is int and v >= 0


def _tallies_problem(t: dict, log: Log) -> str | None:
    """What in a tallies object cannot be of this run (agents, conditions, counts), or None."""
    n = n_agents(log)
    conds = _declared_conditions(log.metadata().get("run"))
    try:
        agents = t["agents"]
        if not isinstance(agents, list):
            return "agents is not a list"
        ids = []
        for a in agents:
            i = a["id"]
            if type(i) is not int or not 1 <= i <= n:
                return f"agent id {i!r}; the run has agents 1..{n}"
            ids.append(i)
            trig = a["triggers"]
            if not _count(trig["total"]):
                return f"agent {i}: {trig['total']!r} triggers"
            by = trig.get("by_condition", {})
            if not isinstance(by, dict) or not all(_count(v) for v in by.values()):
                return f"agent {i}: triggers by condition {by!r}"
            if conds is not None and not set(by) <= set(conds):
                return f"agent {i}: condition(s) {sorted(set(by) - set(conds))} the rule does not declare"
            msgs = a["messages"]
            for k in ("sent", "received", "bytes_sent"):  # what the tables and compare read
                if k not in msgs:
                    return f"agent {i}: no messages.{k}"
            ie = a["inter_event"]
            if not all(v is None or _finite(v) for v in (ie["mean_s"], ie["min_s"])):
                return f"agent {i}: inter_event {ie!r}"
            for k, v in msgs.items():
                if isinstance(v, dict):
                    if not set(v) <= set(MESSAGE_KINDS) or not all(_count(x) for x in v.values()):
                        return f"agent {i}: messages {k} {v!r}"
                elif not _count(v):
                    return f"agent {i}: messages {k} = {v!r}"
        if len(set(ids)) != len(ids):
            return "an agent appears twice"
        tot = t["totals"]
        counts = [tot["triggers"], tot["messages"]] + [tot[k] for k in ("bytes", "delivered", "lost",
                                                                        "resent") if k in tot]
        if not all(map(_count, counts)):
            return f"totals {_one_line(repr(tot), 120)}"
    except (KeyError, TypeError, AttributeError) as exc:
        return f"malformed tallies: {exc!r}"
    return None


def scan_tallies(path: str | Path | Log) -> dict[str, Any]:
    """Counts by reading every record (the fallback of `tallies`): the same `Tally` a run feeds.

    Settling times come from the ``/formation`` records, as the run computes them.
    """
    log = open_log(path)
    meta = log.metadata()
    run = meta.get("run") or {}
    conds = _declared_conditions(run) or []
    tally = Tally(n_agents(log), conds)
    for rec in log.typed_records():
        tally.add(rec)
    done = completion(log, tally.last_ns)
    reached = done.virtual_time_reached_s
    return {**tally.result(run_rule(run), horizon_s(log)), "scanned": True, **done.to_json(),
            "virtual_time_reached_s": tally.last_ns / NS if reached is None else reached,
            "damage": None}


def run_rule(run: Any) -> str | None:
    """The rule a log's ``run`` metadata names (``strategy`` in logs of older versions)."""
    if not isinstance(run, dict):
        return None
    r = run.get("rule", run.get("strategy"))
    return str(r) if r is not None else None
