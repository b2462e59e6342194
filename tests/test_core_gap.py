"""
The epsilon-Nash gap of a horizon profile against independent truths.

The truths here are written in this file from the game's raw matrices: a long
finite-horizon backward Riccati recursion (value iteration) for the deviating
player's problem, player by player without stacking, and plain simulation
loops. The core is asked only for the profile (the strategies held fixed)
and for its answers.
"""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from lqgame_ros.core import (FiniteHorizonStrategy, GameError, SolverError, closed_loop_costs,
                             gap_sweep,
                             limit_fne, make_game, nash_gap)
from lqgame_ros.core.gap import Deviation
from lqgame_ros.gamefile import load_game

CONFIG = Path(__file__).resolve().parents[1] / 'config'


# ---------------------------------------------------------------------------
# independent truths
# ---------------------------------------------------------------------------

def stage_cost(game, i, x, us, t):
    """Player i's undiscounted stage cost for the list of per-player controls ``us``."""
    y = game.C @ x + sum(game.players[j].D @ us[j] for j in range(game.N))
    e = y - game.players[i].reference.at(t)
    return 0.5 * (e @ game.players[i].Q @ e
                  + sum(us[j] @ game.players[i].R[j] @ us[j] for j in range(game.N)))


def others_gain(game, strategy, i, t):
    """Per other player j: ``(K^j, o^j_t)`` as the profile applies them."""
    out = {}
    for j in range(game.N):
        if j != i:
            ps = strategy.players[j]
            out[j] = (ps.K, ps.offset(t))
    return out


def value_iteration(game, strategy, i, x0, stages):
    """
    Player i's optimal cost of the ``stages``-stage problem.

    Others fixed; by a backward Riccati pass.

    State ``z = [x; 1]``; the stage cost and dynamics are assembled player by
    player from the raw data. Returns the cost and player i's stage-1 gain ``[K L]``.
    """
    n = game.n
    pl = game.players[i]
    dlt = pl.discount
    V = np.zeros((n + 1, n + 1))
    gain = None
    for t in range(stages, 0, -1):
        oth = others_gain(game, strategy, i, t)
        A = np.zeros((n + 1, n + 1))
        A[:n, :n] = game.A + sum(game.players[j].B @ K for j, (K, _) in oth.items())
        A[:n, n] = sum((game.players[j].B @ o for j, (_, o) in oth.items()), np.zeros(n))
        A[n, n] = 1.0
        B = np.vstack([pl.B, np.zeros((1, pl.B.shape[1]))])
        # output error e = Ce z + De u
        Ce = np.zeros((game.p, n + 1))
        Ce[:, :n] = game.C + sum(game.players[j].D @ K for j, (K, _) in oth.items())
        Ce[:, n] = sum((game.players[j].D @ o for j, (_, o) in oth.items()), np.zeros(game.p)) \
            - pl.reference.at(t)
        De = pl.D
        Qz = Ce.T @ pl.Q @ Ce
        for j, (K, o) in oth.items():
            Uj = np.hstack([K, o[:, None]])
            Qz += Uj.T @ pl.R[j] @ Uj
        Sz = Ce.T @ pl.Q @ De
        Ru = De.T @ pl.Q @ De + pl.R[i]
        H = Ru + dlt * B.T @ V @ B
        G = Sz.T + dlt * B.T @ V @ A
        gain = -np.linalg.solve(H, G)
        V = Qz + dlt * A.T @ V @ A + G.T @ gain
        V = 0.5 * (V + V.T)
    z = np.append(x0, 1.0)
    return 0.5 * z @ V @ z, gain


def simulate_cost(game, control, i, x0, stages):
    """Return player i's discounted cost over ``stages`` stages of controls ``control(x, t)``."""
    x = np.array(x0, dtype=float)
    total, disc = 0.0, 1.0
    for t in range(1, stages + 1):
        us = control(x, t)
        total += disc * stage_cost(game, i, x, us, t)
        disc *= game.players[i].discount
        x = game.A @ x + sum(game.players[j].B @ us[j] for j in range(game.N))
    return total


