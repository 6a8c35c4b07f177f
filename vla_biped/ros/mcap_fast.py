"""An MCAP writer whose bytes are those of ``mcap.writer.Writer`` and whose messages are cheap.

The recorder writes up to ten messages per simulated period of 0.2 ms; through
``mcap.writer.Writer.add_message`` each costs ~15 us of Python (a ``Message`` dataclass, a
record written field by field into a ``BytesIO`` with a seek back for its length, index
tuples, statistics), more than building and serializing the message.  :class:`McapWriter`
writes the same file -- every record, offset, index, CRC and the summary section are those
that ``mcap.writer.Writer`` (mcap-python 1.6, options ``enable_crcs=True``, everything else
at its default: chunked, every index, repeated schemas and channels, statistics, summary
offsets, no data-section CRC) writes for the same calls, byte for byte (checked in the
tests) -- but a message is one ``struct`` pack and two appends to a ``bytearray``, and its
message-index entry two appends to a list; the chunk's times, the message indexes and the
statistics are computed when the chunk is finished.

The rare records (header, schemas, channels, chunks, indexes, metadata, statistics, summary)
are written by ``mcap.records`` itself.

When a chunk is finished (larger than ``chunk_size``, or :meth:`flush`), the chunk and its
message indexes are written to the stream and the stream is flushed: a completed chunk is in
the operating system's hands at once (what a SIGKILL cannot take away), and nothing else
costs a system call.
"""

from __future__ import annotations

import struct
import zlib
from typing import Dict, List, Optional

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MCAP0_MAGIC = b'\x89MCAP0\r\n'
COMPRESSIONS = ('zstd', 'lz4', 'none')

#: opcode, record length, channel id, sequence, log time, publish time (then the data)
MESSAGE_HEADER = struct.Struct('<BQHIQQ')
_MSG_OVERHEAD = 22   # record length less the data: 2 + 4 + 8 + 8
_INDEX_HEAD = struct.Struct('<BQHI').pack


def _record(rec) -> bytes:
    rb = RecordBuilder()
    rec.write(rb)
    return rb.end()


def _compressor(compression: str):
    if compression == 'zstd':
        import zstandard

        return 'zstd', zstandard.compress
    if compression == 'lz4':
        import lz4.frame

        return 'lz4', lz4.frame.compress
    if compression == 'none':
        return '', None
    raise ValueError(f'compression must be one of {COMPRESSIONS}, got {compression!r}')


