"""
Read a rosbag2-layout MCAP recording, also one cut or unfinished: :class:`BagReader`.

The reader reads files sequentially and never needs the summary: a file that
was cut anywhere reads up to its last complete record.
"""

import io
from dataclasses import dataclass, field
from functools import cached_property, partial
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, Iterator, Optional

from mcap.opcode import Opcode
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from .layout import MAGIC, RECORD_HEAD, BagError

__all__ = ['BagMessage', 'BagReader', 'RECORD_HINT', 'open_bag']

RECORD_HINT = '`lqgame run GAME --stages S --record DIR`'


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
                    head = file.read(RECORD_HEAD.size)
                    if len(head) < RECORD_HEAD.size:
                        return end, False
                    opcode, length = RECORD_HEAD.unpack(head)
                    if end + RECORD_HEAD.size + length > size:
                        return end, False
                    end += RECORD_HEAD.size + length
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