def profile_controls(game, strategy, i=None, own=None):
    """Per-player controls of the profile, player i's replaced by ``own(x, t)`` when given."""
    def control(x, t):
        us = [strategy.players[j].control(x, t) for j in range(game.N)]
        if own is not None:
            us[i] = own(x, t)
        return us
    return control


def stages_for(game, i, tol=1e-16, K=None):
    """
    Stages after which player i's discounted tail is below ``tol`` relative.

    The stage cost settles to a constant (offsets, references), so the tail decays like
    ``(delta max(1, rho)^2)^t`` for the closed loop ``A + B K`` (``K`` stacked, optional).
    """
    rate = game.players[i].discount
    if K is not None:
        rate *= max(np.max(np.abs(np.linalg.eigvals(game.A + game.B @ K))), 1.0) ** 2
    return 4000 if rate >= 1.0 else int(min(4000, math.log(tol) / math.log(rate)) + 50)


# ---------------------------------------------------------------------------
# games
# ---------------------------------------------------------------------------

def random_game(seed, time_varying=False, N=None):
    """
    Return a seeded N-player game with multi-input players, D.

    R^{ij} cross costs and rank-deficient Q.
    """
    rng = np.random.default_rng(seed)
    N = N or int(rng.integers(2, 4))
    n = int(rng.integers(2, 5))
    p = int(rng.integers(1, 4))
    A = rng.normal(size=(n, n))
    A *= 0.9 / np.linalg.norm(A, 2)
    C = rng.normal(size=(p, n))
    names = [f'p{k + 1}' for k in range(N)]
    ms = [int(rng.integers(1, 3)) for _ in range(N)]
    ms[0] = 2  # at least one player with two inputs
    players = []
    for k in range(N):
        Mq = rng.normal(size=(p, int(rng.integers(1, p + 1))))
        R = {}
        for j in range(N):
            Mr = rng.normal(size=(ms[j], ms[j]))
            if j == k:
                R[names[j]] = (np.eye(ms[j]) + 0.3 * Mr @ Mr.T).tolist()
            elif rng.random() < 0.7:
                R[names[j]] = (0.2 * Mr @ Mr.T).tolist()
        if time_varying:
            ref = {'sequence': rng.normal(size=(int(rng.integers(2, 6)), p)).tolist()}
        else:
            ref = rng.normal(size=p).tolist()
        players.append(dict(name=names[k], B=(0.7 * rng.normal(size=(n, ms[k]))).tolist(),
                            D=(0.4 * rng.normal(size=(p, ms[k]))).tolist(),
                            Q=(Mq @ Mq.T + 0.1 * np.eye(p)).tolist(),
                            R=R, discount=float(rng.uniform(0.6, 0.97)), reference=ref))
    return make_game(A.tolist(), C.tolist(), players, x0=rng.normal(size=n).tolist(),
                     name=f'random{seed}')


def random_horizons(game, seed):
    """Seeded horizons in 1..6, some ``inf`` when the game has a limiting FNE (Assumption 1)."""
    rng = np.random.default_rng(seed + 1000)
    hz = [math.inf if rng.random() < 0.25 else int(rng.integers(1, 7)) for _ in range(game.N)]
    if math.inf in hz and not has_clean_limit(game):
        hz = [6 if T == math.inf else T for T in hz]
    return hz


