"""
Rosbag2-layout MCAP recordings, written and read without ROS.

A recording is a directory holding ``<name>_0.mcap`` (profile ``ros2``,
``ros2msg`` schemas, CDR messages, ``offered_qos_profiles`` channel metadata)
and a rosbag2 (Jazzy, version 9) ``metadata.yaml``, laid out as rosbag2 writes
them, so that the independent ``rosbags`` library opens the directory or the file.

The writer streams: memory holds at most one unfinished chunk, and every
finished chunk is handed to the OS at once, followed by a provisional MCAP
footer. A recording whose process is killed therefore stays a valid, if
unindexed, MCAP file holding every finished chunk, and its ``metadata.yaml``
(rewritten after every chunk) counts exactly those messages.

The reader reads files sequentially and never needs the summary: a file that
was cut anywhere reads up to its last complete record.
"""

import io
import json
import os
import re
import struct
from dataclasses import dataclass, field
from functools import cached_property, partial
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, Iterator, List, Mapping, Optional

import yaml
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from . import __version__, resources

__all__ = ['BagError', 'BagMessage', 'BagReader', 'BagWriter', 'message_definition', 'open_bag']

MAGIC = b'\x89MCAP0\r\n'
# Footer without summary followed by the closing magic: what makes a partly
# written file a complete MCAP (readers then scan the data section).
_PROVISIONAL_END = struct.pack('<BQQQI', Opcode.FOOTER, 20, 0, 0, 0) + MAGIC
_RECORD_HEAD = struct.Struct('<BQ')

_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}

# rmw's RMW_DURATION_INFINITE, which rosbag2 records for unset QoS durations.
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_QOS_CHOICES = {
    'history': ('keep_last', 'keep_all'),
    'reliability': ('reliable', 'best_effort'),
    'durability': ('volatile', 'transient_local'),
}
_DEFAULT_QOS = {'history': 'keep_last', 'depth': 10, 'reliability': 'reliable',
                'durability': 'volatile'}

_PRIMITIVES = frozenset(
    'bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 '
    'string wstring'.split())
# Field types of a .msg text, as rosbag2's local message definition source finds them.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_NAME = r'[A-Za-z][A-Za-z0-9_]*'
_TYPE_NAME = re.compile(rf'({_NAME})/(?:({_NAME})/)?({_NAME})')
_MSG_TYPE_NAME = re.compile(rf'{_NAME}/msg/{_NAME}')


class BagError(ValueError):
    """A recording cannot be written or read; the message says why."""


# --------------------------------------------------------------------------- definitions

def _interface_file(msgtype: str, suffix: str) -> Optional[Path]:
    match = _TYPE_NAME.fullmatch(msgtype)
    if match is None:
        raise BagError(f'{msgtype!r}: not a message type name like "std_msgs/msg/String"')
    package, namespace, name = match.groups()
    for share in resources.share_dirs(package):
        path = share / (namespace or 'msg') / (name + suffix)
        if path.is_file():
            return path
    return None


def message_definition(msgtype: str) -> str:
    """
    Return the full ``ros2msg`` definition of a message type, as rosbag2 stores it.

    Parameters
    ----------
    msgtype : str
        Type name such as ``"sensor_msgs/msg/JointState"``.

    Returns
    -------
    str
        The type's ``.msg`` text followed, depth first and in sorted order, by
        each nested type's text under a line of 80 ``=`` and ``MSG: pkg/Type``.

    Raises
    ------
    BagError
        If a ``.msg`` file is not installed under ``sys.prefix/share`` (or an
        ``AMENT_PREFIX_PATH`` entry).

    """
    seen = set()

    def expand(name: str) -> str:
        path = _interface_file(name, '.msg')
        if path is None:
            searched = ', '.join(str(p / 'share') for p in resources.prefixes())
            raise BagError(f'{name}: no .msg file under {searched}; install the ROS interface '
                           'package '
                           f'{name.split("/", 1)[0]} '
                           '(or source its setup.bash: AMENT_PREFIX_PATH)')
        text = path.read_text(encoding='utf-8')
        package = name.split('/', 1)[0]
        deps = sorted({t if '/' in t else f'{package}/{t}'
                       for t in _FIELD_TYPE.findall(text) if t not in _PRIMITIVES})
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                text += f'\n{"=" * 80}\nMSG: {dep}\n' + expand(dep)
        return text

    return expand(msgtype)


