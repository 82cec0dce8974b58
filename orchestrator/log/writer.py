"""MCAP recording of a run: every agent-to-agent message, every event, and state telemetry.

``log_time`` and ``publish_time`` are virtual time in ns. Channels are JSON with JSON Schemas
(Foxglove cannot decode msgpack), those `schema` declares:

- ``/agent_<i>/message``: one record per message agent i sent (sender, receiver, kind, bytes);
- ``/agent_<i>/event``: one record per sample of p_i (condition, ||p||, ||e||, ||eps||, next);
- ``/agent_<i>/state``: telemetry on the recording grid (x, x_hat, z, ||e||, ||p||, ||eps||);
- ``/formation``: D(t) = max_ij ||z_i - z_j|| on the grid;
- ``/run/error``: why a run failed, if it did.

Metadata ``scenario``, ``design`` (JSON) are written first; ``tallies`` (the counts that
``count`` prints) and ``run_info`` (wall-clock figures, kept out of the messages) at the end.
No wall-clock time is in any message, so the same scenario and seed give the same messages.

What a reader can check, and what a hard kill loses:

- every chunk carries the CRC of its records, the data section its CRC (in the DataEnd record)
  and the summary its CRC (in the footer);
- every metadata record carries ``crc32``, the checksum of its name and JSON (`metadata_checksum`),
  so that it can be trusted on its own, in a file whose data section is damaged elsewhere or that
  was never finished;
- the opening metadata reach the file before the first record; after that a chunk is closed and
  the file flushed at least every `FLUSH_S` seconds of wall time (by the writer thread, also
  when no record comes) and whenever a chunk reaches `CHUNK_SIZE` bytes. A SIGKILL of the
  process loses at most the records of the last `FLUSH_S` seconds; what reached the file is a
  sequence of whole chunks that `orchestrator.log` reads as an unfinished log.
"""

from __future__ import annotations

import collections
import dataclasses
import heapq
import json
import threading
import time
from pathlib import Path
from typing import Any, Protocol

from mcap.writer import CompressionType, Writer

from agent.records import (AGENT_CHANNELS, TOPIC_ERROR, TOPIC_FORMATION, ErrorRecord, EventRecord,
                           FormationRecord, MessageRecord, StateRecord, dumps,
                           event_record_json, topic)

from .framing import CHECKSUM_KEY, LIBRARY, PROFILE, metadata_checksum
from .packing import PackingWriter
from .schema import KINDS, json_schemas

#: Schema name -> the JSON Schema written for its channels (from `schema`, the one declaration).
SCHEMAS: dict[str, dict] = json_schemas()

#: Wall-clock seconds after which the chunk in progress is closed and the file flushed.
FLUSH_S = 1.0
#: Uncompressed bytes at which a chunk is closed (the mcap writer's default).
CHUNK_SIZE = 1024 * 1024
#: Records waiting for the writer thread beyond which a producer waits (memory stays bounded).
QUEUE_MAX = 8192
#: How often the writer thread looks for records (s).
POLL_S = 0.02
#: The schema of each channel.
_CHANNEL_SCHEMA = {k.channel: k.name for k in KINDS}


class Tee(Protocol):
    """Something that sees every record as it is written (the live view): each channel once,
    then each message with its log time (virtual ns) and its JSON bytes."""

    def channel(self, topic: str, schema_name: str, schema: bytes) -> None: ...

    def message(self, topic: str, t_ns: int, data: bytes) -> None: ...


