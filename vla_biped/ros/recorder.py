"""rosbag2 (MCAP) recording on simulated time, and reading bags back -- truncated ones too.

:class:`BagRecorder` writes a rosbag2 bag *directory* as ``ros2 bag record -s mcap`` on
Jazzy does: ``<name>/metadata.yaml`` (rosbag2 metadata version 9 by default, 8 on request)
and ``<name>/<name>_0.mcap`` with profile ``ros2``, one ``ros2msg`` schema per type (the
typestore's message definition), one ``cdr`` channel per topic whose metadata holds
``offered_qos_profiles`` (YAML, rosbag2 Jazzy format) and ``topic_type_hash`` (RIHS01), and a
``rosbag2`` metadata record with ``serialized_metadata``.  Messages are CDR from the
typestore's ``serialize_cdr``; every message's log time (and publish time) is the
**simulated** time in integer ns that the caller gives -- never wall time.  The bag says so
in ``custom_data: {vla_biped.log_time: simulated_ns}``.

Why the MCAP file is written by this package's MCAP writer under ``rosbags.rosbag2.Writer``
------------------------------------------------------------------------------------------
``rosbags.rosbag2.Writer`` is used for the bag itself (connections, message definitions
and hashes, QoS serialization, counts, ``metadata.yaml``), but its own MCAP storage
(rosbags 0.11.9 ``McapWriter``) does not suit a recorder that must survive ``kill -9``:
it closes a chunk only past a fixed 1 MiB (not configurable), writes it through a Python
buffer without flushing, and stores chunks without CRCs.  So the writer is given a storage
backend of this module (``rosbags``' own storage protocol: ``add_msgtype``,
``add_connection``, ``write``, ``close``, ``abort``) built on
:class:`vla_biped.ros.mcap_fast.McapWriter`, which writes what ``mcap.writer.Writer``
(with chunk CRCs) writes, byte for byte: it takes a ``chunk_size``, compresses per chunk
(zstd, lz4 or none), writes a CRC of every chunk, and its ``flush()`` ends the chunk in
progress.  Every chunk is written and the file flushed the moment it is completed, so every
completed chunk is in the operating system's hands: a SIGKILL loses at most the chunk in
progress, i.e. ``chunk_size`` bytes, or ``flush_interval_ns`` of simulated time if that is
set.  The schemas and channels are in the first chunk, so a file killed before its first
chunk was completed holds no message.  ``metadata.yaml`` is written at close only (like
rosbag2); a killed bag has none: :func:`read_truncated_mcap` reads its MCAP file directly,
and :func:`recover_bag` copies what survived into a finished bag.

The hot path (:meth:`BagRecorder.write`, and the tap of :meth:`BagRecorder.make_tap` that
the recorder node uses) appends each message record straight to the chunk in progress
(``BagRecorder._append``: one ``struct`` pack, two appends) and keeps the counts itself;
the rosbags Writer is handed the message counts and the first and last log times at close
(what its own ``write`` would have kept) for ``metadata.yaml``.

Closing: :meth:`BagRecorder.close` (idempotent), the context manager, or
:meth:`BagRecorder.install_signal_handlers` -- SIGTERM/SIGINT then close the bag (after the
message being written, if a signal arrives mid-write) and then run the previous handler
(SIGINT: ``KeyboardInterrupt``; SIG_DFL: the signal is re-raised so the process ends as it
would have).  A closed bag opens with both ``rosbags.rosbag2.Reader`` and
``mcap.reader.make_reader``.
"""

from __future__ import annotations

import functools
import os
import signal
import struct
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version as _pkg_version
from io import RawIOBase
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Mapping, NamedTuple, Optional, Tuple, Union

from biped_sim.model_text import MODEL_KEY, MODEL_RECORD_KEY
from vla_biped.ros import RecorderError
from vla_biped.ros import messages as _messages
from vla_biped.ros.mcap_fast import McapWriter
from vla_biped.ros.qos import CLOCK_QOS, QosLike, qos_profile, to_rosbags

MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_FOOTER = 0x02
_OP_CHUNK = 0x06
_COMPRESSIONS = ('zstd', 'lz4', 'none')
_NEVER = 1 << 64   # past every log time (uint64)


def _version(pkg):
    try:
        return _pkg_version(pkg)
    except PackageNotFoundError:  # pragma: no cover
        return '0'


class BagMessage(NamedTuple):
    """One message read from a bag."""

    topic: str
    type: str
    log_time_ns: int
    msg: Any


# ------------------------------------------------------------------ storage backend