def _type_hash(msgtype: str) -> str:
    """RIHS01 type description hash from the installed ``.json``, or ``''``."""
    path = _interface_file(msgtype, '.json')
    if path is None:
        return ''
    hashes = json.loads(path.read_text(encoding='utf-8')).get('type_hashes', [])
    return next((h['hash_string'] for h in hashes if h.get('type_name') == msgtype), '')


def _qos_profile(qos: Optional[Mapping[str, Any]]) -> Dict[str, Any]:
    settings = {**_DEFAULT_QOS, **(qos or {})}
    if unknown := set(settings) - set(_DEFAULT_QOS):
        raise BagError(f'qos: unknown keys {sorted(unknown)}; known: {sorted(_DEFAULT_QOS)}')
    for key, choices in _QOS_CHOICES.items():
        if settings[key] not in choices:
            raise BagError(f'qos.{key}: {settings[key]!r} is not one of {list(choices)}')
    depth = settings['depth']
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise BagError(f'qos.depth: {depth!r} is not a non-negative integer')
    return {
        'history': settings['history'],
        'depth': depth,
        'reliability': settings['reliability'],
        'durability': settings['durability'],
        'deadline': dict(_INFINITE),
        'lifespan': dict(_INFINITE),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(_INFINITE),
        'avoid_ros_namespace_conventions': False,
    }


# --------------------------------------------------------------------------- writer

class _EndMarkedFile:
    """
    Output stream for the mcap Writer that keeps the file a valid MCAP between writes.

    The Writer writes whole records only (the header, each finished chunk and
    its message index, metadata records). Each write goes to the OS at once,
    followed by ``_PROVISIONAL_END``, which the next write overwrites.
    """

    def __init__(self, path: Path):
        self._file = open(path, 'xb')
        self._end = 0
        self.provisional = True

    def write(self, data: bytes) -> int:
        if data:
            self._file.seek(self._end)
            self._file.write(bytes(data) + _PROVISIONAL_END if self.provisional else data)
            self._file.flush()
            self._end += len(data)
        return len(data)

    def tell(self) -> int:
        return self._end

    def flush(self) -> None:
        """Nothing to do: every write is flushed already."""

    def close(self) -> None:
        if not self._file.closed:
            if not self.provisional:
                self._file.truncate(self._end)
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


@dataclass
class _Topic:
    channel_id: int
    msgtype: str
    qos: Dict[str, Any]
    type_hash: str
    count: int = 0


