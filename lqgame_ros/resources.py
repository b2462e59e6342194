"""
Where installed files are: the shipped games and ROS message definitions.

A checkout, a pip install and a colcon install keep the same files in
different places. Every lookup goes through :func:`share_dirs`, in this
order:

1. the checkout this package was imported from (``<checkout>/config``);
2. ``<prefix>/share/<package>`` for the prefix the package's own Python
   module is installed in (a colcon install space, a venv, ``/opt/ros``),
   then for each ``AMENT_PREFIX_PATH`` entry (a sourced workspace first) and
   for ``sys.prefix`` (pip, venv).

Paths given inside a ROS parameters file are found relative to the working
directory or, failing that, to the file's own directory
(:func:`resolve_param_path`).

This module imports nothing heavier than the standard library.
"""

import importlib.util
import os
import sys
from pathlib import Path

__all__ = ['PACKAGE', 'prefixes', 'share_dirs', 'config_dirs', 'config_path', 'shipped_games',
           'params_files', 'resolve_param_path']

PACKAGE = 'lqgame_ros'
_HERE = Path(__file__).resolve().parent
_CHECKOUT = _HERE.parent


def _install_prefix(module_dir):
    """``<prefix>`` of ``<prefix>/lib/pythonX.Y/site-packages/<package>``, or ``None``."""
    parts = module_dir.parents
    if (len(parts) > 3 and parts[0].name in ('site-packages', 'dist-packages')
            and parts[1].name.startswith('python') and parts[2].name in ('lib', 'lib64')):
        return parts[3]
    return None


def _module_prefix(package):
    """Return the install prefix of the importable package ``package`` (found, not imported)."""
    if package == PACKAGE:
        return _install_prefix(_HERE)
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return _install_prefix(Path(next(iter(spec.submodule_search_locations))).resolve())


def prefixes(package=None):
    """
    Install prefixes to search, without repeats.

    Parameters
    ----------
    package : str, optional
        If given, the prefix its Python module is installed in comes first.

    Returns
    -------
    list of pathlib.Path
        That prefix, then each ``AMENT_PREFIX_PATH`` entry, then ``sys.prefix``.

    """
    out = []
    own = _module_prefix(package) if package else None
    for p in [own, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep), sys.prefix]:
        if p and Path(p) not in out:
            out.append(Path(p))
    return out


def share_dirs(package=PACKAGE):
    """
    Existing ``<prefix>/share/<package>`` directories, in search order.

    Parameters
    ----------
    package : str, optional
        The ROS package name (``'sensor_msgs'`` for message definitions).

    Returns
    -------
    list of pathlib.Path

    """
    return [d for d in (p / 'share' / package for p in prefixes(package)) if d.is_dir()]


def config_dirs():
    """
    Directories holding the shipped games, checkout first.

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
    """
    Return the path of a shipped file (``'paper_example.yaml'``), or ``None`` if none is installed.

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
    """
    Names (without ``.yaml``) of the games shipped with the package, sorted.

    Returns
    -------
    list of str

    """
    names = set()
    for d in config_dirs():
        names.update(p.stem for p in d.glob('*.yaml') if not p.name.endswith('.params.yaml'))
    return sorted(names)


def params_files(argv=None):
    """
    Return the ``--params-file`` arguments among the ROS arguments of ``argv``.

    Parameters
    ----------
    argv : list of str, optional
        A command line (default ``sys.argv``).

    Returns
    -------
    list of pathlib.Path
        In command-line order (a later file overrides an earlier one).

    """
    argv = sys.argv if argv is None else argv
    out = []
    for k, arg in enumerate(argv):
        if arg == '--params-file' and k + 1 < len(argv):
            out.append(Path(argv[k + 1]))
        elif arg.startswith('--params-file='):
            out.append(Path(arg.split('=', 1)[1]))
    return out


def resolve_param_path(value, argv=None):
    """
    Return the file a path parameter names: relative to the working directory or a params file.

    A node reads ``game_file`` without knowing whether it came from ``-p``
    (relative to the working directory) or from a parameters file (written
    relative to that file). A relative path that does not exist in the
    working directory but beside one of the ``--params-file`` files of
    ``argv`` resolves there (the last such file first); anything else comes
    back unchanged, so that the error names what was given.

    Parameters
    ----------
    value : str or os.PathLike
        The parameter's value (``''`` for none).
    argv : list of str, optional
        The node's command line (default ``sys.argv``).

    Returns
    -------
    str

    """
    text = os.fspath(value)
    if not text or os.path.isabs(text) or os.path.exists(text):
        return text
    for params in reversed(params_files(argv)):
        candidate = params.parent / text
        if candidate.exists():
            return str(candidate)
    return text
