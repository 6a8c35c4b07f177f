"""Reading a bag's files: which MCAP files make the bag, and their records, through the ``mcap`` library.

A bag is a rosbag2 directory (``metadata.yaml`` + one or more ``.mcap`` files, split bags
included) or a bare ``.mcap`` file.  :func:`resolve_bag` finds the files (in the order of
``metadata.yaml``, else by name) and the files ``metadata.yaml`` lists that are missing;
:class:`McapScan` walks one file's records with :class:`mcap.stream_reader.StreamReader`
(record framing, the data-section CRC, chunk decompression and CRC through
:func:`mcap.stream_reader.get_chunk_data_stream`, Schema / Channel / Metadata records
parsed by the library's record classes) and hands the messages on in batches: one
decompressed chunk, or a run of unchunked messages, with the byte offsets of its message
records per channel.  Channel ids are per file (rosbag2 numbers the channels anew in
every file of a split bag), so every file starts with an empty channel table; a Channel
record may stand anywhere before its channel's first message (an earlier chunk, the top
level).  Message Index records are not needed: each chunk's records are walked.

The one fast path is :func:`chunk_message_offsets`, the walk over a decompressed chunk's
records (a compiled loop over the record headers, :mod:`.compiled`, instead of one Python
record object per message); the test suite checks on every layout of its corpus and on
rosbag2's bags that it finds the same messages, channels and schemas as the library's
:func:`mcap.stream_reader.breakup_chunk`.

What cannot be read is reported, never skipped in silence: a file that ends early (no
footer, a partial record or chunk), a damaged chunk (bad CRC, wrong size, unknown
compression), a data-section CRC mismatch, a listed file that is missing.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.data_stream import ReadDataStream

from biped_sim.errors import BipedSimError

from .compiled import walk_records

MCAP_MAGIC = b'\x89MCAP0\r\n'
COMPRESSIONS = ('', 'none', 'zstd', 'lz4')
_LOOSE_FLUSH = 1 << 20           # bytes of unchunked messages handed on together


class BagError(BipedSimError):
    """The input is not a readable bag (message says why)."""


@dataclass
class BagFiles:
    """The MCAP files of a bag, in order; the rosbag2 metadata (or None); the files that
    ``metadata.yaml`` lists and that are not there (in its order)."""
    files: List[Path]
    meta: Optional[dict]
    missing: List[Path] = field(default_factory=list)
    #: index into ``files`` before which the first missing file stands (None: none missing)
    missing_before: Optional[int] = None


def _yaml_loader():
    import yaml
    return getattr(yaml, 'CSafeLoader', yaml.SafeLoader)     # libyaml where built: 10x faster


YAML_LOADER = _yaml_loader()


def _read_metadata_yaml(path: Path) -> Optional[dict]:
    import yaml
    try:
        doc = yaml.load(path.read_text(encoding='utf-8'), Loader=YAML_LOADER)
        return doc['rosbag2_bagfile_information']
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return None


def check_magic(f: Path):
    with open(f, 'rb') as fh:
        head = fh.read(16)
    if head.startswith(b'SQLite format 3'):
        raise BagError(f'{f}: a sqlite3 bag file; only MCAP bags are read (ros2 bag convert to '
                       'storage_id mcap)')
    if not head.startswith(MCAP_MAGIC):
        raise BagError(f'{f} is not a bag: not an MCAP file (no MCAP magic)')


def resolve_bag(path) -> BagFiles:
    """The files of a bag (directory or file); :class:`BagError` if the path does not exist
    or is no bag."""
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such file or directory (not a bag)')
    if p.is_dir():
        meta = _read_metadata_yaml(p / 'metadata.yaml') if (p / 'metadata.yaml').exists() else None
        if meta is not None and meta.get('storage_identifier') not in (None, 'mcap'):
            raise BagError(f'{p}: storage {meta.get("storage_identifier")!r} is not supported; '
                           'convert it to MCAP (ros2 bag convert, storage_id: mcap)')
        files: List[Path] = []
        missing: List[Path] = []
        missing_before = None
        if meta is not None:
            for rel in meta.get('relative_file_paths') or []:
                f = p / rel
                if f.is_file():
                    files.append(f)
                else:
                    if missing_before is None:
                        missing_before = len(files)
                    missing.append(f)
        if not files and not missing:
            files = sorted(p.glob('*.mcap'), key=lambda f: (len(f.name), f.name))
        if not files:
            if missing:
                raise BagError(f'{p}: none of the files metadata.yaml lists is there '
                               f'({", ".join(m.name for m in missing)})')
            if list(p.glob('*.db3')):
                raise BagError(f'{p}: a sqlite3 bag; only MCAP bags are read (ros2 bag convert '
                               'to storage_id mcap)')
            raise BagError(f'{p} is not a rosbag2 bag: no .mcap file in it')
        for f in files:
            check_magic(f)
        return BagFiles(files, meta, missing, missing_before)
    check_magic(p)
    meta = None
    side = p.parent / 'metadata.yaml'
    if side.exists():
        m = _read_metadata_yaml(side)
        if m is not None and (m.get('relative_file_paths') or []) == [p.name]:
            meta = m        # the bag's only file: its metadata describes it
    return BagFiles([p], meta)


# ------------------------------------------------------------------- one file's records


class Truncated(Exception):
    """The file ends inside a record (``pos``: where the short read began)."""

    def __init__(self, pos: int, want: int, got: int):
        self.pos, self.want, self.got = pos, want, got
        super().__init__(f'{want} bytes wanted at byte {pos}, {got} there')


class _Downstream(Exception):
    """An error of the batch consumer, carried through the reader's own error handling."""

    def __init__(self, exc):
        self.exc = exc


