"""The two sections of an MCAP log of this tool, read from its bytes: the summary section,
checked against the footer's CRC (`read_summary`), and the data section, walked record by record
from the start (`walk_records`; `walk_unfinished` for a log without a summary). What reads a log
is `orchestrator.log.container.Container`."""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path
from typing import Any, BinaryIO, Iterator

from mcap.opcode import Opcode
from mcap.records import (AttachmentIndex, Channel, ChunkIndex, DataEnd, Footer, Header,
                          MetadataIndex, Schema, Statistics)
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from ..errors import LogError
from .framing import (DATA_END_BYTES, DECODE_ERRORS, FOOTER_BYTES, HEAD, MAGIC, OP_NAMES, Damaged,
                      check_message_index, decode_chunk, metadata_record, stream, why)

__all__ = ["DATA_OPS", "read_summary", "walk_records", "walk_unfinished"]

#: Records of the data section (outside chunks) a log may hold.
DATA_OPS = {Opcode.HEADER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK,
            Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT, Opcode.METADATA, Opcode.DATA_END}


def read_summary(f: BinaryIO, p: Path, size: int) -> tuple[Summary, int, int] | None:
    """The summary section of file ``p`` (``size`` bytes, open as ``f``), checked against the
    footer's CRC, with the offset of the DataEnd record and its data section CRC; None when the
    file has none (it does not end with the closing magic: the writer never finished, or it
    finished without a summary section). Raises `LogError` naming the damage."""
    if size < 8 + 9 + DATA_END_BYTES + FOOTER_BYTES + 8:
        return None
    f.seek(size - 8)
    if f.read(8) != MAGIC:  # no closing magic: the writer never finished
        return None
    foot = size - 8 - FOOTER_BYTES
    f.seek(foot)
    raw = f.read(FOOTER_BYTES)
    op, length = HEAD.unpack_from(raw)
    if op != Opcode.FOOTER or length != FOOTER_BYTES - 9:
        raise LogError(f"{p}: damaged MCAP file: no footer record at byte {foot}, before the "
                       "closing magic bytes")
    footer = Footer.read(stream(raw[9:]))
    start, offsets = footer.summary_start, footer.summary_offset_start
    if start == 0:
        return None  # finished without a summary section: read as a stream
    if not 8 + 9 + DATA_END_BYTES <= start <= foot or (offsets and not start <= offsets <= foot):
        raise LogError(f"{p}: damaged MCAP file: the footer at byte {foot} points outside the "
                       f"file (summary at byte {start}, summary offsets at byte {offsets})")
    f.seek(start)
    data = f.read(foot - start)
    if footer.summary_crc and zlib.crc32(raw[:FOOTER_BYTES - 4], zlib.crc32(data)) != footer.summary_crc:
        raise LogError(f"{p}: damaged MCAP file: the summary section (bytes {start}-{foot + 25}) "
                       "fails its CRC")
    summary = Summary()
    try:
        reader = StreamReader(io.BytesIO(data + raw + MAGIC), skip_magic=True,
                              record_size_limit=len(data) + FOOTER_BYTES)
        for r in reader.records:
            if isinstance(r, Schema):
                summary.schemas[r.id] = r
            elif isinstance(r, Channel):
                summary.channels[r.id] = r
            elif isinstance(r, Statistics):
                summary.statistics = r
            elif isinstance(r, ChunkIndex):
                summary.chunk_indexes.append(r)
            elif isinstance(r, MetadataIndex):
                summary.metadata_indexes.append(r)
            elif isinstance(r, AttachmentIndex):
                summary.attachment_indexes.append(r)
    except DECODE_ERRORS as exc:
        raise LogError(f"{p}: damaged MCAP summary section: {why(exc)}") from None
    de = start - DATA_END_BYTES
    f.seek(de)
    dop, dlen = HEAD.unpack(f.read(9))
    if dop != Opcode.DATA_END or dlen != 4:
        raise LogError(f"{p}: damaged MCAP file: no DataEnd record at byte {de}, before the "
                       f"summary section at byte {start}")
    dcrc = DataEnd.read(stream(f.read(4))).data_section_crc
    for ci in summary.chunk_indexes:
        if not 17 <= ci.chunk_start_offset < ci.chunk_start_offset + ci.chunk_length <= de:
            raise LogError(f"{p}: damaged MCAP summary section: a chunk index points outside "
                           f"the data section (byte {ci.chunk_start_offset})")
    for mi in summary.metadata_indexes:
        if not 17 <= mi.offset < mi.offset + mi.length <= de:
            raise LogError(f"{p}: damaged MCAP summary section: a metadata index points outside "
                           f"the data section (byte {mi.offset})")
    return summary, de, dcrc


