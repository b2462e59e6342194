"""Shared fixtures."""

import pytest


@pytest.fixture(params=['numpy', 'compiled', 'compiled-blas'])
def recursion_path(request, monkeypatch):
    """Run a core test on the numpy recursion and on both compiled loops (numba; skipped without it).

    ``compiled-blas`` sends even a small game through the loop for larger
    games (BLAS products, fused passes).
    """
    if request.param != 'numpy':
        pytest.importorskip('numba')
    if request.param == 'compiled-blas':
        from lqgame_ros.core import _jit
        monkeypatch.setattr(_jit, 'MAX_SIZE', 0)
    monkeypatch.setenv('LQGAME_ROS_JIT', '0' if request.param == 'numpy' else 'always')
    return request.param