class BagWriter:
    """
    Write a rosbag2-layout MCAP recording of already serialized (CDR) messages.

    Parameters
    ----------
    directory : str or os.PathLike
        The recording directory; created, and must not exist or be empty.
        The MCAP file is ``<directory>/<basename>_0.mcap``.
    chunk_size : int
        Uncompressed chunk size in bytes: the most the writer buffers, and the
        most a killed process loses.
    compression : {'zstd', 'lz4', 'none'}
        Chunk compression.

    Raises
    ------
    BagError
        If the directory exists and is not empty, or an argument is invalid.

    Notes
    -----
    Use as a context manager, or call :meth:`close` in a ``finally``. Log
    times must not decrease: readers sort on them, and a killed recording
    (which has no index) is only readable by ``rosbags`` in log-time order.

    """

    def __init__(self, directory, *, chunk_size: int = 256 * 1024, compression: str = 'zstd'):
        if compression not in _COMPRESSION:
            raise BagError(f'compression: {compression!r} is not one of {list(_COMPRESSION)}')
        if chunk_size <= 0:
            raise BagError(f'chunk_size: {chunk_size!r} must be positive')
        self.path = Path(directory)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f'{self.path}: already exists and is not an empty directory; '
                           'choose a new directory or empty this one')
        # what this writer creates, and only that, is removed by discard()
        self._created = [p for p in (self.path, *self.path.parents) if not p.exists()]
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_path = self.path / f'{self.path.resolve().name}_0.mcap'
        self._topics: Dict[str, _Topic] = {}
        self._schema_ids: Dict[str, int] = {}
        self._durable_topics: List[str] = []
        self._first_ns = self._last_ns = None
        # something worth keeping was written: a topic or a metadata record
        self._kept = False
        self._closed = False
        self._stream = None
        try:
            self._stream = _EndMarkedFile(self.mcap_path)
            self._writer = Writer(self._stream, chunk_size=chunk_size,
                                  compression=_COMPRESSION[compression])
            self._writer.start(profile='ros2',
                               library=f'lqgame_ros/{__version__} ({LIBRARY_IDENTIFIER})')
            self._synced_end = self._stream.tell()
            self._write_info(self._info(durable_only=True))
        except BaseException:
            self.discard()
            raise

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'{self.path}: the recording is closed')

    def add_topic(self, topic: str, msgtype: str,
                  qos: Optional[Mapping[str, Any]] = None) -> int:
        """
        Register a topic, its message type's schema and its offered QoS.

        Parameters
        ----------
        topic : str
            Topic name, e.g. ``"/lqgame/state"``.
        msgtype : str
            Message type, e.g. ``"sensor_msgs/msg/JointState"``.
        qos : mapping, optional
            ``reliability`` ('reliable' or 'best_effort'), ``durability``
            ('volatile' or 'transient_local'), ``depth`` and ``history``
            ('keep_last' or 'keep_all'); missing keys take rclpy's defaults
            (keep_last 10, reliable, volatile).

        Returns
        -------
        int
            The MCAP channel id. Adding a topic again with the same type
            returns its channel id.

        Raises
        ------
        BagError
            If the topic exists with another type, the type's definition is
            not installed, or ``qos`` is invalid.

        """
        self._check_open()
        if topic in self._topics:
            if self._topics[topic].msgtype != msgtype:
                raise BagError(f'{topic}: already added with type {self._topics[topic].msgtype}')
            return self._topics[topic].channel_id
        if not _MSG_TYPE_NAME.fullmatch(msgtype):
            raise BagError(
                f'{topic}: {msgtype!r} is not a message type like "std_msgs/msg/String"')
        profile = _qos_profile(qos)
        if msgtype not in self._schema_ids:
            definition = message_definition(msgtype)
            self._schema_ids[msgtype] = self._writer.register_schema(
                name=msgtype, encoding='ros2msg', data=definition.encode())
            self._sync()
        type_hash = _type_hash(msgtype)
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schema_ids[msgtype],
            metadata={'offered_qos_profiles': _dump_yaml([profile]),
                      'topic_type_hash': type_hash})
        self._topics[topic] = _Topic(channel_id, msgtype, profile, type_hash)
        self._kept = True
        self._sync()
        return channel_id

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """
        Append one serialized message.

        Parameters
        ----------
        topic : str
            A topic registered with :meth:`add_topic`.
        data : bytes
            The CDR-serialized message, stored as is.
        log_time_ns : int
            Receive time in nanoseconds; must not be less than the previous one.
        publish_time_ns : int, optional
            Publish time in nanoseconds; defaults to ``log_time_ns``.

        Raises
        ------
        BagError
            If the topic is unknown, the log time decreases, or the writer is closed.

        """
        self._check_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f'{topic}: not added; call add_topic first')
        if self._last_ns is not None and log_time_ns < self._last_ns:
            raise BagError(f'{topic}: log time {log_time_ns} ns is before the previous '
                           f'message ({self._last_ns} ns); log times must not decrease')
        self._writer.add_message(
            channel_id=entry.channel_id, log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns)
        entry.count += 1
        if self._first_ns is None:
            self._first_ns = log_time_ns
        self._last_ns = log_time_ns
        self._sync()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """
        Write an MCAP metadata record (e.g. the game YAML, the players' horizons).

        Parameters
        ----------
        name : str
            Record name.
        data : mapping of str to str
            Record content.

        Raises
        ------
        TypeError
            If a key or value is not a string.

        """
        self._check_open()
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise TypeError(f'metadata {name!r}: keys and values must be strings')
        self.flush()
        self._writer.add_metadata(name, dict(data))
        self._kept = True
        self._synced_end = self._stream.tell()

    def flush(self) -> None:
        """Write the unfinished chunk, if it holds messages, and update ``metadata.yaml``."""
        self._check_open()
        self._writer.flush()
        self._sync()

    def close(self) -> None:
        """
        Finish the MCAP file (index, summary, footer) and write the final ``metadata.yaml``.

        A writer closed before any topic or metadata record was added holds
        nothing: it is discarded instead (see :meth:`discard`), so that the
        directory can be used again. Idempotent, so safe to call from a
        ``finally`` or a signal handler's shutdown path.
        """
        if self._closed:
            return
        if not self._kept:
            self.discard()
            return
        self._closed = True
        try:
            info = self._info(durable_only=False)
            self._writer.add_metadata('rosbag2', {
                'serialized_metadata': _dump_yaml(info['rosbag2_bagfile_information'])})
            self._stream.provisional = False
            self._writer.finish()
        finally:
            self._stream.close()
        self._write_info(info)

    def discard(self) -> None:
        """
        Close without finishing and remove what this writer created.

        That is its MCAP file, its ``metadata.yaml`` and the directories it
        made (a directory that existed stays).

        For a recording that failed to start: nothing is left that would
        block writing to the same directory again. Idempotent.
        """
        self._closed = True
        if self._stream is not None:
            self._stream.close()
        for path in (self.mcap_path, self.path / 'metadata.yaml', self.path / 'metadata.yaml.tmp'):
            try:
                path.unlink()
            except FileNotFoundError:
                pass
        for folder in self._created:
            try:
                folder.rmdir()
            except OSError:  # gone already, or holds something else now
                break
        self._created = []

    def _sync(self) -> None:
        """After the mcap Writer wrote a chunk, record what is now on disk."""
        end = self._stream.tell()
        if end != self._synced_end:
            self._synced_end = end
            self._durable_topics = list(self._topics)
            self._write_info(self._info(durable_only=True))

    def _info(self, *, durable_only: bool) -> Dict[str, Any]:
        # Messages are all durable whenever this is called for a provisional file:
        # _sync runs right after a chunk holding every message so far was written.
        names = self._durable_topics if durable_only else list(self._topics)
        topics = [self._topics[name] for name in names]
        count = sum(t.count for t in topics)
        start = self._first_ns if count else 0
        duration = self._last_ns - self._first_ns if count else 0
        file_name = self.mcap_path.name
        return {'rosbag2_bagfile_information': {
            'version': 9,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': name, 'type': t.msgtype,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': [t.qos],
                                    'type_description_hash': t.type_hash},
                 'message_count': t.count}
                for name, t in zip(names, topics)],
            # Chunk compression is internal to the MCAP storage, not rosbag2 compression.
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [file_name],
            'files': [{'path': file_name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': count}],
            'custom_data': {},
            'ros_distro': 'jazzy',
        }}

    def _write_info(self, info: Dict[str, Any]) -> None:
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(_dump_yaml(info), encoding='utf-8')
        os.replace(tmp, self.path / 'metadata.yaml')


