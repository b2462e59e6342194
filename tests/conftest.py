"""Shared fixtures."""

import pytest


@pytest.fixture(params=['numpy', 'compiled'])
def recursion_path(request, monkeypatch):
    """Run a core test on the numpy recursion and on the compiled one (numba; skipped without it)."""
    if request.param == 'compiled':
        pytest.importorskip('numba')
    monkeypatch.setenv('LQGAME_ROS_JIT', '0' if request.param == 'numpy' else 'always')
    return request.param