class _StrictFile:
    """A read-only file whose short reads raise :class:`Truncated` (the library's stream
    takes a partial read as data), counting the bytes taken."""

    def __init__(self, fh):
        self.fh = fh
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        b = self.fh.read(n)
        if n is not None and n >= 0 and len(b) < n:
            raise Truncated(self.pos, n, len(b))
        self.pos += len(b)
        return b


class _Records(StreamReader):
    """The library's stream reader, with Message Index records skipped unparsed (the
    chunks are walked; parsing one tuple per message would cost more than the walk)."""

    at = None          #: (start byte, opcode, length) of the record being read

    def _read_record(self, opcode: int, length: int):
        self.at = (self._stream.count - 9, opcode, length)
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)


def _kind(op: int) -> str:
    try:
        return Opcode(op).name.lower().replace('_', ' ')
    except ValueError:
        return f'record (opcode 0x{op:02x})'


def _record_of(cls, body: bytes):
    return cls.read(ReadDataStream(BytesIO(body)))


def chunk_message_offsets(buf: bytes, on_record: Optional[Callable[[int, bytes], None]] = None) -> np.ndarray:
    """Offsets of the Message records in a decompressed chunk's records (the fast path; see
    the module doc); every other record, in order, is handed to ``on_record(opcode, body)``
    first.  A record that overruns the chunk, or bytes left that are no record, raise
    ValueError."""
    b8 = np.frombuffer(buf, np.uint8)
    offs, ops, bad = walk_records(b8)
    if bad >= 0:
        if bad + 9 > len(buf):
            raise ValueError(f'{len(buf) - bad} byte(s) at the end of the chunk are no record')
        raise ValueError(f'a record (opcode 0x{buf[bad]:02x}) overruns its chunk at offset {bad}')
    is_msg = ops == 5
    if on_record is not None and not is_msg.all():
        for q in offs[~is_msg].tolist():
            ln = int.from_bytes(buf[q + 1:q + 9], 'little')
            on_record(buf[q], buf[q + 9:q + 9 + ln])
    m = offs[is_msg]
    if len(m):
        ln = b8[(m + 1)[:, None] + np.arange(8)].copy().view('<u8')[:, 0]
        if np.any(ln < 22):
            raise ValueError(f'a message record of {int(ln.min())} bytes at offset {int(m[np.argmin(ln)])}')
    return m


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    type: str             #: the schema name (ROS type), '' without a schema
    encoding: str