def has_clean_limit(game):
    """Assumption 1 holds and the limit recursion never warned of ill-conditioning."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        ok = limit_fne(game, diagnostics=False).ok
    return ok and not caught


CASES = ([('paper', 'paper_example', h) for h in ([3, 8], [1, 1], [20, 2], [math.inf, 4])]
         + [('zero', 'paper_example_zero_reference', [2, 5])]
         + [('three', 'three_players', [6, 10, 4]), ('three', 'three_players', [1, math.inf, 2])]
         + [('random', s, None) for s in range(6)]
         + [('random_tv', s, None) for s in range(6, 10)]
         + [('random4', s, None) for s in (50, 51)])


def case_game(kind, what, horizons):
    if kind in ('paper', 'zero', 'three'):
        game = load_game(CONFIG / f'{what}.yaml')
    else:
        game = random_game(what, time_varying=kind == 'random_tv'
                           or (kind == 'random4' and what % 2 == 1),
                           N=4 if kind == 'random4' else None)
        horizons = random_horizons(game, what)
    return game, horizons


def case_id(case):
    kind, what, h = case
    return f'{kind}-{what}' + ('' if h is None else '-' + '-'.join(map(str, h)))


# ---------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('case', CASES, ids=case_id)
def test_best_response_matches_value_iteration(case):
    game, horizons = case_game(*case)
    strategy = FiniteHorizonStrategy(game, horizons)
    res = nash_gap(game, strategy=strategy)
    J = closed_loop_costs(game, strategy)
    finite = 0
    for i, pg in enumerate(res.players):
        br, gain = value_iteration(game, strategy, i, game.x0, stages_for(game, i))
        assert pg.best_response_cost == pytest.approx(br, rel=1e-9, abs=1e-12)
        assert pg.cost == pytest.approx(J[i], rel=1e-12)
        if strategy.settles_at == 1:  # stage-1 gain of the long problem = the stationary response
            np.testing.assert_allclose(np.hstack([pg.best_response.K,
                                                  pg.best_response.L[:, None]]), gain,
                                       rtol=1e-7, atol=1e-9)
        else:
            K1, L1 = pg.best_response.gains(1)
            np.testing.assert_allclose(np.hstack([K1, L1[:, None]]), gain, rtol=1e-7, atol=1e-9)
        assert pg.gap >= 0.0
        if math.isfinite(pg.cost):
            finite += 1
            assert pg.gap == pytest.approx(pg.cost - pg.best_response_cost, rel=1e-6,
                                           abs=1e-10 * max(1.0, abs(pg.cost)))
        else:
            assert pg.gap == math.inf
    assert finite >= 1
    assert res.epsilon == max(pg.gap for pg in res.players)


@pytest.mark.parametrize('case', CASES[:2] + CASES[5:7] + CASES[7:9] + CASES[13:15], ids=case_id)
def test_simulation_no_deviation_beats_the_best_response(case):
    game, horizons = case_game(*case)
    strategy = FiniteHorizonStrategy(game, horizons)
    res = nash_gap(game, strategy=strategy)
    rng = np.random.default_rng(7)
    for i, pg in enumerate(res.players):
        br = pg.best_response
        S = max(stages_for(game, i, 1e-13, strategy.K),
                stages_for(game, i, 1e-13, Deviation(game, strategy, i, br).K))
        sim = simulate_cost(game, profile_controls(game, strategy, i, br.control), i, game.x0, S)
        assert sim == pytest.approx(pg.best_response_cost, rel=1e-9, abs=1e-12)
        # the profile's own control reaches J~ in the same simulation
        if math.isfinite(pg.cost):
            own = simulate_cost(game, profile_controls(game, strategy), i, game.x0, S)
            assert own == pytest.approx(pg.cost, rel=1e-9)
        # the exact evaluator of the core agrees on the deviation too
        dev = closed_loop_costs(game, Deviation(game, strategy, i, br))
        assert dev[i] == pytest.approx(pg.best_response_cost, rel=1e-9, abs=1e-12)
        for scale in (1e-1, 1e-3):
            dK = scale * rng.normal(size=br.K.shape)
            dL = scale * rng.normal(size=br.L.shape)
            # open-loop kicks in the first 20 stages
            kicks = scale * rng.normal(size=(20, br.L.size))

            def perturbed(x, t, dK=dK, dL=dL, kicks=kicks):
                u = br.control(x, t) + dK @ x + dL
                return u + kicks[t - 1] if t <= len(kicks) else u
            worse = simulate_cost(game, profile_controls(game, strategy, i, perturbed), i, game.x0,
                                  S)
            assert worse >= pg.best_response_cost * (1 - 1e-12)


@pytest.mark.parametrize('name',
                         ['paper_example', 'paper_example_zero_reference', 'three_players'])
def test_gap_is_zero_at_the_limiting_fne(name):
    game = load_game(CONFIG / f'{name}.yaml')
    res = nash_gap(game, [math.inf] * game.N)
    for pg in res.players:
        assert pg.gap <= 1e-20 * pg.cost
        assert abs(pg.cost - pg.best_response_cost) <= 1e-12 * pg.cost
    assert res.epsilon <= 1e-20 * max(res.cost)


def test_gap_is_zero_at_the_limit_of_random_games():
    done = 0
    for seed in range(12):
        game = random_game(seed, time_varying=seed % 2 == 1)
        if not has_clean_limit(game):
            continue
        done += 1
        res = nash_gap(game, [math.inf] * game.N)
        assert res.epsilon <= 1e-12 * max(1.0, max(res.cost))
    assert done >= 3


def test_paper_example_gap_shrinks_with_the_horizon():
    game = load_game(CONFIG / 'paper_example.yaml')
    sw = gap_sweep(game, range(1, 31))
    assert not sw.failures
    assert np.all(sw.gap >= 0)
    np.testing.assert_array_equal(sw.epsilon, sw.gap.max(axis=1))
    assert sw.epsilon[0] > 1e3 and sw.epsilon[-1] < 1e-9
    # each entry is nash_gap at that horizon
    for T in (1, 3, 17):
        res = nash_gap(game, [T, T])
        j = T - 1
        # the sweep may run the compiled recursion, nash_gap the numpy one: equal to rounding of
        # the costs
        np.testing.assert_allclose(sw.gap[j], res.gap, rtol=1e-9, atol=1e-13 * max(res.cost))
        np.testing.assert_allclose(sw.cost[j], res.cost, rtol=1e-12)
        np.testing.assert_allclose(sw.best_response_cost[j], res.best_response_cost, rtol=1e-12)


def test_gap_sweep_time_varying_matches_nash_gap():
    game = load_game(CONFIG / 'three_players.yaml')
    sw = gap_sweep(game, [1, 4, 9])
    for j, T in enumerate((1, 4, 9)):
        # one shared recursion (references as maps) against a profile built alone: equal to
        # rounding
        np.testing.assert_allclose(sw.gap[j], nash_gap(game, [T] * 3).gap, rtol=1e-9)


def test_random_games_gap_nonnegative_many():
    for seed in range(20, 40):
        game = random_game(seed, time_varying=seed % 3 == 0)
        res = nash_gap(game, random_horizons(game, seed))
        assert np.all(res.gap >= 0.0)
        assert res.epsilon == max(res.gap)


def test_undiscounted_player_with_offset_is_refused():
    game = load_game(CONFIG / 'paper_example.yaml')
    raw = game.source
    players = [dict(pl) for pl in raw['players']]
    players[1]['discount'] = 1.0
    g1 = make_game(raw['A'], raw['C'], players, x0=raw['x0'])
    with pytest.raises(GameError,
                       match=r'^players\[1\]\.discount: is 1 .*; give it a discount below 1'):
        nash_gap(g1, [5, 5])


def test_undiscounted_zero_reference_is_exact():
    game = load_game(CONFIG / 'paper_example_zero_reference.yaml')
    raw = game.source
    players = [dict(pl, discount=1.0) for pl in raw['players']]
    g1 = make_game(raw['A'], raw['C'], players, x0=raw['x0'])
    strategy = FiniteHorizonStrategy(g1, [2, 4])
    res = nash_gap(g1, strategy=strategy)
    for i, pg in enumerate(res.players):
        br, _ = value_iteration(g1, strategy, i, g1.x0, 3000)
        assert pg.best_response_cost == pytest.approx(br, rel=1e-9)
        assert pg.gap > 0


def test_unobservable_unstable_mode_is_refused():
    # the second state grows (A = 1.2) and no cost sees it: the DARE's stabilising solution is no
    # optimum
    players = [dict(name='p1', B=[[1.0], [0.0]], D=[[0.0]], Q=[[1.0]], R={'p1': 1.0},
                    discount=0.9),
               dict(name='p2', B=[[0.0], [1.0]], D=[[0.0]], Q=[[1.0]], R={'p2': 1.0},
                    discount=0.9)]
    game = make_game([[0.5, 0.0], [0.0, 1.2]], [[1.0, 0.0]], players, x0=[1.0, 1.0])
    with pytest.raises(SolverError, match='does not reach'):
        nash_gap(game, [3, 3])
