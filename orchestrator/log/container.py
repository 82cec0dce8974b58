"""The MCAP container of a log: opened, its summary and data section checked, walked record by
record, its messages read in log-time order with every chunk checked (the sections' bytes are
read and checked by `orchestrator.log.sections`).

- A *finished* log (the recorder called ``finish``) ends with a footer and the closing magic: its
  summary section is checked against the footer's CRC (its records parsed by the `mcap`
  library's stream reader), its data section against the DataEnd record's CRC (when the writer
  computed one) as soon as the file is opened; when that fails, the walk of `Container.locate`
  says where the damage is.
- Every chunk read is checked (`framing.decode_chunk`) and, in a finished log, against its
  chunk index; each message index against the chunk before it; each metadata record against
  its own checksum.
- A log without a summary (the run was killed before ``finish``) ends at a record boundary: it is
  read record by record up to its last chunk. A cut inside a record is a truncated file.

Damage is a `LogError` with one line naming the file and where the damage is; a salvaging
`Container` (``salvage=True``) reads the data section in file order up to the first damage
instead, and says where it stopped (`Container.salvage_report`).
"""

from __future__ import annotations

import heapq
import zlib
from pathlib import Path
from typing import Any, BinaryIO, Iterator

from mcap.opcode import Opcode
from mcap.records import ChunkIndex, Header
from mcap.summary import Summary

from ..errors import LogError
from .checks import one_line
from .framing import (DECODE_ERRORS, HEAD, LIBRARY, MAGIC, PROFILE, Damaged,
                      decode_chunk, metadata_record, stream, why)
from .sections import read_summary, walk_records, walk_unfinished


