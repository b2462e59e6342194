"""
Write a rosbag2-layout MCAP recording as it streams: :class:`BagWriter`.

Memory holds at most one unfinished chunk, and every finished chunk is
handed to the OS at once, followed by a provisional MCAP footer; the
recording's ``metadata.yaml`` is rewritten after every chunk and counts
exactly the messages on disk.
"""

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional

import yaml
from mcap.opcode import Opcode
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from .. import __version__
from .layout import (MAGIC, MSG_TYPE_NAME, BagError, message_definition, qos_profile,
                     type_description_hash)

__all__ = ['BagWriter']

# Footer without summary followed by the closing magic: what makes a partly
# written file a complete MCAP (readers then scan the data section).
_PROVISIONAL_END = struct.pack('<BQQQI', Opcode.FOOTER, 20, 0, 0, 0) + MAGIC

_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}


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
        if not MSG_TYPE_NAME.fullmatch(msgtype):
            raise BagError(
                f'{topic}: {msgtype!r} is not a message type like "std_msgs/msg/String"')
        profile = qos_profile(qos)
        if msgtype not in self._schema_ids:
            definition = message_definition(msgtype)
            self._schema_ids[msgtype] = self._writer.register_schema(
                name=msgtype, encoding='ros2msg', data=definition.encode())
            self._sync()
        type_hash = type_description_hash(msgtype)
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
