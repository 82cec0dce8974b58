"""Reading this tool's MCAP logs: metadata, records in virtual-time order, and tallies.

A *finished* log (the recorder called ``finish``) has a summary section: its metadata index and
channel statistics answer `metadata` and `tallies` without reading a single message, whatever the
size of the file. A log without a summary (the run was interrupted before ``finish``) is read as a
stream, record by record; `tallies` then counts by a scan and says so on stderr. A file cut in
the middle of a record is damaged: every reader raises `LogError` naming the byte where it ends.

Every problem with the file itself (missing, not MCAP, truncated, of another tool) is a
`LogError` with a one-line message; the CLI turns it into ``error: ...`` and exit code 2.
"""

from __future__ import annotations

import io
import json
import logging
import struct
from pathlib import Path
from typing import Any, Iterator

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from agent.records import NS, Record, from_log, parse_topic
from agent.records import topic as agent_topic

from .errors import LogError
from .recorder import PROFILE
from .tallies import Tally

MAGIC = b"\x89MCAP0\r\n"
#: What can go wrong while decoding a damaged file, besides our own LogError.
_READ_ERRORS = (McapError, EOFError, ValueError, KeyError, struct.error, OSError, RuntimeError)


log = logging.getLogger(__name__)


def _warn(msg: str) -> None:
    log.warning(msg)


