"""Where installed files are: the shipped games and ROS message definitions.

A checkout, a pip install and a colcon install keep the same files in
different places. Every lookup goes through :func:`share_dirs`, in this
order:

1. the checkout this package was imported from (``<checkout>/config``);
2. ``<prefix>/share/lqgame_ros`` for ``sys.prefix`` (pip, venv) and for each
   ``AMENT_PREFIX_PATH`` entry (a sourced colcon workspace or ``/opt/ros``).

This module imports nothing heavier than the standard library.
"""

import os
import sys
from pathlib import Path

__all__ = ['PACKAGE', 'prefixes', 'share_dirs', 'config_dirs', 'config_path', 'shipped_games']

PACKAGE = 'lqgame_ros'
_CHECKOUT = Path(__file__).resolve().parent.parent


def prefixes():
    """Install prefixes to search: ``sys.prefix``, then each ``AMENT_PREFIX_PATH`` entry (no repeats).

    Returns
    -------
    list of pathlib.Path
    """
    out = []
    for p in [sys.prefix, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)]:
        if p and Path(p) not in out:
            out.append(Path(p))
    return out


def share_dirs(package=PACKAGE):
    """Existing ``<prefix>/share/<package>`` directories, in search order.

    Parameters
    ----------
    package : str, optional
        The ROS package name (``'sensor_msgs'`` for message definitions).

    Returns
    -------
    list of pathlib.Path
    """
    return [d for d in (p / 'share' / package for p in prefixes()) if d.is_dir()]


def config_dirs():
    """Directories holding the shipped games, checkout first.

    Returns
    -------
    list of pathlib.Path
    """
    dirs = []
    if (_CHECKOUT / 'config').is_dir() and (_CHECKOUT / 'package.xml').is_file():
        dirs.append(_CHECKOUT / 'config')
    dirs += [d / 'config' for d in share_dirs() if (d / 'config').is_dir()]
    return dirs


def config_path(name):
    """The path of a shipped file (``'paper_example.yaml'``), or ``None`` if none is installed.

    Parameters
    ----------
    name : str
        A file name inside the package's ``config`` directory.

    Returns
    -------
    pathlib.Path or None
    """
    for d in config_dirs():
        path = d / name
        if path.is_file():
            return path
    return None


def shipped_games():
    """Names (without ``.yaml``) of the games shipped with the package, sorted.

    Returns
    -------
    list of str
    """
    names = set()
    for d in config_dirs():
        names.update(p.stem for p in d.glob('*.yaml') if not p.name.endswith('.params.yaml'))
    return sorted(names)
