"""``python -m lqgame_ros.cli``: the ``lqgame`` command."""

import sys

from . import main

sys.exit(main())