class Container:
    """One MCAP file of this tool, opened and checked: magic, header profile, summary and data
    section CRCs. Attributes: ``path``, ``size`` (bytes), ``finished`` (True when the file has an
    intact summary section), ``summary`` (the `mcap` Summary or None), ``damage`` (where the data
    section of a finished log is damaged, or None; every read of records then raises), and
    ``salvage``: when True, a read of the records stops at the first damage instead of raising
    (a cut or damaged file is read up to there; `salvage_report` says how far)."""

    def __init__(self, path: str | Path, *, salvage: bool = False) -> None:
        p = Path(path)
        self.path = p
        #: read a cut or damaged data section up to the damage instead of raising (see
        #: `salvage_report`)
        self.salvage = salvage
        self._cut: Damaged | None = None       # where a salvaging read stopped
        self._salvaged: tuple[int, int | None] | None = None   # (records, last log time) read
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
        self._channels: dict[int, str] | None = None
        self._last_ns: int | None = None
        self._verified = False
        try:
            with open(p, "rb") as f:
                if f.read(8) != MAGIC:
                    raise LogError(f"{p}: not an MCAP file (it does not start with the MCAP magic bytes)")
                head = f.read(9)
                if len(head) < 9:
                    raise LogError(f"{p}: truncated MCAP file ({self.size} bytes, no header record)")
                op, length = HEAD.unpack(head)
                if op != Opcode.HEADER or length > self.size - 17:
                    raise LogError(f"{p}: damaged MCAP file (no header record after the magic bytes)")
                try:
                    header = Header.read(stream(f.read(length)))
                except DECODE_ERRORS as exc:
                    raise LogError(f"{p}: damaged MCAP file: the header record at byte 8 is damaged "
                                   f"({why(exc)})") from None
                self.profile, self.library = header.profile, header.library
                self._read_summary(f)
                if self.summary is not None and self._data_crc and not self._data_section_intact(f):
                    self.damage = self.locate(f)
        except OSError as exc:
            raise LogError(f"{p}: cannot read: {one_line(exc)}") from None
        if self.damage is None and self.profile != PROFILE:
            raise LogError(f"{p}: an MCAP log of another tool (profile {self.profile!r}, "
                           f"library {self.library!r}; expected profile {PROFILE!r})")
        self.finished = self.summary is not None

    # ------------------------------------------------------------------ errors
    def error(self, d: Damaged) -> LogError:
        """The one-line `LogError` of damage found while reading."""
        kind = "truncated" if d.truncated else "damaged"
        return LogError(f"{self.path}: {kind} MCAP file: {one_line(d.what)}")

    def require_intact(self) -> None:
        """A `LogError` when the data section of this finished log is damaged."""
        if self.damage is not None:
            raise LogError(f"{self.path}: damaged MCAP file: {self.damage}")

    # ------------------------------------------------------------------ salvage
    def _stop(self, d: Damaged) -> None:
        """A salvaging read met damage: remember the first place (the reads stop there)."""
        if self._cut is None or d.offset < self._cut.offset:
            self._cut = d

    def salvage_report(self) -> dict[str, Any] | None:
        """What a salvaging read (``salvage=True``) of the records got, after a pass over them:
        ``records`` (how many were read, every channel), ``last_log_time_ns`` (of the last intact
        record, None: none), ``stopped_at_byte`` and ``why`` (where the data became unreadable,
        None when the whole file was read). None before any such pass, or without ``salvage``."""
        if not self.salvage or self._salvaged is None:
            return None
        n, last = self._salvaged
        cut = self._cut
        if cut is None and self.damage is not None:   # (a finished log: its damage, as located)
            return {"records": n, "last_log_time_ns": last, "stopped_at_byte": None,
                    "why": self.damage}
        return {"records": n, "last_log_time_ns": last,
                "stopped_at_byte": None if cut is None else cut.offset,
                "why": None if cut is None else one_line(cut.what)}

    def _upto_damage(self, f: BinaryIO, *, decode: bool) -> Iterator[tuple[int, int, Any]]:
        """The records of the data section in file order, up to the first damaged one (where
        it stops is noted for `salvage_report`): a salvaging read of a finished log (up to its
        DataEnd record) or of one without a summary (`unfinished`)."""
        try:
            if self.summary is None:
                yield from self.unfinished(f, decode=decode)
                return
            for off, op, rec in self.walk(f, decode=decode, end=self._data_end):
                if op == Opcode.DATA_END:
                    return
                yield off, op, rec
        except Damaged as d:
            self._stop(d)

    # ------------------------------------------------------------------ summary
    def _read_summary(self, f: BinaryIO) -> None:
        """The summary section, checked against the footer's CRC (`sections.read_summary`);
        none when the file has none (the writer never finished)."""
        found = read_summary(f, self.path, self.size)
        if found is not None:
            self.summary, self._data_end, self._data_crc = found

    def _data_section_intact(self, f: BinaryIO) -> bool:
        """Whether the data section (from the magic to the DataEnd record) passes the CRC of its
        DataEnd record. (The `mcap` stream reader checks it too, but parses every record on the
        way: ten times slower than a CRC of the bytes, and ``count`` answers in well under a
        second from a summary.)"""
        f.seek(0)
        crc, left = 0, self._data_end or 0
        while left > 0:
            block = f.read(min(left, 1 << 20))
            if not block:
                break
            crc = zlib.crc32(block, crc)
            left -= len(block)
        return crc == self._data_crc

    def locate(self, f: BinaryIO, crc_failed: bool = True) -> str | None:
        """Where the data section of a finished log that fails its CRC is damaged (with
        ``crc_failed=False``: None when no record is found damaged)."""
        assert self.summary is not None and self._data_end is not None
        chunks = {ci.chunk_start_offset: ci for ci in self.summary.chunk_indexes}
        metas = {mi.offset: mi for mi in self.summary.metadata_indexes}
        seen_chunks: set[int] = set()
        seen_metas: set[int] = set()
        try:
            for off, op, rec in self.walk(f, decode=True, end=self._data_end, chunk_indexes=chunks):
                if op == Opcode.HEADER and rec != (PROFILE, LIBRARY):
                    raise Damaged(off, f"the header record at byte {off} is damaged (profile "
                                       f"{one_line(repr(rec[0]), 40)}, library "
                                       f"{one_line(repr(rec[1]), 40)})")
                if op == Opcode.CHUNK:
                    seen_chunks.add(off)
                elif op == Opcode.METADATA:
                    mi = metas.get(off)
                    if mi is None or mi.name != rec[0]:
                        raise Damaged(off, f"the metadata record at byte {off} is not the one "
                                           "the summary's metadata index names")
                    seen_metas.add(off)
        except Damaged as d:
            return one_line(d.what)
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
        versions of this tool) record by record, as `locate` does; sets ``damage``. (A log with a
        data section CRC was checked when opened; one without a summary is checked as read.)"""
        if self.summary is None or self._data_crc or self._verified:
            return
        self._verified = True
        with open(self.path, "rb") as f:
            where = self.locate(f, crc_failed=False)
        if where is not None:
            self.damage = where

    def channel_counts(self) -> dict[str, int] | None:
        """Messages per topic from the summary's statistics (None without a summary)."""
        if self.summary is None or self.summary.statistics is None:
            return None
        by_id = self.summary.statistics.channel_message_counts
        return {ch.topic: int(by_id.get(cid, 0)) for cid, ch in self.summary.channels.items()}

    # ------------------------------------------------------------------ the data section
    def walk(self, f: BinaryIO, *, decode: bool, end: int | None = None,
             chunk_indexes: dict[int, ChunkIndex] | None = None) -> Iterator[tuple[int, int, Any]]:
        """The records of the data section read one by one from the start: (offset, opcode,
        what) (`sections.walk_records`). Raises `Damaged` where the bytes stop making sense, or
        where a record runs past ``end`` (default: the end of the file)."""
        return walk_records(f, self.size, decode=decode, end=end, chunk_indexes=chunk_indexes)

    def unfinished(self, f: BinaryIO, *, decode: bool) -> Iterator[tuple[int, int, Any]]:
        """`walk` of a log without a summary; a DataEnd record there means its end is damaged."""
        return walk_unfinished(f, self.size, decode=decode)

    # ------------------------------------------------------------------ metadata, channels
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
                        if len(raw) < 9 or HEAD.unpack_from(raw)[0] != Opcode.METADATA:
                            raise Damaged(mi.offset, f"no metadata record at byte {mi.offset}, "
                                                     "where the summary's metadata index points")
                        name, value, checked = metadata_record(mi.offset, raw[9:])
                        if name != mi.name:
                            raise Damaged(mi.offset, f"the metadata record at byte {mi.offset} is "
                                                     f"named {name!r}; its index says {mi.name!r}")
                        if self.damage is not None and not checked:
                            self.require_intact()
                        out[name] = value
                else:
                    walk = self._upto_damage if self.salvage else self.unfinished
                    for _off, op, rec in walk(f, decode=False):
                        if op == Opcode.METADATA:
                            out[rec[0]] = rec[1]
        except Damaged as d:
            if self.damage is not None:
                self.require_intact()
            raise self.error(d) from None
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read: {one_line(exc)}") from None
        self._metadata = out
        return out

    def channels(self) -> dict[int, str]:
        """Channel id -> topic (from the summary; from the chunks of a log without one)."""
        if self._channels is None:
            if self.summary is not None:
                self._channels = {cid: c.topic for cid, c in self.summary.channels.items()}
            else:
                self.require_intact()
                chans: dict[int, str] = {}
                try:
                    with open(self.path, "rb") as f:
                        walk = self._upto_damage if self.salvage else self.unfinished
                        for _off, op, rec in walk(f, decode=True):
                            if op == Opcode.CHUNK:
                                chans.update((c.id, c.topic) for c in rec.channels)
                            elif op == Opcode.CHANNEL:
                                chans[rec.id] = rec.topic
                except Damaged as d:
                    raise self.error(d) from None
                self._channels = chans
        return self._channels

    def last_time_ns(self) -> int:
        """The largest log time recorded (0 for a log without records): from the summary's
        statistics, else (or salvaging) by a pass over the messages."""
        if self.summary is not None and self.summary.statistics is not None and not self.salvage:
            return int(self.summary.statistics.message_end_time)
        if self._last_ns is None:  # (a pass over the messages of an unfinished log sets it)
            try:
                for _ in self.messages(set(), None, None):
                    pass
            except Damaged as d:
                raise self.error(d) from None
            except OSError as exc:
                raise LogError(f"{self.path}: cannot read: {one_line(exc)}") from None
        return self._last_ns or 0

    # ------------------------------------------------------------------ messages
    def messages(self, want: set[str] | None, start_ns: int | None,
                 end_ns: int | None) -> Iterator[tuple[str, int, bytes, int]]:
        """(topic, log_time, JSON bytes, offset of its chunk) of the topics ``want`` (None: all)
        in log-time order (ties in the order written), every chunk checked; ``start_ns``,
        ``end_ns``: inclusive bounds. Raises `Damaged` and `OSError`: the caller words them."""
        lo = -1 if start_ns is None else start_ns
        hi = (1 << 64) if end_ns is None else end_ns
        with open(self.path, "rb") as f:
            if self.summary is None or self.salvage:
                yield from self._stream_messages(f, want, lo, hi)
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
                    if len(raw) != ci.chunk_length or HEAD.unpack_from(raw) != (Opcode.CHUNK,
                                                                                ci.chunk_length - 9):
                        raise Damaged(off, f"no chunk at byte {off}, where the summary's chunk "
                                           "index points")
                    chunk = decode_chunk(off, raw[9:], ci)
                    for j, (t, cid, data) in enumerate(chunk.messages):
                        if cid not in channels:
                            raise Damaged(off, f"the chunk at byte {off} holds a message on "
                                               f"channel {cid}, which the summary does not declare")
                        if lo <= t <= hi and (wanted_ids is None or cid in wanted_ids):
                            heapq.heappush(heap, (t, off, j, cid, data))
                if heap:
                    t, off, _j, cid, data = heapq.heappop(heap)
                    yield channels[cid], t, data, off

    def _stream_messages(self, f: BinaryIO, want: set[str] | None, lo: int,
                         hi: int) -> Iterator[tuple[str, int, bytes, int]]:
        """`messages` of a log without a summary (or of a salvaging read): every chunk read in
        the order written (a salvaging read: up to the first damaged one), then sorted by log
        time (sets ``_last_ns`` and the channels)."""
        messages: list[tuple[int, int, int, int, bytes]] = []
        channels: dict[int, str] = {}
        if self.salvage and self.summary is not None:
            channels.update(self.channels())
        walk = self._upto_damage if self.salvage else self.unfinished
        for off, op, rec in walk(f, decode=True):
            if op == Opcode.CHUNK:
                for c in rec.channels:
                    channels[c.id] = c.topic
                for k, (t, cid, data) in enumerate(rec.messages):
                    if cid not in channels:
                        raise Damaged(off, f"the chunk at byte {off} holds a message on channel "
                                           f"{cid}, which no channel record declares")
                    messages.append((t, off, k, cid, data))
            elif op == Opcode.CHANNEL:
                channels[rec.id] = rec.topic
        self._channels = channels
        messages.sort(key=lambda m: (m[0], m[1], m[2]))
        self._last_ns = messages[-1][0] if messages else 0
        if self.salvage:
            self._salvaged = (len(messages), messages[-1][0] if messages else None)
        for t, off, _k, cid, data in messages:
            topic = channels[cid]
            if lo <= t <= hi and (want is None or topic in want):
                yield topic, t, data, off
