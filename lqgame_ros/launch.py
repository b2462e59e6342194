"""
Deprecated alias of :mod:`lqgame_ros.launcher`, kept for one release.

The launcher was renamed because ``launch`` is the name of ROS 2's launch
system (and reads as a folder of launch files). ``import lqgame_ros.launch``
and ``from lqgame_ros.launch.config import RunConfig`` still work, with a
:class:`DeprecationWarning`; use :mod:`lqgame_ros.launcher`.
"""

import sys
import warnings

from . import launcher as _launcher
from .launcher import *  # noqa: F401,F403
from .launcher import __all__  # noqa: F401
from .launcher import config, domain, fastdds, result, supervisor

warnings.warn('lqgame_ros.launch is deprecated: use lqgame_ros.launcher', DeprecationWarning,
              stacklevel=2)

for _module in (config, domain, fastdds, result, supervisor):
    sys.modules[f'{__name__}.{_module.__name__.rsplit(".", 1)[1]}'] = _module
del _module, _launcher