class _McapStorage:
    """rosbags ``StorageWriter`` protocol on :class:`vla_biped.ros.mcap_fast.McapWriter`
    (see module doc)."""

    def __init__(self, path: Path, compression, *, chunk_size: int, chunk_compression: str):
        _ = compression  # rosbag2-level compression stays 'none'; chunks compress below
        self.path = path / f'{path.name}_0.mcap'
        self._file = self.path.open('xb')
        self._mcap = McapWriter(self._file, chunk_size=chunk_size,
                                compression=chunk_compression)
        self._mcap.start(profile='ros2',
                         library=f'vla_biped rosbags-{_version("rosbags")} '
                                 f'mcap-python-{_version("mcap")}')
        self._file.flush()
        self._schemas: Dict[str, int] = {}
        #: rosbags connection id -> [MCAP channel id, messages written (= last sequence)]
        self.slots: Dict[int, List[int]] = {}
        self.closed = False

    def add_msgtype(self, connection):
        from rosbags.interfaces import MessageDefinitionFormat

        encoding = ('ros2msg' if connection.msgdef.format == MessageDefinitionFormat.MSG
                    else 'ros2idl')
        self._schemas[connection.msgtype] = self._mcap.register_schema(
            name=connection.msgtype, encoding=encoding,
            data=connection.msgdef.data.encode('utf-8'))

    def add_connection(self, connection, offered_qos_profiles: str):
        cid = self._mcap.register_channel(
            topic=connection.topic,
            message_encoding=connection.ext.serialization_format,
            schema_id=self._schemas[connection.msgtype],
            metadata={'offered_qos_profiles': offered_qos_profiles,
                      'topic_type_hash': connection.digest or ''},
        )
        self.slots[connection.id] = [cid, 0]

    def write(self, connection, timestamp: int, data):
        self.append(self.slots[connection.id], timestamp, data)

    def append(self, slot: List[int], t: int, data):
        """One message on the channel of ``slot`` ([MCAP channel id, messages written]; the
        sequence counts from 1) at log and publish time ``t``; the recorder's hot path."""
        n = slot[1] = slot[1] + 1
        self._mcap.add_message(slot[0], t, data, t, n & 0xFFFFFFFF)

    def flush(self):
        """End the chunk in progress and hand everything to the OS."""
        self._mcap.flush()

    def close(self, version: int, metadata: str):
        _ = version
        self._mcap.flush()
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': metadata})
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True

    def abort(self):
        if not self._file.closed:
            self._file.flush()
            self._file.close()
        self.closed = True


# ------------------------------------------------------------------------- recorder


TopicSpec = Union[str, Tuple[str, QosLike]]


