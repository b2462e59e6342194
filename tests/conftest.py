"""
Shared fixtures of the test suite.

Markers (registered in setup.cfg, ``--strict-markers``):

* ``ros``: the test starts ROS processes (nodes, ``rclpy.init``, a launched
  run). ``pytest -m "not ros"`` (``make test-fast``) runs the rest alone.
* ``slow``: takes more than a few seconds even on an idle machine.

Constants and helpers are plain names in runtime_helpers.py (``from runtime_helpers import
PAPER, rel_close``); only fixtures live here.
"""

import pytest

from runtime_helpers import stop_processes, warm_compiled_kernels


@pytest.fixture
def processes():
    """
    Return a list to append the ``Popen`` objects a test starts.

    All stopped and reaped afterwards.
    """
    procs = []
    yield procs
    stop_processes(procs)


# --------------------------------------------------------------------------- the core's paths

@pytest.fixture
def compiled_kernels():
    """Have numba's kernels compiled, or loaded from its cache, in this process (once)."""
    warm_compiled_kernels()


@pytest.fixture(params=['numpy', 'compiled', 'compiled-blas'])
def recursion_path(request, monkeypatch):
    """
    Run a core test on the numpy recursion and on both compiled loops (numba; skipped without it).

    ``compiled-blas`` sends even a small game through the loop for larger
    games (BLAS products, fused passes).
    """
    if request.param != 'numpy':
        pytest.importorskip('numba')
        warm_compiled_kernels()
    if request.param == 'compiled-blas':
        from lqgame_ros.core import _jit
        monkeypatch.setattr(_jit, 'MAX_SIZE', 0)
    monkeypatch.setenv('LQGAME_ROS_JIT', '0' if request.param == 'numpy' else 'always')
    return request.param