class McapWriter:
    """``mcap.writer.Writer(stream, chunk_size, compression, enable_crcs=True)`` (see the
    module doc); ``compression``: 'zstd', 'lz4' or 'none'.

    Hot path: :meth:`add_message`.
    """

    def __init__(self, stream, *, chunk_size: int = 1024 * 1024, compression: str = 'zstd'):
        self._stream = stream
        self._pos = stream.tell()
        self.chunk_size = int(chunk_size)
        self._cname, self._compress = _compressor(compression)
        #: records of the chunk in progress (schemas, channels, messages)
        self.chunk = bytearray()
        #: message index of the chunk in progress: channel id -> [t0, offset0, t1, ...]
        self.index: Dict[int, List[int]] = {}
        self._schemas: List[Schema] = []
        self._channels: List[Channel] = []
        #: messages per channel in the order of their first message (the statistics')
        self._counts: Dict[int, int] = {}
        self._message_count = 0
        self._start_time = 0
        self._end_time = 0
        self._chunk_count = 0
        self._chunk_indexes: List[ChunkIndex] = []
        self._metadata_indexes: List[MetadataIndex] = []
        self.finished = False

    # -- statistics of the chunks written so far (all messages after flush/finish) ------
    @property
    def message_count(self) -> int:
        return self._message_count

    @property
    def message_start_time(self) -> int:
        return self._start_time

    @property
    def message_end_time(self) -> int:
        return self._end_time

    # -- writing to the stream ------------------------------------------------------
    def _write(self, data: bytes):
        self._stream.write(data)
        self._pos += len(data)

    def start(self, profile: str = '', library: str = ''):
        self._write(MCAP0_MAGIC + _record(Header(profile, library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self.chunk += _record(schema)
        self._maybe_finish_chunk()
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Optional[Dict[str, str]] = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata or {}))
        self._channels.append(channel)
        self.chunk += _record(channel)
        self._maybe_finish_chunk()
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data, publish_time: int,
                    sequence: int = 0):
        chunk = self.chunk
        ix = self.index.get(channel_id)
        if ix is None:
            ix = self.index[channel_id] = []
        ix.append(log_time)
        ix.append(len(chunk))
        chunk += MESSAGE_HEADER.pack(5, _MSG_OVERHEAD + len(data), channel_id, sequence,
                                     log_time, publish_time)
        chunk += data
        if len(chunk) > self.chunk_size:
            self.finish_chunk()

    def _maybe_finish_chunk(self):
        if len(self.chunk) > self.chunk_size:
            self.finish_chunk()

    def finish_chunk(self):
        """Write the chunk in progress (if it holds a message) and its message indexes, and
        flush the stream."""
        index = self.index
        if not index:
            return
        data = bytes(self.chunk)
        start = min(min(ix[0::2]) for ix in index.values())
        end = max(0, max(max(ix[0::2]) for ix in index.values()))
        counts = self._counts
        n = 0
        for cid, ix in index.items():
            k = len(ix) >> 1
            counts[cid] = counts.get(cid, 0) + k
            n += k
        if self._message_count == 0:
            self._start_time = start
        else:
            self._start_time = min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self._message_count += n
        self._chunk_count += 1
        cdata = self._compress(data) if self._compress is not None else data
        chunk = _record(Chunk(compression=self._cname, data=cdata, message_start_time=start,
                              message_end_time=end, uncompressed_crc=zlib.crc32(data),
                              uncompressed_size=len(data)))
        chunk_start = self._pos
        index_start = chunk_start + len(chunk)
        parts = [chunk]
        offsets = {}
        length = 0
        for cid, ix in index.items():
            offsets[cid] = index_start + length
            m = len(ix)
            parts.append(_INDEX_HEAD(Opcode.MESSAGE_INDEX, 6 + 8 * m, cid, 8 * m))
            parts.append(struct.pack(f'<{m}Q', *ix))
            length += 15 + 8 * m
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=len(chunk), message_index_offsets=offsets,
            message_index_length=length, compression=self._cname,
            compressed_size=len(cdata), uncompressed_size=len(data)))
        self.chunk = bytearray()
        self.index = {}
        self._write(b''.join(parts))
        self._stream.flush()

    def flush(self):
        """End the chunk in progress and flush the stream (``mcap.writer.Writer.flush``)."""
        self.finish_chunk()
        self._stream.flush()

    def add_metadata(self, name: str, data: Dict[str, str]):
        rec = _record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(rec),
                                                    name=name))
        self._write(rec)

    # -- the summary ------------------------------------------------------------------
    def finish(self):
        """Finish the chunk in progress, write the data end, the summary section, the footer
        and the closing magic (``mcap.writer.Writer.finish``; the stream stays open)."""
        self.finish_chunk()
        self._write(_record(DataEnd(0)))
        summary_start = self._pos
        sb = RecordBuilder()
        offsets = []

        def group(opcode, records):
            begin = sb.count
            for r in records:
                r.write(sb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=sb.count - begin))

        stats = Statistics(
            message_count=self._message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=self._chunk_count,
            message_start_time=self._start_time, message_end_time=self._end_time,
            channel_message_counts=dict(self._counts))
        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack('<BQQQ', Opcode.FOOTER, 8 + 8 + 4,
                                     summary_start if summary else 0, summary_offset_start), crc)
        self._write(summary)
        self._write(_record(Footer(summary_start=summary_start if summary else 0,
                                   summary_offset_start=summary_offset_start,
                                   summary_crc=crc)) + MCAP0_MAGIC)
        self.finished = True


__all__ = ['McapWriter', 'COMPRESSIONS']