def walk_records(f: BinaryIO, size: int, *, decode: bool, end: int | None = None,
                 chunk_indexes: dict[int, ChunkIndex] | None = None
                 ) -> Iterator[tuple[int, int, Any]]:
    """The records of the data section of a file of ``size`` bytes open as ``f``, read one by one
    from the start: (offset, opcode, what).

    ``what``: (profile, library) for the header, (name, value, checksummed) for metadata, a
    `DecodedChunk` for a chunk when ``decode`` (else None), the record for a schema or
    channel, the CRC for DataEnd (the walk stops there). Raises `Damaged` where the bytes
    stop making sense, or where a record runs past ``end`` (default: the end of the file)."""
    end = size if end is None else end
    f.seek(8)
    off = 8
    index: dict[int, list[tuple[int, int]]] = {}  # the message index the last chunk implies
    index_of = 0
    while off < end:
        head = f.read(9)
        if len(head) < 9:
            raise Damaged(off, f"the record at byte {off} is cut off by the end of the file "
                               f"({size} bytes)", truncated=True)
        op, length = HEAD.unpack(head)
        name = OP_NAMES.get(op, f"opcode 0x{op:02x}")
        if op not in DATA_OPS or (op == Opcode.HEADER) != (off == 8):
            raise Damaged(off, f"no valid record at byte {off} (a {name} record there)")
        if length > end - off - 9:
            if end == size:
                raise Damaged(off, f"the {name} record at byte {off} runs past the end of the "
                                   f"file ({size} bytes)", truncated=True)
            raise Damaged(off, f"the {name} record at byte {off} ({length} bytes) runs past "
                               f"the end of the data section (byte {end})")
        if op == Opcode.CHUNK and not decode:
            f.seek(length, io.SEEK_CUR)
            off += 9 + length
            continue
        body = f.read(length)
        if len(body) < length:
            raise Damaged(off, f"the {name} record at byte {off} runs past the end of the "
                               f"file ({size} bytes)", truncated=True)
        if op != Opcode.MESSAGE_INDEX:
            index = {}
        if op == Opcode.HEADER:
            try:
                h = Header.read(stream(body))
            except DECODE_ERRORS as exc:
                raise Damaged(off, f"the header record is damaged: {why(exc)}") from None
            yield off, op, (h.profile, h.library)
        elif op == Opcode.METADATA:
            yield off, op, metadata_record(off, body)
        elif op == Opcode.CHUNK:
            ci = None
            if chunk_indexes is not None:
                ci = chunk_indexes.get(off)
                if ci is None:
                    raise Damaged(off, f"the chunk at byte {off} is not in the summary's chunk index")
            chunk = decode_chunk(off, body, ci)
            index, index_of = chunk.index, off
            yield off, op, chunk
        elif op == Opcode.MESSAGE_INDEX and decode:
            check_message_index(off, body, index, index_of)
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                rec = Schema.read(stream(body)) if op == Opcode.SCHEMA else Channel.read(stream(body))
            except DECODE_ERRORS as exc:
                raise Damaged(off, f"the {name} record at byte {off} is damaged: {why(exc)}") from None
            yield off, op, rec
        elif op == Opcode.MESSAGE:
            raise Damaged(off, f"a message record outside any chunk at byte {off}")
        elif op == Opcode.DATA_END:
            if length < 4:
                raise Damaged(off, f"the DataEnd record at byte {off} is damaged")
            yield off, op, struct.unpack_from("<I", body)[0]
            return
        off += 9 + length


def walk_unfinished(f: BinaryIO, size: int, *, decode: bool) -> Iterator[tuple[int, int, Any]]:
    """`walk_records` of a log without a summary; a DataEnd record there means its end is
    damaged."""
    for off, op, rec in walk_records(f, size, decode=decode):
        if op == Opcode.DATA_END:
            foot = size - 8 - FOOTER_BYTES
            f.seek(max(foot, 0))
            if foot > off and f.read(1) == bytes([Opcode.FOOTER]):
                raise Damaged(size - 8, f"the closing magic bytes (at byte "
                                             f"{size - 8}) are damaged")
            raise Damaged(off, f"the file ends ({size} bytes) after its data section "
                               f"(which ends at byte {off}) without a complete summary and "
                               "footer", truncated=True)
        yield off, op, rec