def _dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)


# --------------------------------------------------------------------------- reader

@dataclass(frozen=True)
class BagMessage:
    """One recorded message; ``message`` decodes ``data`` on first access."""

    topic: str
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    _decode: Callable[[bytes], Any] = field(repr=False, compare=False)

    @cached_property
    def message(self) -> Any:
        """Decode the data: attribute access, e.g. ``message.header.stamp.sec``."""
        return self._decode(self.data)


class _Prefix(io.RawIOBase):
    """The first ``size`` bytes of a binary file."""

    def __init__(self, file, size: int):
        self._file = file
        self._left = size

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        data = self._file.read(min(len(buffer), self._left))
        buffer[:len(data)] = data
        self._left -= len(data)
        return len(data)


class BagReader:
    """
    Read an MCAP recording sequentially, tolerating a cut or unfinished file.

    Parameters
    ----------
    path : str or os.PathLike
        A recording directory (holding one ``.mcap``) or an ``.mcap`` file.

    Attributes
    ----------
    path : pathlib.Path
        The MCAP file.
    topics : dict of str to str
        Topic name to message type.
    message_counts : dict of str to int
        Topic name to number of readable messages.
    metadata : dict of str to dict
        MCAP metadata records, name to content.
    truncated : bool
        True if the file does not end with a complete data section, summary
        and footer (an unclosed recording, or bytes missing or damaged at the
        end); everything up to the last intact record is still read.

    Raises
    ------
    BagError
        If the path does not exist, a directory holds no (or several)
        ``.mcap`` files, or the file is empty, unreadable or not MCAP.

    """

    def __init__(self, path):
        self.path = _mcap_file(Path(path))
        self._end, complete = self._frame()
        self.truncated = not complete
        self._schemas: Dict[int, Schema] = {}
        self._channels: Dict[int, Channel] = {}
        self._decoders = DecoderFactory()
        self.metadata: Dict[str, Dict[str, str]] = {}
        counts: Dict[int, int] = {}
        for record in self._records():
            if isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            elif isinstance(record, Schema):
                self._schemas[record.id] = record
            elif isinstance(record, Channel):
                self._channels[record.id] = record
            elif isinstance(record, Metadata):
                self.metadata[record.name] = dict(record.metadata)
        self.topics = {c.topic: self._msgtype(c) for c in self._channels.values()}
        self.message_counts = {c.topic: counts.get(c.id, 0) for c in self._channels.values()}

    def _frame(self):
        """Find the end of the last complete top-level record and whether the file is whole."""
        try:
            size = self.path.stat().st_size
            with open(self.path, 'rb') as file:
                magic = file.read(len(MAGIC))
                if not magic:
                    raise BagError(f'{self.path}: the file is empty; the recording never started '
                                   f'(record again with {RECORD_HINT})')
                if magic != MAGIC:
                    if MAGIC.startswith(magic):
                        return 0, False
                    raise BagError(
                        f'{self.path}: not an MCAP file (bad magic bytes); '
                        f'{_not_a_recording(self.path)}')
                end, data_end = len(MAGIC), False
                while True:
                    head = file.read(_RECORD_HEAD.size)
                    if len(head) < _RECORD_HEAD.size:
                        return end, False
                    opcode, length = _RECORD_HEAD.unpack(head)
                    if end + _RECORD_HEAD.size + length > size:
                        return end, False
                    end += _RECORD_HEAD.size + length
                    data_end |= opcode == Opcode.DATA_END
                    if opcode == Opcode.FOOTER:
                        file.seek(end)
                        if file.read(len(MAGIC)) != MAGIC:
                            return end, False
                        return end + len(MAGIC), data_end
                    file.seek(end)
        except OSError as exc:
            raise BagError(f'{self.path}: cannot read: {exc.strerror or exc}') from None

    def _records(self) -> Iterator[Any]:
        """Yield the records of the intact part of the file, chunks broken up."""
        if self._end == 0:
            return
        with open(self.path, 'rb') as file:
            reader = StreamReader(_Prefix(file, self._end), validate_crcs=True)
            try:
                yield from reader.records
            except Exception:  # noqa: BLE001 - the end of the intact bytes, or damage of any kind
                self.truncated = True

    def _msgtype(self, channel: Channel) -> str:
        schema = self._schemas.get(channel.schema_id)
        return schema.name if schema else ''

    def _decode(self, channel: Channel, data: bytes) -> Any:
        schema = self._schemas.get(channel.schema_id)
        try:
            decode = self._decoders.decoder_for(channel.message_encoding, schema)
        except Exception as exc:  # noqa: BLE001 - mcap_ros2 raises several kinds
            raise BagError(f'{channel.topic}: cannot parse the schema: {exc}') from None
        if decode is None:
            raise BagError(f'{channel.topic}: no CDR message encoding and ros2msg schema')
        return decode(data)

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """
        Yield the messages in file order, which for BagWriter files is log-time order.

        Parameters
        ----------
        topics : iterable of str, optional
            Only these topics (names not in the recording are ignored); all by default.

        Yields
        ------
        BagMessage

        """
        wanted = None if topics is None else set(topics)
        for record in self._records():
            if not isinstance(record, Message):
                continue
            channel = self._channels.get(record.channel_id)
            if channel is None or (wanted is not None and channel.topic not in wanted):
                continue
            yield BagMessage(channel.topic, self._msgtype(channel), record.log_time,
                             record.publish_time, record.data, partial(self._decode, channel))


RECORD_HINT = '`lqgame run GAME --stages S --record DIR`'


def _not_a_recording(path: Path) -> str:
    """Say what a recording is and how to make one (the hint of a path that is not one)."""
    if path.suffix.lower() in ('.yaml', '.yml'):
        return f'this looks like a game file, not a recording ({RECORD_HINT} records a run of it)'
    return ('a recording is a directory with metadata.yaml and one .mcap file, '
            f'made by {RECORD_HINT}')


def _mcap_file(path: Path) -> Path:
    if not path.exists():
        raise BagError(f'{path}: no such file or directory; check the path (recordings are made '
                       'by '
                       f'{RECORD_HINT})')
    if not path.is_dir():
        return path
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path}: the directory holds no .mcap file; {_not_a_recording(path)}')
    if len(files) > 1:
        raise BagError(f'{path}: several .mcap files ({", ".join(f.name for f in files)}); '
                       'open one of them')
    return files[0]


def open_bag(path) -> BagReader:
    """
    Open a recording for reading.

    Parameters
    ----------
    path : str or os.PathLike
        A recording directory or a bare ``.mcap`` file.

    Returns
    -------
    BagReader

    Raises
    ------
    BagError
        See :class:`BagReader`.

    """
    return BagReader(path)
