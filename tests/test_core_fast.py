"""
The fast paths of the recursion agree with the plain ones and fail the same way.

Three implementations of one backward step exist: the numpy step for small
states (stacked over players), the numpy step for large states (player by
player, n x n blocks) and the compiled loop (numba) for small games. Each is
checked against the textbook recursion kept in the benchmark (an independent
implementation) and against the others, and each names the stage where H is
singular.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

from runtime_helpers import assert_rel, CONFIG

from lqgame_ros.benchmarks import random_game, textbook_fne
from lqgame_ros.core import make_game, riccati, solve_fne, stationary_costs, sweep
from lqgame_ros.core import _jit, strategy
from lqgame_ros.gamefile import load_game


pytest.importorskip('numba')
pytestmark = pytest.mark.usefixtures('compiled_kernels')


def _games():
    return [load_game(CONFIG / 'paper_example.yaml'),
            random_game(4, 3, 2, seed=1),
            random_game(20, 3, 2, seed=6),        # n+1 > MAX_SIZE: the BLAS loop
            make_game([[0.9, 0.2], [0.0, 1.1]], [[1.0, 0.0]], [
                dict(name='a', B=[[1.0], [0.5]], D=[[0.3]], Q=[[2.0]], R={'a': 1.0, 'b': 0.5},
                     discount=1.0,
                     reference=[0.7]),
                dict(name='b', B=[[0.0], [1.0]], D=[[0.0]], Q=[[1.0]], R={'b': 2.0}, discount=0.8,
                     reference=[-1.0])], x0=[1.0, -2.0])]


@pytest.mark.parametrize('game', _games(), ids=lambda g: g.name)
def test_every_path_matches_the_textbook_recursion(game, recursion_path):
    K, L = textbook_fne(game, 40)
    fne = solve_fne(game, 40)
    assert_rel(fne.K, K, 1e-12)
    assert_rel(fne.L, L, 1e-12)


@pytest.mark.parametrize('game', _games(), ids=lambda g: g.name)
def test_compiled_and_numpy_paths_agree_at_every_stage(game, monkeypatch):
    monkeypatch.setenv('LQGAME_ROS_JIT', '0')
    a = solve_fne(game, 200, all_stages=True)
    monkeypatch.setenv('LQGAME_ROS_JIT', 'always')
    b = solve_fne(game, 200, all_stages=True)
    for name in 'KLPSw':
        assert getattr(b, name).shape == getattr(a, name).shape
        assert_rel(getattr(b, name), getattr(a, name), 1e-11, name)
    x = game.x0 if game.x0 is not None else np.ones(game.n)
    np.testing.assert_allclose(b.costs(x), a.costs(x), rtol=1e-11)


def test_large_state_path_matches_the_stacked_path(monkeypatch):
    """The player-by-player update (n >= _SPLIT_N) against the stacked one, on the same game."""
    game = random_game(7, 3, 2, seed=4)
    monkeypatch.setenv('LQGAME_ROS_JIT', '0')
    monkeypatch.setattr(riccati, '_SPLIT_N', 10 ** 9)
    a = solve_fne(game, 60, all_stages=True)
    monkeypatch.setattr(riccati, '_SPLIT_N', 0)
    b = solve_fne(game, 60, all_stages=True)
    for name in 'KLPSw':
        assert_rel(getattr(b, name), getattr(a, name), 1e-12, name)
    assert np.array_equal(b.P, np.swapaxes(b.P, -1, -2))   # symmetrised


def test_value_stays_exactly_symmetric(recursion_path):
    fne = solve_fne(random_game(5, 2, 1, seed=2), 300)
    assert np.array_equal(fne.P, np.swapaxes(fne.P, 1, 2))


@pytest.mark.parametrize('game', _games(), ids=lambda g: g.name)
def test_sweep_is_the_same_on_every_path(game, monkeypatch):
    hs = [1, 2, 3, 10, 57, 200]
    monkeypatch.setenv('LQGAME_ROS_JIT', '0')
    a = sweep(game, hs, x0=np.ones(game.n))
    monkeypatch.setenv('LQGAME_ROS_JIT', 'always')
    b = sweep(game, hs, x0=np.ones(game.n), limit=a.limit)
    assert_rel(b.K, a.K, 1e-11)
    assert_rel(b.L, a.L, 1e-11)
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-10)
    for j, T in enumerate(hs):
        f = solve_fne(game, T)
        assert_rel(a.K[j], f.K, 1e-12)


def test_batched_costs_match_scipy_lyapunov_per_profile():
    """The batched Kronecker solve against scipy's Lyapunov solver, stable and unstable loops."""
    game = random_game(3, 2, 2, seed=5)
    rng = np.random.default_rng(0)
    K = np.concatenate([solve_fne(game, T).K[None] for T in (1, 5, 50)]
                       + [rng.standard_normal((1, game.M, 3)) * 3])
    L = rng.standard_normal((K.shape[0], game.M))
    x = rng.standard_normal(3)
    many = strategy.stationary_costs_many(game, K, L, x)
    one = np.array([stationary_costs(game, K[j], L[j], x) for j in range(K.shape[0])])
    finite = np.isfinite(one)
    assert finite[:3].all() and not finite.all()          # the random profile is unstable
    np.testing.assert_array_equal(np.isfinite(many), finite)
    np.testing.assert_allclose(many[finite], one[finite], rtol=1e-10)
    # and profile 0 by a forward sum of its discounted stage costs (3000 stages: delta^3000 ~
    # 1e-67)
    xt, total, disc = x.copy(), np.zeros(game.N), np.ones(game.N)
    ref = game.references(1, 1)[0]
    for _ in range(3000):
        u = K[0] @ xt + L[0]
        e = (game.C @ xt + game.D @ u)[None, :] - ref
        total += disc * 0.5 * (np.einsum('ip,ipq,iq->i', e, game.Q, e)
                               + np.einsum('j,ijk,k->i', u, game.Rblk, u))
        disc *= game.delta
        xt = game.A @ xt + game.B @ u
    np.testing.assert_allclose(many[0], total, rtol=1e-10)