class Log:
    """One MCAP log of this tool, opened and checked: magic, header profile, summary if any.

    Use `open_log`. Attributes: ``path``, ``size`` (bytes), ``finished`` (True when the file has
    a summary section), ``summary`` (the `mcap` Summary or None).
    """

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        self.path = p
        if not p.exists():
            raise LogError(f"{p}: no such file")
        if p.is_dir():
            raise LogError(f"{p}: is a directory; expected an MCAP file")
        self.size = p.stat().st_size
        with open(p, "rb") as f:
            magic = f.read(8)
            if magic != MAGIC:
                raise LogError(f"{p}: not an MCAP file (it does not start with the MCAP magic bytes)")
            head = f.read(9)
            if len(head) < 9:
                raise LogError(f"{p}: truncated MCAP file ({self.size} bytes, no header record)")
            op, length = struct.unpack("<BQ", head)
            if op != Opcode.HEADER or length > self.size - 17:
                raise LogError(f"{p}: damaged MCAP file (no header record after the magic bytes)")
            body = ReadDataStream(io.BytesIO(f.read(length)))
            try:
                self.profile = body.read_prefixed_string()
                self.library = body.read_prefixed_string()
            except _READ_ERRORS as exc:
                raise LogError(f"{p}: damaged MCAP header record: {exc}") from None
            if self.profile != PROFILE:
                raise LogError(f"{p}: an MCAP log of another tool (profile {self.profile!r}, "
                               f"library {self.library!r}; expected profile {PROFILE!r})")
            self.summary = self._read_summary(f)
        self.finished = self.summary is not None
        self._metadata: dict[str, Any] | None = None

    # ------------------------------------------------------------------ summary
    def _read_summary(self, f) -> Any:
        """The summary section, or None when the file has none (never finished)."""
        if self.size < 8 + 9 + 8 + 9 + 20:
            return None
        f.seek(-8, io.SEEK_END)
        if f.read(8) != MAGIC:  # no closing magic: the writer never finished
            return None
        try:
            f.seek(0)
            return SeekingReader(f).get_summary()
        except _READ_ERRORS as exc:
            raise LogError(f"{self.path}: damaged MCAP summary section: {exc}") from None

    def channel_counts(self) -> dict[str, int] | None:
        """Messages per topic from the summary's statistics (None without a summary)."""
        if self.summary is None or self.summary.statistics is None:
            return None
        by_id = self.summary.statistics.channel_message_counts
        return {ch.topic: int(by_id.get(cid, 0)) for cid, ch in self.summary.channels.items()}

    # ------------------------------------------------------------------ metadata
    def metadata(self) -> dict[str, Any]:
        """Every metadata record, ``{"json": ...}`` decoded (from the summary's index if any)."""
        if self._metadata is not None:
            return self._metadata
        out: dict[str, Any] = {}
        try:
            with open(self.path, "rb") as f:
                if self.finished:
                    records = SeekingReader(f).iter_metadata()
                else:
                    records = (r for r in self._stream(f, chunks=False) if isinstance(r, Metadata))
                for m in records:
                    out[m.name] = json.loads(m.metadata["json"]) if "json" in m.metadata else dict(m.metadata)
        except LogError:
            raise
        except _READ_ERRORS as exc:
            raise LogError(f"{self.path}: cannot read the MCAP metadata: {exc}") from None
        self._metadata = out
        return out

    def require(self, name: str) -> Any:
        """Metadata record ``name``; a `LogError` naming it when the log lacks it."""
        meta = self.metadata()
        if name not in meta:
            raise LogError(f"{self.path}: no {name!r} metadata in the log (has {sorted(meta)}); "
                           "was it written by `python -m orchestrator run`?")
        return meta[name]

    # ------------------------------------------------------------------ records
    def raw_records(self, topics: list[str] | None = None, start_ns: int | None = None,
                    end_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log_time, JSON bytes) in log-time order (ties in the order written).

        ``start_ns`` and ``end_ns`` are inclusive bounds on log_time.
        """
        want = set(topics) if topics is not None else None
        try:
            with open(self.path, "rb") as f:
                if self.finished:
                    reader = SeekingReader(f)
                    for _s, ch, msg in reader.iter_messages(
                            topics=topics, starting_at=start_ns, ending_at=end_ns, log_time_order=True):
                        yield ch.topic, msg.log_time, msg.data
                    return
                channels: dict[int, str] = {}
                found: list[tuple[int, int, str, bytes]] = []
                for r in self._stream(f, chunks=True):
                    if isinstance(r, Channel):
                        channels[r.id] = r.topic
                    elif isinstance(r, Message):
                        topic = channels.get(r.channel_id)
                        if topic is None:
                            raise LogError(f"{self.path}: a message on unknown channel {r.channel_id}")
                        if want is not None and topic not in want:
                            continue
                        if start_ns is not None and r.log_time < start_ns:
                            continue
                        if end_ns is not None and r.log_time > end_ns:
                            continue
                        found.append((r.log_time, len(found), topic, r.data))
        except LogError:
            raise
        except _READ_ERRORS as exc:
            raise LogError(f"{self.path}: cannot read the MCAP messages: {exc}") from None
        found.sort(key=lambda x: (x[0], x[1]))
        for t, _k, topic, data in found:
            yield topic, t, data

    def records(self, topics: list[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[tuple[str, int, dict]]:
        """(topic, log_time, decoded JSON) in log-time order."""
        for topic, t, data in self.raw_records(topics, start_ns, end_ns):
            try:
                yield topic, t, json.loads(data)
            except ValueError as exc:
                raise LogError(f"{self.path}: a record on {topic} at {t} ns is not JSON: {exc}") from None

    def typed_records(self, topics: list[str] | None = None, start_ns: int | None = None,
                      end_ns: int | None = None) -> Iterator[Record]:
        """The records as `agent.records` objects, in log-time order."""
        for name, t, obj in self.records(topics, start_ns, end_ns):
            try:
                yield from_log(name, obj)
            except (KeyError, TypeError, ValueError) as exc:
                raise LogError(f"{self.path}: the record on {name} at {t} ns is not a record of "
                               f"this tool: {type(exc).__name__}: {exc}") from None

    def _stream(self, f, *, chunks: bool) -> Iterator[Any]:
        """The records of the data section, read one by one from the start (no summary needed).

        ``chunks=False`` skips chunks without decompressing them (metadata lives outside chunks).
        A record cut off by the end of the file raises `LogError`.
        """
        f.seek(8)
        while True:
            off = f.tell()
            head = f.read(9)
            if not head:
                return
            if len(head) < 9 or struct.unpack("<BQ", head)[1] > self.size - off - 9:
                raise LogError(f"{self.path}: truncated MCAP file: the record at byte {off} runs past "
                               f"the end of the file ({self.size} bytes)")
            op, length = struct.unpack("<BQ", head)
            if op == Opcode.CHUNK and not chunks:
                f.seek(length, io.SEEK_CUR)
                continue
            body = f.read(length)
            stream = ReadDataStream(io.BytesIO(body))
            if op == Opcode.CHUNK:
                yield from breakup_chunk(Chunk.read(stream))
            elif op == Opcode.MESSAGE:
                yield Message.read(stream, length)
            elif op == Opcode.CHANNEL:
                yield Channel.read(stream)
            elif op == Opcode.SCHEMA:
                yield Schema.read(stream)
            elif op == Opcode.METADATA:
                yield Metadata.read(stream)
            elif op == Opcode.FOOTER:
                yield Footer.read(stream)
                return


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
    sc = log.metadata().get("scenario")
    if isinstance(sc, dict):
        try:
            return int(sc["graph"]["n"])
        except (KeyError, TypeError, ValueError):
            pass
    ids = {parse_topic(name)[0] for name in (log.channel_counts() or {})} - {None}
    return max(ids) if ids else 0  # type: ignore[type-var]


# ---------------------------------------------------------------------- tallies
def tallies(path: str | Path | Log) -> dict[str, Any]:
    """The counts of a run (the object `count --json` prints).

    From the ``tallies`` metadata the recorder writes when it finishes, checked against the
    summary's channel statistics (messages and events per agent); by a scan of every record,
    with a warning on stderr, for a file without a summary or whose tallies do not agree.
    """
    log = open_log(path)
    meta = log.metadata()
    t = meta.get("tallies")
    if not log.finished:
        _warn(f"{log.path} has no summary (an interrupted run?); counting by a full scan")
    elif t is None:
        _warn(f"{log.path} has no 'tallies' metadata; counting by a full scan")
    else:
        problem = _disagreement(t, log.channel_counts())
        if problem is None:
            return t
        _warn(f"{log.path}: the 'tallies' metadata disagree with the channel statistics "
              f"({problem}); counting by a full scan")
    return scan_tallies(log)


def _disagreement(t: dict, counts: dict[str, int] | None) -> str | None:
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


def scan_tallies(path: str | Path | Log) -> dict[str, Any]:
    """Counts by reading every record (the fallback of `tallies`): the same `Tally` a run feeds.

    Settling times come from the ``/formation`` records, as the run computes them.
    """
    log = open_log(path)
    meta = log.metadata()
    run = meta.get("run") or {}
    tally = Tally(n_agents(log), run.get("conditions") or [])
    for rec in log.typed_records():
        tally.add(rec)
    horizon = None
    sc = meta.get("scenario")
    if isinstance(sc, dict):
        horizon = (sc.get("run") or {}).get("horizon")
    return {**tally.result(run_rule(run), horizon), "scanned": True,
            "virtual_time_reached_s": tally.last_ns / NS}


def run_rule(run: Any) -> str | None:
    """The rule a log's ``run`` metadata names (``strategy`` in logs of older versions)."""
    if not isinstance(run, dict):
        return None
    r = run.get("rule", run.get("strategy"))
    return str(r) if r is not None else None