class Recorder:
    """Writes one run's MCAP file. Always call `finish` (it is safe after a failure).
    ``tee``, when given, sees every channel and record too (see `Tee`).

    The records are handed to a writer thread, the only one that touches the MCAP writer once
    the opening metadata are written: a KeyboardInterrupt (SIGINT) or the SIGTERM exception of
    the CLI, which Python raises in the main thread wherever it is, cannot stop the writer in the
    middle of a chunk. The writer thread closes a chunk and flushes the file every `FLUSH_S`
    seconds of wall time (and at `CHUNK_SIZE`); `finish` waits for it to write everything and
    the summary, even when an interrupt comes meanwhile (then raised once the log is finished).
    Records may come from several threads (each record goes in whole or not at all).

    ``ordered``: records are held until `release` says that none earlier can come, then written
    in log-time order, ties broken by channel, then by ``src`` (the agent whose report carried the
    record and its index there), so the file order is a function of the records alone, not of the
    order in which a run produced them (parallel grants produce the same file as sequential ones).
    Whatever is held is written by `error` and `finish`."""

    def __init__(self, path: str | Path, n_agents: int, metadata: dict[str, Any],
                 tee: Tee | None = None, ordered: bool = False) -> None:
        self.path = Path(path)
        self._ordered = ordered
        self._held: list[tuple[int, int, int, int, bytes]] = []   # (t_ns, cid, agent, index, data)
        self._last_t = 0                  # the latest log time written
        self._tee = tee
        self._topic_of: dict[int, str] = {}
        self._last_error: str | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._w = _writer(self._f)
        self._w.start(profile=PROFILE, library=LIBRARY)
        self._schema = {name: self._w.register_schema(name, "jsonschema", dumps(s))
                        for name, s in SCHEMAS.items()}
        self._chan: dict[str, int] = {}
        for i in range(1, n_agents + 1):
            for chan in AGENT_CHANNELS:
                self._channel(topic(i, chan), _CHANNEL_SCHEMA[chan])
        self._channel(TOPIC_FORMATION, _CHANNEL_SCHEMA["formation"])
        self._channel(TOPIC_ERROR, _CHANNEL_SCHEMA["error"])
        # per-agent channel ids, looked up once (the hot path writes every message of a run)
        self._msg = {i: self._chan[topic(i, "message")] for i in range(1, n_agents + 1)}
        self._evt = {i: self._chan[topic(i, "event")] for i in range(1, n_agents + 1)}
        self._st = {i: self._chan[topic(i, "state")] for i in range(1, n_agents + 1)}
        for name, value in metadata.items():
            text = _json(value)
            self._w.add_metadata(name, {"json": text, CHECKSUM_KEY: metadata_checksum(name, text)})
        _flush(self._w, self._f)  # the opening metadata are in the file before the first record
        self.finished = False
        # what the writer thread has to write: (channel id, t_ns, data), or (None, name, JSON)
        self._q: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self._stopping = False
        self._failed: BaseException | None = None
        self._thread = threading.Thread(target=self._write_loop, name="recorder", daemon=True)
        self._thread.start()

    def _channel(self, name: str, schema: str) -> int:
        cid = self._w.register_channel(name, "json", self._schema[schema])
        self._chan[name] = cid
        self._topic_of[cid] = name
        if self._tee is not None:
            self._tee.channel(name, schema, dumps(SCHEMAS[schema]))
        return cid

    def metadata(self, name: str, value: Any) -> None:
        """A metadata record ``name`` holding ``{"json": <value as JSON>, "crc32": <checksum>}``."""
        self._q.append((None, name, _json(value)))

    def _put(self, cid: int, t_ns: int, data: bytes, src: tuple[int, int] = (0, 0)) -> None:
        if self._ordered:
            heapq.heappush(self._held, (t_ns, cid, src[0], src[1], data))
        else:
            self._write(cid, t_ns, data)

    def release(self, upto_ns: int | None = None) -> None:
        """Write, in order, the held records with log time before ``upto_ns`` (None: all)."""
        held = self._held
        if not held or (upto_ns is not None and held[0][0] >= upto_ns):
            return
        if self._failed is not None:
            raise self._failed
        pop = heapq.heappop
        out = []
        while held and (upto_ns is None or held[0][0] < upto_ns):
            t, cid, _, _, data = pop(held)
            out.append((cid, t, data))
        self._write_all(out)

    def _write(self, cid: int, t_ns: int, data: bytes) -> None:
        if self._failed is not None:
            raise self._failed
        self._write_all([(cid, t_ns, data)])

    def _write_all(self, records: list[tuple[int, int, bytes]]) -> None:
        """Hand ``records`` (channel id, log time, data), in order, to the writer thread."""
        t_ns = records[-1][1]
        if t_ns > self._last_t:
            self._last_t = t_ns
        q = self._q
        q.extend(records)
        if len(q) > QUEUE_MAX:  # the writer is behind: wait for it (an interrupt may come here)
            with self._cv:
                self._cv.notify_all()
                while len(q) > QUEUE_MAX // 2 and self._thread.is_alive():
                    self._cv.wait(0.05)
        if self._tee is not None:
            for cid, t, data in records:
                self._tee.message(self._topic_of[cid], t, data)

    # ------------------------------------------------------------------ the writer thread
    def _write_loop(self) -> None:
        w, q = self._w, self._q
        flushed = time.monotonic()
        dirty = False
        try:
            while True:
                with self._cv:
                    if not q and not self._stopping:
                        self._cv.wait(POLL_S)
                    stopping = self._stopping
                while q:   # the messages up to the next metadata record, in one batch
                    batch = []
                    while q and q[0][0] is not None:
                        batch.append(q.popleft())
                    if batch:
                        w.add_messages(batch)
                    if q and q[0][0] is None:   # (more messages may have come meanwhile)
                        _, a, b = q.popleft()
                        w.add_metadata(a, {"json": b, CHECKSUM_KEY: metadata_checksum(a, b)})
                    dirty = True
                with self._cv:
                    self._cv.notify_all()  # a producer waiting for room
                if stopping and not q:
                    w.finish()
                    self._f.close()
                    return
                if dirty and time.monotonic() - flushed >= FLUSH_S:
                    _flush(w, self._f)  # close the chunk in progress; the file gets it now
                    flushed, dirty = time.monotonic(), False
        except BaseException as exc:  # a full disk, or the file closed under us
            self._failed = exc
            with self._cv:
                self._cv.notify_all()

    def message(self, m: MessageRecord, src: tuple[int, int] = (0, 0)) -> None:
        self._put(self._msg[m.sender], m.t_ns, m.json_bytes(), src)

    def event(self, ev: EventRecord, src: tuple[int, int] = (0, 0)) -> None:
        self._put(self._evt[ev.agent], ev.t_ns, event_record_json(ev), src)

    def message_data(self, sender: int, t_ns: int, data: bytes, agent: int = 0, index: int = 0) -> None:
        """`message` of a record already in its log bytes (`agent.records.message_json`);
        ``agent`` and ``index``: its ``src``."""
        if self._ordered:
            heapq.heappush(self._held, (t_ns, self._msg[sender], agent, index, data))
        else:
            self._write(self._msg[sender], t_ns, data)

    def event_data(self, agent: int, t_ns: int, data: bytes, index: int = 0) -> None:
        """`event` of a record already in its log bytes (`agent.records.event_json`); its
        ``src`` is (``agent``, ``index``)."""
        if self._ordered:
            heapq.heappush(self._held, (t_ns, self._evt[agent], agent, index, data))
        else:
            self._write(self._evt[agent], t_ns, data)

    def state_data(self, agent: int, t_ns: int, data: bytes) -> None:
        """`state` of a record already in its log bytes (`agent.records.state_json`)."""
        self._put(self._st[agent], t_ns, data)

    def state(self, st: StateRecord) -> None:
        self._put(self._st[st.agent], st.t_ns, dumps(st.to_json()))

    def formation(self, f: FormationRecord) -> None:
        self._put(self._chan[TOPIC_FORMATION], f.t_ns, dumps(f.to_json()))

    def error(self, e: ErrorRecord) -> None:
        """The error record, after everything held: a run's error comes last, also in log time
        (parallel grants may have run some agents past the instant the run failed at)."""
        self._last_error = e.message
        self.release()
        if e.t_ns < self._last_t:
            e = dataclasses.replace(e, t_ns=self._last_t)
        self._write(self._chan[TOPIC_ERROR], e.t_ns, dumps(e.to_json()))

    def finish(self, final_metadata: dict[str, Any] | None = None) -> None:
        """Write the closing metadata and the summary (channel statistics, indexes), close the file.

        A ``run_info`` of a run that recorded an error record gets that record's message as
        ``error`` (unless it has one), so that the summary alone says why the run stopped.
        An interrupt (KeyboardInterrupt, SIGTERM) while the writer finishes is raised after."""
        if self.finished:
            return
        if self._failed is None:
            self.release()
        final = dict(final_metadata or {})
        info = final.get("run_info")
        if isinstance(info, dict) and self._last_error is not None and "error" not in info:
            final["run_info"] = {**info, "error": self._last_error}
        for name, value in final.items():
            self.metadata(name, value)
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        interrupt: BaseException | None = None
        while self._thread.is_alive():
            try:
                self._thread.join()
            except BaseException as exc:  # KeyboardInterrupt, the CLI's Terminated
                interrupt = exc
        self.finished = True
        if self._failed is not None:
            if not self._f.closed:
                self._f.close()
            raise self._failed
        if interrupt is not None:
            raise interrupt


def _writer(f) -> PackingWriter:
    """The mcap writer of a log (its messages packed in batches, `packing`): chunk and summary
    CRCs, and the data section's CRC where the installed mcap can compute it
    (``enable_data_crcs``)."""
    try:
        return PackingWriter(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                             enable_crcs=True, enable_data_crcs=True)
    except TypeError:  # an mcap without the option: chunk and summary CRCs only
        return PackingWriter(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)


def _flush(w: Writer, f) -> None:
    """Close the writer's chunk in progress (if it has records) and flush the file."""
    if hasattr(w, "flush"):
        w.flush()
        return
    w._Writer__finalize_chunk()  # type: ignore[attr-defined]  (mcap without Writer.flush)
    w._Writer__flush()  # type: ignore[attr-defined]
    f.flush()


def _json(value: Any) -> str:
    return json.dumps(value, allow_nan=False, sort_keys=True)