class BagRecorder:
    """Record messages into a new rosbag2 bag directory ``path`` (MCAP storage).

    ``topics``: ``{name: (msg_type_name, qos)}`` (``qos`` an int depth or a
    :class:`~vla_biped.ros.qos.QosProfile`; a bare type name means depth 10).  Every topic
    is in the bag even if no message comes.  ``chunk_size``: bytes of a chunk before it is
    written (the most a SIGKILL loses); ``flush_interval_ns``: also end a chunk once this
    much simulated time has passed since the last one; ``compression``: of chunks, 'zstd',
    'lz4' or 'none'; ``version``: rosbag2 metadata version, 9 (Jazzy) or 8.

    The bag is opened here; :meth:`close` (or leaving a ``with`` block) finishes it.
    """

    def __init__(self, path, topics: Mapping[str, TopicSpec], *, chunk_size: int = 1 << 20,
                 flush_interval_ns: Optional[int] = None, compression: str = 'zstd',
                 version: int = 9, custom_data: Optional[Mapping[str, str]] = None):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError

        if compression not in _COMPRESSIONS:
            raise RecorderError(f'compression must be one of {_COMPRESSIONS}, got {compression!r}')
        if version not in (8, 9):
            raise RecorderError(f'rosbag2 metadata version must be 8 or 9, got {version!r}')
        if not isinstance(chunk_size, int) or chunk_size < 1:
            raise RecorderError(f'chunk_size must be a positive int, got {chunk_size!r}')
        if not topics:
            raise RecorderError('a bag needs at least one topic')
        self.path = Path(path)
        self._last_flush_ns: Optional[int] = None
        self.flush_interval_ns = flush_interval_ns
        self._typestore = _messages.typestore()
        self.topics: Dict[str, Tuple[str, Any]] = {}
        for name, spec in topics.items():
            type_name, qos = (spec, 10) if isinstance(spec, str) else spec
            type_name = _messages.normalize_type_name(type_name)
            _messages.message_class(type_name)  # unknown type -> MessageError
            self.topics[name] = (type_name, qos_profile(qos))
        try:
            writer = Writer(self.path, version=version, storage_plugin=StoragePlugin.MCAP)
            # the storage backend of this module instead of rosbags' McapWriter (module doc)
            writer.STORAGE_PLUGINS = {StoragePlugin.MCAP: functools.partial(
                _McapStorage, chunk_size=chunk_size, chunk_compression=compression)}
            writer.set_custom_data('vla_biped.log_time', 'simulated_ns')
            custom = dict(custom_data or {})
            # the run's model file (vla_biped.model) is an MCAP metadata record written before
            # the first chunk, so that a killed recorder's bag keeps it, not a metadata.yaml string
            model_text = custom.pop(MODEL_KEY, None)
            for key, value in custom.items():
                writer.set_custom_data(str(key), str(value))
            writer.open()
        except (WriterError, OSError) as exc:
            raise RecorderError(f'cannot create bag {self.path}: {exc}') from exc
        self._writer = writer
        self._storage = writer.storage
        self._mcap = self._storage._mcap
        if model_text is not None:
            self._mcap.add_metadata(MODEL_KEY, {MODEL_RECORD_KEY: str(model_text)})
        self._connections = {}
        #: topic -> the storage's [MCAP channel id, messages written] of its connection
        self._slots: Dict[str, List[int]] = {}
        for name, (type_name, qos) in self.topics.items():
            conn = self._connections[name] = writer.add_connection(
                name, type_name, typestore=self._typestore,
                offered_qos_profiles=[to_rosbags(qos)])
            self._slots[name] = self._storage.slots[conn.id]
        self._closed = False
        self._in_write = False
        self._pending_signal: Optional[int] = None
        self._prev_handlers: Dict[int, Any] = {}
        self._taps: List[Tuple[Any, Any]] = []

    # -- properties -------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_counts(self) -> Dict[str, int]:
        return {name: slot[1] for name, slot in self._slots.items()}

    @property
    def mcap_path(self) -> Path:
        return self._writer.storage.path if self._writer.storage else \
            self.path / f'{self.path.name}_0.mcap'

    # -- writing ----------------------------------------------------------------------
    def _serialize(self, topic, type_name, msg):
        if isinstance(msg, (bytes, bytearray, memoryview)):
            return msg if msg.__class__ is bytes else bytes(msg)
        got = getattr(msg, '__msgtype__', None)
        if got is not None:
            if got != type_name:
                raise RecorderError(f'topic {topic} records {type_name}, got a {got} message')
            return bytes(self._typestore.serialize_cdr(msg, type_name))
        try:  # an rclpy message (real ROS 2 machine)
            from rclpy.serialization import serialize_message
        except ImportError:
            raise RecorderError(f'topic {topic}: {msg!r} is not a {type_name} message') from None
        return serialize_message(msg)

    def write(self, topic: str, msg, log_time_ns: int):
        """Append ``msg`` (a message of the topic's type, or its CDR bytes) at simulated time
        ``log_time_ns``."""
        if self._closed:
            raise RecorderError(f'bag {self.path} is closed')
        slot = self._slots.get(topic)
        if slot is None:
            raise RecorderError(f'topic {topic} is not recorded in {self.path} '
                                f'(recorded: {sorted(self.topics)})')
        if log_time_ns.__class__ is not int or log_time_ns < 0:
            log_time_ns = self._checked_time(log_time_ns)
        self._append(slot, self._serialize(topic, self.topics[topic][0], msg), log_time_ns)

    @staticmethod
    def _checked_time(t):
        if isinstance(t, bool) or not isinstance(t, int) or t < 0:
            raise RecorderError(f'log time must be a non-negative int of ns, got {t!r}')
        return int(t)

    def _append(self, slot: List[int], data, t: int):
        """The hot path: CDR ``data`` at (checked) log time ``t`` on the channel of ``slot``
        (its sequence counts from 1), straight into the MCAP chunk in progress; then the
        flush interval.  A SIGTERM/SIGINT that comes meanwhile is handled after it."""
        self._in_write = True
        try:
            # a completed chunk is written and flushed to the OS by the MCAP writer
            self._storage.append(slot, t, data)
            if t >= self._flush_due_ns:
                self._flush_due(t)
        finally:
            self._in_write = False
        if self._pending_signal is not None:
            signum, self._pending_signal = self._pending_signal, None
            self._close_and_redeliver(signum, None)

    def _flush_due(self, t: int):
        """The flush interval: the first message starts it; a message ``flush_interval_ns``
        or more after the last flush ends the chunk in progress."""
        if self._last_flush_ns is not None:
            self._storage.flush()
        self._last_flush_ns = t
        self._flush_due_ns = t + self._flush_interval_ns

    @property
    def flush_interval_ns(self) -> Optional[int]:
        return self._flush_interval_ns

    @flush_interval_ns.setter
    def flush_interval_ns(self, value: Optional[int]):
        self._flush_interval_ns = value
        if value is None:
            self._flush_due_ns = _NEVER
        elif self._last_flush_ns is None:
            self._flush_due_ns = -1   # the first message starts the interval
        else:
            self._flush_due_ns = self._last_flush_ns + value

    def flush(self):
        """End the chunk in progress: everything written so far survives a kill."""
        if not self._closed:
            self._storage.flush()

    def cdr_writer(self, topic: str) -> Callable[[bytes, int], None]:
        """``fn(cdr, log_time_ns)``: append CDR bytes of ``topic`` (as :meth:`write` does,
        without its checks per message: ``log_time_ns`` an int of ns, the bag open)."""
        slot = self._slots.get(topic)
        if slot is None:
            raise RecorderError(f'topic {topic} is not recorded in {self.path} '
                                f'(recorded: {sorted(self.topics)})')
        append = self._append

        def write(cdr: bytes, log_time_ns: int):
            append(slot, cdr, log_time_ns)
        return write

    def make_tap(self, serializers: Optional[Mapping[str, Any]] = None):
        """A callback for :meth:`EmbeddedContext.add_tap
        <vla_biped.ros.runtime.EmbeddedContext.add_tap>` that records this bag's topics
        (each message at the sim time of its publication).  ``serializers``: ``{type name:
        fn(msg) -> CDR bytes}`` to use instead of the typestore's ``serialize_cdr`` (they
        must give its bytes)."""
        serializers = serializers or {}
        table = {}
        for name, (type_name, _) in self.topics.items():
            ser = serializers.get(type_name) or functools.partial(self._serialize, name,
                                                                  type_name)
            table[name] = (self._slots[name], type_name, ser)
        append = self._append

        def tap(topic, type_name, msg, t_ns):
            if self._closed:
                raise RecorderError(f'bag {self.path} is closed')
            entry = table.get(topic)
            if entry is None:
                raise RecorderError(f'topic {topic} is not recorded in {self.path}')
            slot, want, ser = entry
            if type_name != want:
                raise RecorderError(f'topic {topic} carries {type_name}; the bag records '
                                    f'{want}')
            if t_ns.__class__ is not int or t_ns < 0:
                t_ns = self._checked_time(t_ns)
            append(slot, ser(msg), t_ns)
        return tap

    # -- taps ---------------------------------------------------------------------------
    def attach(self, context):
        """Record the topics of this bag from an :class:`~vla_biped.ros.runtime.EmbeddedContext`
        (each message at the sim time of its publication)."""
        for name, (type_name, _) in self.topics.items():
            have = context.topic_list().get(name)
            if have is not None and have != type_name:
                raise RecorderError(f'topic {name} is {have} in the context, {type_name} here')

        handle = context.add_tap(self.make_tap(), topics=self.topics.keys())
        self._taps.append((context, handle))
        return handle

    def detach(self):
        for context, handle in self._taps:
            context.remove_tap(handle)
        self._taps = []

    @classmethod
    def for_context(cls, path, context, topics=None, **kwargs) -> 'BagRecorder':
        """A recorder of ``topics`` (default: every topic of ``context`` now) attached to it;
        each topic's QoS is its first publisher's (if it has none: depth 10, and for
        ``/clock`` the clock QoS, depth 1 best effort)."""
        listing = context.topic_list()
        names = list(listing) if topics is None else list(topics)
        spec = {}
        for name in names:
            if name not in listing:
                raise RecorderError(f'topic {name} is not in the context')
            pubs = context.publishers(name)
            default = CLOCK_QOS if name == '/clock' else 10
            spec[name] = (listing[name], pubs[0].qos if pubs else default)
        rec = cls(path, spec, **kwargs)
        rec.attach(context)
        return rec

    # -- closing ----------------------------------------------------------------------
    def close(self):
        """Finish the MCAP file and write ``metadata.yaml`` (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.detach()
        self._restore_handlers()
        try:
            self._sync_writer()
            self._writer.close()
        except Exception as exc:  # keep what was written; report the failure
            try:
                self._writer.abort()
            finally:
                raise RecorderError(f'closing bag {self.path} failed: {exc}') from exc

    def _sync_writer(self):
        """Give the rosbags Writer the counts and times of the messages appended past it
        (what its ``write`` would have kept), for ``metadata.yaml``."""
        self._storage.flush()   # the statistics cover every message once its chunk ends
        w, m = self._writer, self._mcap
        for name, conn in self._connections.items():
            w.counts[conn.id] = self._slots[name][1]
        if m.message_count:
            w.min_timestamp = min(w.min_timestamp, m.message_start_time)
            w.max_timestamp = max(w.max_timestamp, m.message_end_time)

    def abort(self):
        """Stop without finishing (the file is left as a kill would leave it, flushed)."""
        if self._closed:
            return
        self._closed = True
        self.detach()
        self._restore_handlers()
        self._writer.abort()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        return False

    # -- signals ------------------------------------------------------------------------
    def install_signal_handlers(self, signals=(signal.SIGTERM, signal.SIGINT)):
        """Close the bag on these signals, then run the previous handler (main thread only)."""
        for sig in signals:
            if sig not in self._prev_handlers:
                self._prev_handlers[sig] = signal.getsignal(sig)
            signal.signal(sig, self._on_signal)

    def _restore_handlers(self):
        for sig, prev in list(self._prev_handlers.items()):
            try:
                signal.signal(sig, prev if prev is not None else signal.SIG_DFL)
            except (ValueError, OSError):  # not the main thread / interpreter ending
                pass

    def _on_signal(self, signum, frame):
        if self._in_write:
            self._pending_signal = signum
            return
        self._close_and_redeliver(signum, frame)

    def _close_and_redeliver(self, signum, frame):
        prev = self._prev_handlers.get(signum, signal.SIG_DFL)
        self.close()
        if callable(prev):
            prev(signum, frame)
        elif prev == signal.SIG_IGN:
            return
        else:
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)


# --------------------------------------------------------------------------- reading


def _mcap_file(path) -> Path:
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob('*.mcap'))
        if len(files) != 1:
            raise RecorderError(f'{p} holds {len(files)} .mcap files; expected one')
        return files[0]
    return p


def read_bag(path, topics=None) -> Iterator[BagMessage]:
    """``(topic, type, log_time_ns, msg)`` of every message of a closed bag directory, in
    log-time order, read with ``rosbags.rosbag2.Reader`` and the Jazzy typestore."""
    from rosbags.rosbag2 import Reader

    ts = _messages.typestore()
    with Reader(Path(path)) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, t_ns, raw in reader.messages(connections=conns):
            yield BagMessage(conn.topic, conn.msgtype, t_ns, ts.deserialize_cdr(raw, conn.msgtype))


def bag_metadata(path) -> Dict[str, Any]:
    """``rosbag2_bagfile_information`` of a bag directory's ``metadata.yaml``."""
    import yaml

    meta = Path(path) / 'metadata.yaml'
    try:
        return yaml.safe_load(meta.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
    except (OSError, KeyError, TypeError) as exc:
        raise RecorderError(f'{meta}: no rosbag2 metadata ({exc})') from exc


@dataclass
class TruncatedRead:
    """What :func:`read_truncated_mcap` recovered."""

    messages: List[BagMessage] = field(default_factory=list)
    #: ``{topic: (type, offered_qos_profiles YAML)}`` of the channels read
    topics: Dict[str, Tuple[str, str]] = field(default_factory=dict)
    file_bytes: int = 0        #: size of the file
    complete_bytes: int = 0    #: bytes of whole records from the start (what was read)
    chunks: int = 0            #: whole chunks read
    footer: bool = False       #: the file was finished (has a footer)
    error: Optional[str] = None  #: why reading stopped before ``complete_bytes``, if it did

    @property
    def truncated(self) -> bool:
        return not self.footer


class _Window(RawIOBase):
    """Bytes ``[start, end)`` of an open binary file, read sequentially."""

    def __init__(self, f, start: int, end: int):
        self._f, self._pos, self._end = f, start, end

    def readable(self):
        return True

    def readinto(self, buf):
        n = min(len(buf), self._end - self._pos)
        if n <= 0:
            return 0
        self._f.seek(self._pos)
        data = self._f.read(n)
        buf[:len(data)] = data
        self._pos += len(data)
        return len(data)


def read_truncated_mcap(path) -> TruncatedRead:
    """Every message in the whole records of an MCAP file, finished or not.

    ``path`` is the ``.mcap`` file or its bag directory.  The record headers (opcode, length)
    are walked from the start to find where the last whole record ends -- a kill mid-chunk
    leaves a partial record there -- and only that prefix is parsed, by
    ``mcap.stream_reader.StreamReader`` (on its own it would misread a partial record),
    validating chunk CRCs.  Messages are decoded with the schemas' type names and the Jazzy
    typestore.  Memory use is bounded by the largest chunk, not the file.
    """
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import CRCValidationError, StreamReader

    path = _mcap_file(path)
    out = TruncatedRead(file_bytes=path.stat().st_size)
    with open(path, 'rb') as f:
        if f.read(8) != MCAP_MAGIC:
            raise RecorderError(f'{path} is not an MCAP file (bad magic)')
        pos = 8
        while pos + 9 <= out.file_bytes:
            f.seek(pos)
            opcode, length = struct.unpack('<BQ', f.read(9))
            end = pos + 9 + length
            if end > out.file_bytes:
                break
            pos = end
            if opcode == _OP_CHUNK:
                out.chunks += 1
            if opcode == _OP_FOOTER:
                f.seek(pos)
                out.footer = f.read(8) == MCAP_MAGIC
                if out.footer:
                    pos += 8
                break
        out.complete_bytes = pos
        ts = _messages.typestore()
        schemas: Dict[int, str] = {}
        channels: Dict[int, Tuple[str, str]] = {}
        if out.footer:  # a finished file: magic, records, footer, magic
            reader = StreamReader(_Window(f, 0, pos), validate_crcs=True)
        else:  # the whole records after the leading magic; EndOfFile where they end
            reader = StreamReader(_Window(f, 8, pos), validate_crcs=True, skip_magic=True)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas[rec.schema_id])
                    out.topics[rec.topic] = (schemas[rec.schema_id],
                                             rec.metadata.get('offered_qos_profiles', ''))
                elif isinstance(rec, Message):
                    topic, type_name = channels[rec.channel_id]
                    out.messages.append(BagMessage(topic, type_name, rec.log_time,
                                                   ts.deserialize_cdr(rec.data, type_name)))
        except EndOfFile:
            pass
        except (CRCValidationError, McapError, KeyError, ValueError, struct.error) as exc:
            out.error = f'{type(exc).__name__}: {exc}'
    return out


