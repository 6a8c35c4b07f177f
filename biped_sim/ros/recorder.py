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

Why the MCAP file is written by the ``mcap`` library under ``rosbags.rosbag2.Writer``
-------------------------------------------------------------------------------------
``rosbags.rosbag2.Writer`` is used for the bag itself (connections, message definitions
and hashes, QoS serialization, counts, ``metadata.yaml``), but its own MCAP storage
(rosbags 0.11.9 ``McapWriter``) does not suit a recorder that must survive ``kill -9``:
it closes a chunk only past a fixed 1 MiB (not configurable), writes it through a Python
buffer without flushing, and stores chunks without CRCs.  So the writer is given a storage
backend of this module (``rosbags``' own storage protocol: ``add_msgtype``,
``add_connection``, ``write``, ``close``, ``abort``) built on ``mcap.writer.Writer``, which
takes a ``chunk_size``, compresses per chunk (zstd, lz4 or none), writes a CRC of every
chunk, and whose ``flush()`` ends the chunk in progress.  After each message the file
object is flushed, so every chunk that the MCAP writer has completed is in the operating
system's hands: a SIGKILL loses at most the chunk in progress, i.e. ``chunk_size`` bytes,
or ``flush_interval_ns`` of simulated time if that is set.  The schemas and channels
are in the first chunk, so a file killed before its first chunk was completed holds no
message.  ``metadata.yaml`` is written at close only (like rosbag2); a killed bag has
none: :func:`read_truncated_mcap` reads its MCAP file directly, and :func:`recover_bag`
copies what survived into a finished bag.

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
from typing import Any, Dict, Iterator, List, Mapping, NamedTuple, Optional, Tuple, Union

from biped_sim.ros import RecorderError
from biped_sim.ros import messages as _messages
from biped_sim.ros.qos import CLOCK_QOS, QosLike, qos_profile, to_rosbags

MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_FOOTER = 0x02
_OP_CHUNK = 0x06
_COMPRESSIONS = ('zstd', 'lz4', 'none')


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
    """rosbags ``StorageWriter`` protocol on ``mcap.writer.Writer`` (see module doc)."""

    def __init__(self, path: Path, compression, *, chunk_size: int, chunk_compression: str):
        from mcap.writer import CompressionType, Writer as McapWriter

        _ = compression  # rosbag2-level compression stays 'none'; chunks compress below
        self.path = path / f'{path.name}_0.mcap'
        self._file = self.path.open('xb')
        ctype = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                 'none': CompressionType.NONE}[chunk_compression]
        self._mcap = McapWriter(self._file, chunk_size=chunk_size, compression=ctype,
                                enable_crcs=True)
        self._mcap.start(profile='ros2',
                         library=f'vla_biped rosbags-{_version("rosbags")} '
                                 f'mcap-python-{_version("mcap")}')
        self._file.flush()
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[int, int] = {}
        self._sequence: Dict[int, int] = {}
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
        self._channels[connection.id] = cid
        self._sequence[connection.id] = 0

    def write(self, connection, timestamp: int, data):
        self._sequence[connection.id] += 1
        self._mcap.add_message(channel_id=self._channels[connection.id], log_time=timestamp,
                               data=bytes(data), publish_time=timestamp,
                               sequence=self._sequence[connection.id] & 0xFFFFFFFF)
        self._file.flush()  # a chunk the writer just completed goes to the OS now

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
    :class:`~biped_sim.ros.qos.QosProfile`; a bare type name means depth 10).  Every topic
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
            for key, value in (custom_data or {}).items():
                writer.set_custom_data(str(key), str(value))
            writer.open()
        except (WriterError, OSError) as exc:
            raise RecorderError(f'cannot create bag {self.path}: {exc}') from exc
        self._writer = writer
        self._connections = {}
        for name, (type_name, qos) in self.topics.items():
            self._connections[name] = writer.add_connection(
                name, type_name, typestore=self._typestore,
                offered_qos_profiles=[to_rosbags(qos)])
        self._counts = {name: 0 for name in self.topics}
        self._last_flush_ns: Optional[int] = None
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
        return dict(self._counts)

    @property
    def mcap_path(self) -> Path:
        return self._writer.storage.path if self._writer.storage else \
            self.path / f'{self.path.name}_0.mcap'

    # -- writing ----------------------------------------------------------------------
    def _serialize(self, topic, type_name, msg):
        if isinstance(msg, (bytes, bytearray, memoryview)):
            return bytes(msg)
        got = getattr(msg, '__msgtype__', None)
        if got is not None:
            if got != type_name:
                raise RecorderError(f'topic {topic} records {type_name}, got a {got} message')
            return self._typestore.serialize_cdr(msg, type_name)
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
        if topic not in self.topics:
            raise RecorderError(f'topic {topic} is not recorded in {self.path} '
                                f'(recorded: {sorted(self.topics)})')
        if isinstance(log_time_ns, bool) or not isinstance(log_time_ns, int) or log_time_ns < 0:
            raise RecorderError(f'log time must be a non-negative int of ns, got {log_time_ns!r}')
        data = self._serialize(topic, self.topics[topic][0], msg)
        self._in_write = True
        try:
            self._writer.write(self._connections[topic], log_time_ns, data)
            self._counts[topic] += 1
            if self.flush_interval_ns is not None:
                if self._last_flush_ns is None:
                    self._last_flush_ns = log_time_ns
                elif log_time_ns - self._last_flush_ns >= self.flush_interval_ns:
                    self._writer.storage.flush()
                    self._last_flush_ns = log_time_ns
        finally:
            self._in_write = False
        if self._pending_signal is not None:
            signum, self._pending_signal = self._pending_signal, None
            self._close_and_redeliver(signum, None)

    def flush(self):
        """End the chunk in progress: everything written so far survives a kill."""
        if not self._closed:
            self._writer.storage.flush()

    # -- taps ---------------------------------------------------------------------------
    def attach(self, context):
        """Record the topics of this bag from an :class:`~biped_sim.ros.runtime.EmbeddedContext`
        (each message at the sim time of its publication)."""
        for name, (type_name, _) in self.topics.items():
            have = context.topic_list().get(name)
            if have is not None and have != type_name:
                raise RecorderError(f'topic {name} is {have} in the context, {type_name} here')

        def tap(topic, type_name, msg, t_ns):
            if type_name != self.topics[topic][0]:
                raise RecorderError(f'topic {topic} carries {type_name}; the bag records '
                                    f'{self.topics[topic][0]}')
            self.write(topic, msg, t_ns)

        handle = context.add_tap(tap, topics=self.topics.keys())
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
            self._writer.close()
        except Exception as exc:  # keep what was written; report the failure
            try:
                self._writer.abort()
            finally:
                raise RecorderError(f'closing bag {self.path} failed: {exc}') from exc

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
    """:class:`~biped_sim.ros.qos.QosProfile` of an offered_qos_profiles YAML (v8 or v9)."""
    import yaml

    from biped_sim.ros import RosRuntimeError
    from biped_sim.ros.qos import QosProfile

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
