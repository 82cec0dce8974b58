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
import struct
import sys
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from .errors import LogError
from .recorder import PROFILE

MAGIC = b"\x89MCAP0\r\n"
NS = 1_000_000_000
#: What can go wrong while decoding a damaged file, besides our own LogError.
_READ_ERRORS = (McapError, EOFError, ValueError, KeyError, struct.error, OSError, RuntimeError)


def _warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr)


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
    ids = set()
    counts = log.channel_counts() or {}
    for topic in counts:
        if topic.startswith("/agent_"):
            ids.add(int(topic.split("/")[1][len("agent_"):]))
    return max(ids) if ids else 0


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
            sent = counts.get(f"/agent_{i}/message", 0)
            if sent != a["messages"]["sent"]:
                return f"agent {i}: {sent} message records, tallies say {a['messages']['sent']} sent"
            events = counts.get(f"/agent_{i}/event", 0)
            if events and events != a["triggers"]["total"] + 1:
                return (f"agent {i}: {events} event records, tallies say {a['triggers']['total']} "
                        "triggers plus the initial sample")
    except (KeyError, TypeError) as exc:
        return f"malformed tallies: {exc!r}"
    return None


def scan_tallies(path: str | Path | Log) -> dict[str, Any]:
    """Counts by reading every record (the fallback of `tallies`), in the same shape.

    Settling times come from the ``/formation`` records, as the run computes them.
    """
    from .metrics import settling_report

    log = open_log(path)
    meta = log.metadata()
    run = meta.get("run") or {}
    conditions = list(run.get("conditions") or [])
    triggers: dict[int, Counter] = defaultdict(Counter)
    sent: dict[int, Counter] = defaultdict(Counter)
    recv: dict[int, Counter] = defaultdict(Counter)
    bsent: Counter = Counter()
    brecv: Counter = Counter()
    agents: set[int] = set(range(1, n_agents(log) + 1))
    times: dict[int, list[int]] = defaultdict(list)
    tD: list[float] = []
    D: list[float] = []
    last = 0
    for topic, t_ns, rec in log.records():
        last = max(last, t_ns)
        if topic.endswith("/event"):
            a = rec["agent"]
            agents.add(a)
            times[a].append(rec["t_ns"])
            if rec["condition"] != "init":
                triggers[a][rec["condition"]] += 1
        elif topic.endswith("/message"):
            s, d = rec["sender"], rec["receiver"]
            agents.update((s, d))
            sent[s][rec["kind"]] += 1
            recv[d][rec["kind"]] += 1
            bsent[s] += rec["bytes"]
            brecv[d] += rec["bytes"]
        elif topic == "/formation":
            tD.append(rec["t"])
            D.append(rec["D"])
    rows = []
    for a in sorted(agents):
        by_cond = {c: int(triggers[a].get(c, 0)) for c in conditions}
        for c, k in sorted(triggers[a].items()):
            by_cond.setdefault(c, int(k))
        gaps = np.diff(np.array(times[a], dtype=np.int64)) if len(times[a]) > 1 else None
        rows.append({
            "id": a,
            "triggers": {"total": sum(by_cond.values()), "by_condition": by_cond},
            "messages": {"sent": sum(sent[a].values()), "received": sum(recv[a].values()),
                         "bytes_sent": bsent[a], "bytes_received": brecv[a],
                         "sent_by_kind": dict(sorted(sent[a].items())),
                         "received_by_kind": dict(sorted(recv[a].items()))},
            "inter_event": {"mean_s": float(gaps.mean() / NS) if gaps is not None else None,
                            "min_s": float(gaps.min() / NS) if gaps is not None else None},
        })
    mins = [r["inter_event"]["min_s"] for r in rows if r["inter_event"]["min_s"] is not None]
    horizon = None
    sc = meta.get("scenario")
    if isinstance(sc, dict):
        horizon = (sc.get("run") or {}).get("horizon")
    return {
        "strategy": run.get("strategy"),
        "conditions": conditions,
        "agents": rows,
        "totals": {"triggers": sum(r["triggers"]["total"] for r in rows),
                   "messages": sum(r["messages"]["sent"] for r in rows),
                   "bytes": sum(r["messages"]["bytes_sent"] for r in rows)},
        "settling": settling_report(np.array(tD), np.array(D)),
        "min_inter_event_s": min(mins) if mins else None,
        "horizon": horizon,
        "scanned": True,
        "virtual_time_reached_s": last / NS,
    }