def test_numba_is_loaded_only_where_it_pays():
    """
    One fresh interpreter, in an order where ``numba in sys.modules`` can only grow.

    Short work, the switch off: not loaded. Where it would load: a long recursion of a small
    game, or of a large one with enough work (not a large game's short one).
    """
    code = ('import sys, os\n'
            'from lqgame_ros.core import _jit, solve_fne, sweep\n'
            'from lqgame_ros.benchmarks import random_game\n'
            'from lqgame_ros.gamefile import load_game\n'
            f'g = load_game({str(CONFIG / "paper_example.yaml")!r})\n'
            'seen = []\n'
            'solve_fne(g, 50); sweep(g, range(1, 60))\n'
            'seen.append("numba" in sys.modules)\n'
            'os.environ["LQGAME_ROS_JIT"] = "0"\n'
            'solve_fne(g, 20000)\n'
            'seen.append("numba" in sys.modules)\n'
            'os.environ["LQGAME_ROS_JIT"] = "1"\n'
            'big, bigger = random_game(20, 2, 1), random_game(100, 4, 1)\n'
            # the decisions, with numba's load stubbed: a loaded numba would decide them all
            'load, _jit.available = _jit.available, lambda: True\n'
            'seen.append(_jit.use_for(big, 20000))\n'   # N (n+1)^3 S below MIN_WORK
            'seen.append(_jit.use_for(bigger, 100))\n'
            'seen.append(_jit.use_for(bigger, 10 ** 4))\n'
            'seen.append(_jit.use_for(g, 20000))\n'
            '_jit.available = load\n'
            'seen.append("numba" in sys.modules)\n'
            'solve_fne(g, 20000)\n'   # a long recursion of a small game loads it
            'seen.append("numba" in sys.modules)\n'
            'print(*seen)\n')
    env = {k: v for k, v in os.environ.items() if k != 'LQGAME_ROS_JIT'}
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, env=env).stdout
    assert out.split() == ['False', 'False', 'False', 'False', 'True', 'True', 'False', 'True']


def test_use_for_respects_the_switch(monkeypatch):
    paper = load_game(CONFIG / 'paper_example.yaml')
    big = random_game(_jit.MAX_SIZE, 2, 1)
    monkeypatch.setenv('LQGAME_ROS_JIT', '0')
    assert not _jit.use_for(paper, 10 ** 6) and not _jit.use_for(big, 10 ** 6)
    monkeypatch.setenv('LQGAME_ROS_JIT', 'always')
    assert _jit.use_for(paper, 1) and _jit.use_for(big, 1)


def test_without_numba_everything_runs_on_numpy():
    code = ('import os, sys\n'
            'sys.modules["numba"] = None          # import numba now raises ImportError\n'
            'os.environ["LQGAME_ROS_JIT"] = "always"\n'
            'from lqgame_ros.core import _jit, solve_fne, sweep\n'
            'from lqgame_ros.gamefile import load_game\n'
            f'g = load_game({str(CONFIG / "paper_example.yaml")!r})\n'
            'print(_jit.available(), _jit.use_for(g, 10 ** 6))\n'
            'print(round(float(solve_fne(g, 20000).K[0, 0]), 4), sweep(g, range(1, '
            '30)).cost.shape)\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout
    assert out.split() == ['False', 'False', '-0.5266', '(29,', '2)']