class McapScan:
    """One pass over one MCAP file.  ``on_batch(buf, by_channel)`` gets each chunk's (or
    run of unchunked messages') record bytes and ``{ChannelInfo: message record offsets}``;
    ``on_metadata(name, dict)`` each Metadata record.  :meth:`run` returns None when the
    file was read to its footer, else why it stopped and where: ``(byte, reason)``."""

    def __init__(self, path: Path, on_batch, on_metadata=None, on_progress=None):
        self.path = Path(path)
        self.on_batch = on_batch
        self.on_metadata = on_metadata
        self.on_progress = on_progress
        self.schemas: Dict[int, str] = {}
        self.channels: Dict[int, ChannelInfo] = {}
        self.chunks = 0
        self.bytes_read = 0          #: bytes of whole records taken
        self._loose = bytearray()

    # records inside a chunk and at the top level
    def _schema(self, s: Schema):
        self.schemas[s.id] = s.name

    def _channel(self, c: Channel):
        if c.schema_id and c.schema_id not in self.schemas:
            raise BagError(f'{self.path}: channel {c.id} ({c.topic}) names schema {c.schema_id}, '
                           'which no earlier schema record defines')
        self.channels[c.id] = ChannelInfo(c.topic, self.schemas.get(c.schema_id, ''), c.message_encoding)

    def _in_chunk(self, op: int, body: bytes):
        if op == Opcode.SCHEMA:
            self._schema(_record_of(Schema, body))
        elif op == Opcode.CHANNEL:
            self._channel(_record_of(Channel, body))

    def _hand_on(self, buf: bytes, offs: np.ndarray):
        if not len(offs):
            return
        b8 = np.frombuffer(buf, np.uint8)
        cid = b8[offs + 9].astype(np.int64) | (b8[offs + 10].astype(np.int64) << 8)
        by: Dict[ChannelInfo, np.ndarray] = {}
        for c in np.unique(cid):
            ch = self.channels.get(int(c))
            if ch is None:
                raise BagError(f'{self.path}: a message on channel {int(c)}, which no earlier channel '
                               'record of this file defines')
            o = offs[cid == c]
            prev = by.get(ch)
            by[ch] = o if prev is None else np.sort(np.concatenate((prev, o)))
        try:
            self.on_batch(buf, by)
        except Exception as exc:  # noqa: BLE001 -- not the file's fault: raised as it is, below
            raise _Downstream(exc) from None

    def _flush_loose(self):
        if self._loose:
            buf = bytes(self._loose)
            self._loose = bytearray()
            self._hand_on(buf, chunk_message_offsets(buf))

    def _message(self, m: Message):
        # unchunked messages: put back into record form, handed on like a chunk's records
        self._loose += struct.pack('<BQHIQQ', 5, 22 + len(m.data), m.channel_id, m.sequence, m.log_time,
                                   m.publish_time)
        self._loose += m.data
        if len(self._loose) >= _LOOSE_FLUSH:
            self._flush_loose()

    def _chunk(self, c: Chunk, pos: int) -> Optional[str]:
        """Hand a chunk's messages on; the reason if it is damaged."""
        try:
            if c.compression not in COMPRESSIONS:
                raise ValueError(f'unknown chunk compression {c.compression!r}')
            stream, n = get_chunk_data_stream(c, validate_crc=True)
            buf = stream.read(n) if n else b''
            if len(buf) != c.uncompressed_size:
                raise ValueError(f'it decompresses to {len(buf)} bytes, its header says {c.uncompressed_size}')
            offs = chunk_message_offsets(buf, self._in_chunk)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 -- zstd/lz4/CRC errors: a damaged chunk ends the read
            return f'chunk {self.chunks + 1} at byte {pos} is damaged ({exc})'
        self.chunks += 1
        self._hand_on(buf, offs)
        return None

    def run(self) -> Optional[Tuple[int, str]]:
        size = self.path.stat().st_size
        with open(self.path, 'rb') as fh:
            sf = _StrictFile(fh)
            reader = _Records(sf, emit_chunks=True, validate_crcs=True)
            self.bytes_read = start = 8
            try:
                for rec in reader.records:
                    if isinstance(rec, Message):
                        self._message(rec)
                    else:
                        self._flush_loose()
                        if isinstance(rec, Chunk):
                            why = self._chunk(rec, reader.at[0])
                            if why is not None:
                                return reader.at[0], why
                        elif isinstance(rec, Schema):
                            self._schema(rec)
                        elif isinstance(rec, Channel):
                            self._channel(rec)
                        elif isinstance(rec, Metadata) and self.on_metadata is not None:
                            self.on_metadata(rec.name, rec.metadata)
                        elif isinstance(rec, (DataEnd, Footer)):
                            self.bytes_read = size
                            return None     # the data section is over (the summary is not needed)
                    self.bytes_read = start = sf.pos
                    if self.on_progress is not None:
                        self.on_progress(start)
            except _Downstream as d:
                raise d.exc
            except Truncated as exc:
                self._flush_loose()
                at = reader.at
                if at is not None and exc.pos < at[0] + 9 + at[2]:
                    start, kind = at[0], _kind(at[1])     # inside this record's body
                elif at is not None:
                    start, kind = at[0] + 9 + at[2], 'record header'
                else:
                    start, kind = 8, 'record header'
                self.bytes_read = start
                if start == size:
                    return start, (f'the file ends at byte {start} without a footer '
                                   '(the recorder did not finish it)')
                return start, (f'the file ends inside a {kind} at byte {start} of {size} '
                               f'({size - start} byte(s) of it are there)')
            except (McapError, ValueError) as exc:
                # the data section's CRC (the library's CRC error is a ValueError), a record
                # longer than the limit, a record the library cannot parse
                self._flush_loose()
                start = reader.at[0] if reader.at is not None else start
                return start, f'the file is damaged at byte {start} ({exc})'
        self._flush_loose()
        return None


__all__ = ['BagError', 'BagFiles', 'resolve_bag', 'check_magic', 'McapScan', 'ChannelInfo',
           'chunk_message_offsets', 'MCAP_MAGIC']
