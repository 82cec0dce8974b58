"""The MCAP writer of a log, with its message records packed by hand in batches.

The `mcap` library's `Writer.add_message` makes a `Message` object and writes it field by field
(a struct call and a buffer write each, then a seek back for the record length), and its
message index two struct calls an entry: about 20 us a message, several per event of a run, on
the recorder's thread but under the same interpreter lock as the run.
`PackingWriter.add_messages` writes the same records, one struct call each, straight into the
writer's chunk in progress, with the same message index entries and statistics
(`Writer.add_message` byte for byte: opcode, length, channel id, sequence 0, log and publish
time, data), and closes the chunk as `Writer.add_message` would (past ``chunk_size``); the
message indexes are written as the library writes them, in one struct call each. Everything
else (schemas, channels, metadata, chunks, indexes, summary, CRCs) is the library's own code:
the file is the one the library writes (tests/test_log_bytes.py).

It reaches into the writer's private state (``_Writer__chunk_builder``, ``_Writer__statistics``
of the pinned mcap); with an mcap where that is not there it falls back to ``add_message``.
"""

from __future__ import annotations

import struct
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

#: opcode, record length, channel id, sequence, log time, publish time (the Message record head).
_HEAD = struct.Struct("<BQHIQQ")
_OP_MESSAGE = int(Opcode.MESSAGE)
#: channel id, byte length of the entries (the MessageIndex record's head after its opcode).
_INDEX_HEAD = struct.Struct("<HI")


class _PackedIndex(MessageIndex):
    """A chunk's message index of one channel, written as `MessageIndex.write` writes it, its
    entries in one struct call (the library writes two per entry)."""

    def write(self, stream) -> None:   # a RecordBuilder
        records = self.records
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write(_INDEX_HEAD.pack(self.channel_id, len(records) * 16))
        flat = [v for entry in records for v in entry]
        stream.write(struct.pack(f"<{len(flat)}Q", *flat))
        stream.finish_record()


class PackingWriter(Writer):
    """`mcap.writer.Writer` with `add_messages`, the batched hot path of a log."""

    def __init__(self, *args, **kwargs) -> None:
        self._chunk_limit = kwargs.get("chunk_size", 1024 * 1024)
        super().__init__(*args, **kwargs)
        cb = getattr(self, "_Writer__chunk_builder", None)
        self._packing = (cb is not None and hasattr(self, "_Writer__statistics")
                         and hasattr(self, "_Writer__maybe_finalize_chunk")
                         and hasattr(getattr(cb, "record_writer", None), "_buffer"))

    def add_messages(self, batch: list[tuple[int, int, bytes]]) -> None:
        """``add_message(cid, log_time=t, data=data, publish_time=t)`` for each (cid, t, data)."""
        if not self._packing:
            for cid, t, data in batch:
                self.add_message(cid, log_time=t, data=data, publish_time=t)
            return
        stats = self._Writer__statistics            # type: ignore[attr-defined]
        cb = self._Writer__chunk_builder            # type: ignore[attr-defined]
        counts = stats.channel_message_counts
        pack, op, limit = _HEAD.pack, _OP_MESSAGE, self._chunk_limit
        k, n = 0, len(batch)
        while k < n:   # one chunk's share of the batch at a time
            indices = cb.message_indices
            buf = cb.record_writer._buffer
            write = buf.write
            pos = buf.tell()
            lo = hi = batch[k][1]
            first = k
            while k < n:
                cid, t, data = batch[k]
                k += 1
                if t < lo:
                    lo = t
                elif t > hi:
                    hi = t
                idx = indices.get(cid)
                if idx is None:
                    idx = indices[cid] = _PackedIndex(channel_id=cid, records=[])
                idx.records.append((t, pos))
                counts[cid] += 1
                write(pack(op, 22 + len(data), cid, 0, t, t))
                write(data)
                pos += 31 + len(data)
                if pos > limit:
                    break
            m = k - first   # the statistics and the chunk's time range, as add_message keeps them
            if stats.message_count == 0 or lo < stats.message_start_time:
                stats.message_start_time = lo
            if hi > stats.message_end_time:
                stats.message_end_time = hi
            stats.message_count += m
            if cb.num_messages == 0 or lo < cb.message_start_time:
                cb.message_start_time = lo
            if hi > cb.message_end_time:
                cb.message_end_time = hi
            cb.num_messages += m
            if pos > limit:
                self._Writer__maybe_finalize_chunk()  # type: ignore[attr-defined]
