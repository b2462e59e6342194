"""``python -m lqgame_ros.benchmarks`` (``make bench``): every section, or ``--only`` some."""

from .report import main

raise SystemExit(main())
