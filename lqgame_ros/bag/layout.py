"""
What a rosbag2-layout MCAP recording holds: MCAP framing, message definitions, offered QoS.

The one error of reading and writing recordings (:class:`BagError`), the
MCAP magic and record head the reader frames a file with, a type's full
``ros2msg`` definition and type hash as rosbag2 stores them, and an offered
QoS profile as rosbag2 records it.
"""

import json
import re
import struct
from pathlib import Path
from typing import Any, Dict, Mapping, Optional

from .. import resources

__all__ = ['BagError', 'MAGIC', 'RECORD_HEAD', 'MSG_TYPE_NAME', 'message_definition',
           'type_description_hash', 'qos_profile']

MAGIC = b'\x89MCAP0\r\n'
# the head of every MCAP record: opcode and length
RECORD_HEAD = struct.Struct('<BQ')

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
MSG_TYPE_NAME = re.compile(rf'{_NAME}/msg/{_NAME}')


class BagError(ValueError):
    """A recording cannot be written or read; the message says why."""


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


def type_description_hash(msgtype: str) -> str:
    """
    Return the RIHS01 type description hash from the installed ``.json``, or ``''``.

    Parameters
    ----------
    msgtype : str
        Type name such as ``"sensor_msgs/msg/JointState"``.

    Returns
    -------
    str
        ``RIHS01_...``, as rosbag2 records it beside a topic; ``''`` when no
        ``.json`` type description is installed.

    """
    path = _interface_file(msgtype, '.json')
    if path is None:
        return ''
    hashes = json.loads(path.read_text(encoding='utf-8')).get('type_hashes', [])
    return next((h['hash_string'] for h in hashes if h.get('type_name') == msgtype), '')


def qos_profile(qos: Optional[Mapping[str, Any]]) -> Dict[str, Any]:
    """
    Return the full offered QoS profile of a topic, as rosbag2 records it.

    Parameters
    ----------
    qos : mapping, optional
        ``history``, ``depth``, ``reliability`` and ``durability``; missing
        keys take rclpy's defaults (keep_last 10, reliable, volatile).

    Returns
    -------
    dict
        Those four and the durations rosbag2 records (infinite), liveliness
        automatic.

    Raises
    ------
    BagError
        For an unknown key or value, naming it.

    """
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