def _qos_from_yaml(text: str):
    """:class:`~vla_biped.ros.qos.QosProfile` of an offered_qos_profiles YAML (v8 or v9)."""
    import yaml

    from vla_biped.ros import RosRuntimeError
    from vla_biped.ros.qos import QosProfile

    try:
        q = (yaml.safe_load(text) or [{}])[0]
        names = {'history': {1: 'keep_last', 2: 'keep_all'},
                 'reliability': {1: 'reliable', 2: 'best_effort'},
                 'durability': {1: 'transient_local', 2: 'volatile'}}  # v8 integers
        history, reliability, durability = (names[k].get(q.get(k), q.get(k)) for k in names)
        return QosProfile(depth=int(q.get('depth', 10)), history=history or 'keep_last',
                          reliability=reliability or 'reliable',
                          durability=durability or 'volatile')
    except (yaml.YAMLError, AttributeError, IndexError, KeyError, TypeError, ValueError,
            RosRuntimeError):  # unreadable: the default profile
        return QosProfile()


def recover_bag(src, dst, **recorder_kwargs) -> TruncatedRead:
    """Write what :func:`read_truncated_mcap` finds in ``src`` (an unfinished bag or MCAP
    file) into a new, finished bag ``dst`` (as ``ros2 bag reindex`` would make it usable)."""
    tr = read_truncated_mcap(src)
    if not tr.topics:
        raise RecorderError(f'{src}: no topic could be recovered')
    topics = {name: (typ, _qos_from_yaml(q)) for name, (typ, q) in tr.topics.items()}
    custom = dict(recorder_kwargs.pop('custom_data', None) or {})
    custom.setdefault('vla_biped.recovered_from', str(src))
    with BagRecorder(dst, topics, custom_data=custom, **recorder_kwargs) as rec:
        for m in tr.messages:
            rec.write(m.topic, m.msg, m.log_time_ns)
    return tr


__all__ = ['BagRecorder', 'BagMessage', 'TruncatedRead', 'read_bag', 'bag_metadata',
           'read_truncated_mcap', 'recover_bag']
