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

from .layout import MAGIC, BagError, message_definition  # noqa: F401
from .reader import RECORD_HINT, BagMessage, BagReader, open_bag  # noqa: F401
from .writer import BagWriter

__all__ = ['BagError', 'BagMessage', 'BagReader', 'BagWriter', 'message_definition', 'open_bag']
