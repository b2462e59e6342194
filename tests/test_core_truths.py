"""
The numerical core against truths computed independently inside this file.

Every reference here is written from the paper's equations (Lemma 1 eqs.
(K)-(w), the Riccati difference equation of single-player LQ control, the
Theorem 1 formulas) or comes from scipy, with plain per-player loops; the
core is only asked for its answers, never for intermediate results.
"""

import math
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import brentq

from runtime_helpers import assert_rel, CONFIG

from lqgame_ros.core import (ConvergenceError, FiniteHorizonStrategy, SingularCoupledSystemError,
                             closed_loop_costs, limit_fne, make_game, solve_fne, stationary_costs,
                             theorem1_bound)
from lqgame_ros.gamefile import load_game


# ---------------------------------------------------------------------------
# helpers: raw random games (assert_rel: runtime_helpers.py)
# ---------------------------------------------------------------------------

def ref_at(ref, t):
    """``l_t`` of a reference sequence held at its last value (stage t >= 1)."""
    return ref[min(t, len(ref)) - 1]


class Raw:
    """Plain numpy data of a game, kept next to the validated :class:`Game` built from it."""

    def __init__(self, A, C, players, x0=None):
        self.A, self.C, self.players, self.x0 = A, C, players, x0
        self.N = len(players)
        self.n = A.shape[0]
        self.p = C.shape[0]
        self.names = [pl['name'] for pl in players]
        self.m = [pl['B'].shape[1] for pl in players]
        self.B = np.hstack([pl['B'] for pl in players])
        self.D = np.hstack([pl['D'] for pl in players])
        self.rows = []
        r = 0
        for m in self.m:
            self.rows.append(slice(r, r + m))
            r += m

    def game(self, horizons=None):
        players = []
        for i, pl in enumerate(self.players):
            R = {self.names[j]: Rij.tolist() for j, Rij in enumerate(pl['R']) if j == i
                 or np.any(Rij)}
            ref = pl['ref']
            d = dict(name=pl['name'], B=pl['B'].tolist(), D=pl['D'].tolist(), Q=pl['Q'].tolist(),
                     R=R,
                     discount=pl['delta'],
                     reference=ref[0].tolist() if len(ref) == 1 else {'sequence': ref.tolist()})
            if horizons is not None:
                d['horizon'] = horizons[i]
            players.append(d)
        return make_game(self.A.tolist(), self.C.tolist(), players,
                         x0=None if self.x0 is None else self.x0.tolist(), name='random')

    def scaled_references(self, factor):
        players = [dict(pl, ref=factor * pl['ref']) for pl in self.players]
        return Raw(self.A, self.C, players, self.x0)


def spd(rng, k, floor):
    W = rng.standard_normal((k, k))
    M = W @ W.T / k + floor * np.eye(k)
    return 0.5 * (M + M.T)


def random_raw(rng, N, n, p, ms=None, refs='zero', rho=0.8, bscale=0.6, delta=(0.5, 0.99),
               seq_len=5):
    """Draw a random game: A with spectral radius ``rho``, PD Q and R^ii, PSD (maybe zero) R^ij."""
    ms = list(ms) if ms is not None else [int(rng.integers(1, 3)) for _ in range(N)]
    A = rng.standard_normal((n, n))
    A *= rho / max(abs(np.linalg.eigvals(A)))
    C = rng.standard_normal((p, n))
    players = []
    for i in range(N):
        R = []
        for j in range(N):
            if j == i:
                R.append(spd(rng, ms[j], 0.5))
            elif rng.random() < 0.7:
                R.append(0.3 * spd(rng, ms[j], 0.0))
            else:
                R.append(np.zeros((ms[j], ms[j])))
        if refs == 'zero':
            ref = np.zeros((1, p))
        elif refs == 'const':
            ref = rng.standard_normal((1, p))
        else:
            ref = rng.standard_normal((seq_len, p))
        players.append(dict(name=f'p{i + 1}', B=bscale * rng.standard_normal((n, ms[i])),
                            D=0.5 * rng.standard_normal((p, ms[i])), Q=spd(rng, p, 0.1), R=R,
                            delta=float(rng.uniform(*delta)), ref=ref))
    return Raw(A, C, players, rng.standard_normal(n))


def random_ok_game(rng, N, n, p, refs='zero', **kw):
    """Draw until the limit satisfies Assumption 1 (the draw is seeded: this is deterministic)."""
    for _ in range(50):
        raw = random_raw(rng, N, n, p, refs=refs, **kw)
        game = raw.game()
        lim = limit_fne(game)
        if lim.ok:
            return raw, game, lim
    raise AssertionError('no random game satisfying Assumption 1 drawn')


# ---------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------

def textbook_fne(raw, T, t0=1):
    """
    Paper Lemma 1 by backward induction, block by block, one solve per stage.

    Returns ``{t: dict(K, L, P, S, w)}`` for ``t = t0 .. t0+T-1`` with the
    references ``l_t`` of the reference clock. ``g~`` takes its sign from the
    stationarity condition (L) (the paper's displayed g~ has it flipped).
    """
    A, C, pls = raw.A, raw.C, raw.players
    n, N = raw.n, raw.N
    P = [np.zeros((n, n)) for _ in pls]
    S = [np.zeros(n) for _ in pls]
    w = [0.0 for _ in pls]
    out = {}
    for t in range(t0 + T - 1, t0 - 1, -1):
        ref = [ref_at(pl['ref'], t) for pl in pls]
        H_rows, g_rows, gt_rows = [], [], []
        for i, pi in enumerate(pls):
            Bi, Di, Qi, di = pi['B'], pi['D'], pi['Q'], pi['delta']
            blocks = []
            for j, pj in enumerate(pls):
                Hij = Di.T @ Qi @ pj['D'] + di * Bi.T @ P[i] @ pj['B']
                if i == j:
                    Hij = Hij + pi['R'][i]
                blocks.append(Hij)
            H_rows.append(np.hstack(blocks))
            g_rows.append(-(di * Bi.T @ P[i] @ A + Di.T @ Qi @ C))
            gt_rows.append(Di.T @ Qi @ ref[i] - di * Bi.T @ S[i])
        H = np.vstack(H_rows)
        rhs = np.hstack([np.vstack(g_rows), np.concatenate(gt_rows)[:, None]])
        sol = np.linalg.solve(H, rhs)
        K = [sol[raw.rows[j], :n] for j in range(N)]
        L = [sol[raw.rows[j], n] for j in range(N)]
        F = A + sum(pls[j]['B'] @ K[j] for j in range(N))
        G = C + sum(pls[j]['D'] @ K[j] for j in range(N))
        BL = sum(pls[j]['B'] @ L[j] for j in range(N))
        DL = sum(pls[j]['D'] @ L[j] for j in range(N))
        newP, newS, neww = [], [], []
        for i, pi in enumerate(pls):
            Qi, di, Ri = pi['Q'], pi['delta'], pi['R']
            Mi = DL - ref[i]
            newP.append(G.T @ Qi @ G + di * F.T @ P[i] @ F
                        + sum(K[j].T @ Ri[j] @ K[j] for j in range(N)))
            newS.append(G.T @ Qi @ Mi + di * F.T @ P[i] @ BL + di * F.T @ S[i]
                        + sum(K[j].T @ Ri[j] @ L[j] for j in range(N)))
            neww.append(0.5 * Mi @ Qi @ Mi + 0.5 * di * BL @ P[i] @ BL + di * BL @ S[i] + di * w[i]
                        + 0.5 * sum(L[j] @ Ri[j] @ L[j] for j in range(N)))
        P, S, w = newP, newS, neww
        out[t] = dict(K=np.vstack(K), L=np.concatenate(L), P=np.stack(P), S=np.stack(S),
                      w=np.array(w))
    return out


def lqr_riccati_difference(raw, T):
    """
    Single-player discounted LQ tracking, T stages, on the augmented state z = [x; 1] (paper App.

    A).

    Returns ``{t: (K, L, P, S, w)}`` from the textbook recursion
    ``X = q + d A'XA - (d A'XB + s)(r + d B'XB)^-1 (d B'XA + s')``.
    """
    (pl,) = raw.players
    A, C, n = raw.A, raw.C, raw.n
    B, D, Q, R, d = pl['B'], pl['D'], pl['Q'], pl['R'][0], pl['delta']
    m = B.shape[1]
    Ab = np.zeros((n + 1, n + 1))
    Ab[:n, :n] = A
    Ab[n, n] = 1.0
    Bb = np.zeros((n + 1, m))
    Bb[:n] = B
    X = np.zeros((n + 1, n + 1))
    out = {}
    for t in range(T, 0, -1):
        ref = ref_at(pl['ref'], t)
        E = np.hstack([C, -ref[:, None]])            # y - l = E z + D u
        q, s, r = E.T @ Q @ E, E.T @ Q @ D, D.T @ Q @ D + R
        Kb = -np.linalg.solve(r + d * Bb.T @ X @ Bb, d * Bb.T @ X @ Ab + s.T)
        X = q + d * Ab.T @ X @ Ab + (d * Ab.T @ X @ Bb + s) @ Kb
        X = 0.5 * (X + X.T)
        out[t] = (Kb[:, :n], Kb[:, n], X[:n, :n], X[:n, n], 0.5 * X[n, n])
    return out


def stage_cost(raw, i, x, u, t):
    pl = raw.players[i]
    e = raw.C @ x + raw.D @ u - ref_at(pl['ref'], t)
    return 0.5 * (e @ pl['Q'] @ e
                  + sum(u[raw.rows[j]] @ pl['R'][j] @ u[raw.rows[j]] for j in range(raw.N)))


def simulated_costs(raw, control, x0, stages):
    """Discounted costs of every player summed explicitly over ``stages`` stages."""
    x = np.array(x0, dtype=float)
    cost = np.zeros(raw.N)
    disc = np.ones(raw.N)
    deltas = np.array([pl['delta'] for pl in raw.players])
    for t in range(1, stages + 1):
        u = control(t, x)
        cost += disc * np.array([stage_cost(raw, i, x, u, t) for i in range(raw.N)])
        disc = disc * deltas
        x = raw.A @ x + raw.B @ u
    return cost


def raw_from_game(game):
    """Plain arrays of a game loaded from a config file (as data only)."""
    players = [dict(name=pl.name, B=pl.B, D=pl.D, Q=pl.Q, R=list(pl.R), delta=pl.discount,
                    ref=pl.reference.values) for pl in game.players]
    return Raw(game.A, game.C, players, game.x0)


def receding_horizon_control(raw, horizons, settle, limit_T=400):
    """
    Control of the finite-horizon strategy from textbook solves at every stage up to ``settle``.

    Player i at stage t solves its own T^i-stage game with references
    l_t.. (``inf`` is approximated by ``limit_T`` stages) and applies its own
    first-stage rows. From ``settle`` on every window is the held reference, so
    the stage-``settle`` map is reused.
    """
    maps = {}
    for t in range(1, settle + 1):
        K = np.empty((sum(raw.m), raw.n))
        L = np.empty(sum(raw.m))
        for i, T in enumerate(horizons):
            first = textbook_fne(raw, limit_T if T == math.inf else T, t0=t)[t]
            K[raw.rows[i]] = first['K'][raw.rows[i]]
            L[raw.rows[i]] = first['L'][raw.rows[i]]
        maps[t] = (K, L)

    def control(t, x):
        K, L = maps[min(t, settle)]
        return K @ x + L
    return control, maps


# ---------------------------------------------------------------------------
# N = 1: discounted LQR with output cost
# ---------------------------------------------------------------------------

def dare_gain(raw):
    (pl,) = raw.players
    A, C = raw.A, raw.C
    B, D, Q, R, d = pl['B'], pl['D'], pl['Q'], pl['R'][0], pl['delta']
    q, s, r = C.T @ Q @ C, C.T @ Q @ D, D.T @ Q @ D + R
    a, b = math.sqrt(d) * A, math.sqrt(d) * B
    X = scipy.linalg.solve_discrete_are(a, b, q, r, s=s)
    K = -np.linalg.solve(r + b.T @ X @ b, b.T @ X @ a + s.T)
    return K, X


@pytest.mark.parametrize('seed', range(5))
def test_single_player_limit_and_long_horizon_match_scipy_dare(seed):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 4))
    raw = random_raw(rng, 1, n, n + int(rng.integers(0, 2)), ms=[int(rng.integers(1, 3))],
                     rho=float(rng.uniform(0.5, 1.3)), bscale=1.0, delta=(0.6, 1.0))
    game = raw.game()
    K_dare, X_dare = dare_gain(raw)
    lim = limit_fne(game)
    assert lim.converged and lim.invertible
    assert_rel(lim.K, K_dare, 1e-8, 'limit K vs DARE')
    assert_rel(lim.P[0], X_dare, 1e-8, 'limit P vs DARE')
    fne = solve_fne(game, 400)
    assert_rel(fne.K, K_dare, 1e-8, 'K_1(400) vs DARE')
    assert_rel(fne.P[0], X_dare, 1e-8, 'P_1(400) vs DARE')


@pytest.mark.parametrize('refs', ['zero', 'const', 'seq'])
@pytest.mark.parametrize('seed', range(3))
def test_single_player_finite_horizon_matches_riccati_difference_equation(seed, refs):
    rng = np.random.default_rng(200 + seed)
    n, p = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    raw = random_raw(rng, 1, n, p, refs=refs, rho=1.1, bscale=1.0, seq_len=4)
    T = 12
    truth = lqr_riccati_difference(raw, T)
    fne = solve_fne(raw.game(), T, all_stages=True)
    for t in range(1, T + 1):
        K, L, P, S, w = truth[t]
        assert_rel(fne.K[t - 1], K, 1e-10, f'K_{t}')
        assert_rel(fne.L[t - 1], L, 1e-10, f'L_{t}')
        assert_rel(fne.P[t - 1, 0], P, 1e-10, f'P_{t}')
        assert_rel(fne.S[t - 1, 0], S, 1e-10, f'S_{t}')
        assert_rel(fne.w[t - 1, 0], w, 1e-10, f'w_{t}')


# ---------------------------------------------------------------------------
# N players: textbook implementation of Lemma 1
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('seed', range(6))
def test_backward_recursion_matches_textbook_every_stage(seed):
    rng = np.random.default_rng(300 + seed)
    N = 2 + seed % 3
    n, p = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    raw = random_raw(rng, N, n, p, refs='seq', rho=1.05, bscale=0.8,
                     seq_len=int(rng.integers(2, 8)))
    T = 10
    truth = textbook_fne(raw, T)
    fne = solve_fne(raw.game(), T, all_stages=True)
    assert fne.K.shape == (T, sum(raw.m), n)
    for t in range(1, T + 1):
        for key in 'KLPSw':
            assert_rel(getattr(fne, key)[t - 1], truth[t][key], 1e-9, f'{key}_{t}')
    # the stage-1-only solve keeps exactly stage 1 of the same recursion
    first = solve_fne(raw.game(), T)
    for key in 'KLPSw':
        assert_rel(getattr(first, key), truth[1][key], 1e-9, f'{key}_1 (stage-1 solve)')
    # and J^i(x1) = 1/2 x'P x + S'x + w
    x = raw.x0
    J = [0.5 * x @ truth[1]['P'][i] @ x + truth[1]['S'][i] @ x + truth[1]['w'][i]
         for i in range(N)]
    assert_rel(first.costs(x), J, 1e-9, 'J(x1)')


def test_backward_recursion_with_time_offset_uses_the_reference_clock():
    rng = np.random.default_rng(7)
    raw = random_raw(rng, 3, 3, 2, refs='seq', seq_len=9)
    game = raw.game()
    for t0 in (1, 3, 8, 12):
        truth = textbook_fne(raw, 5, t0=t0)[t0]
        fne = solve_fne(game, 5, t0=t0)
        for key in 'KLPSw':
            assert_rel(getattr(fne, key), truth[key], 1e-9, f'{key} at t0={t0}')


# ---------------------------------------------------------------------------
# best-response certificate of the limit
# ---------------------------------------------------------------------------

def best_response_by_value_iteration(raw, Kstar, i, max_iter=20000):
    """Player i's optimal stationary gain against the others' K^j*, by value iteration."""
    pls = raw.players
    pi = pls[i]
    others = [j for j in range(raw.N) if j != i]
    Acl = raw.A + sum(pls[j]['B'] @ Kstar[raw.rows[j]] for j in others)
    Ccl = raw.C + sum(pls[j]['D'] @ Kstar[raw.rows[j]] for j in others)
    Bi, Di, Qi, d = pi['B'], pi['D'], pi['Q'], pi['delta']
    q = Ccl.T @ Qi @ Ccl + sum(Kstar[raw.rows[j]].T @ pi['R'][j] @ Kstar[raw.rows[j]]
                               for j in others)
    s = Ccl.T @ Qi @ Di
    r = Di.T @ Qi @ Di + pi['R'][i]
    X = np.zeros((raw.n, raw.n))
    for _ in range(max_iter):
        Kbr = -np.linalg.solve(r + d * Bi.T @ X @ Bi, d * Bi.T @ X @ Acl + s.T)
        Xn = q + d * Acl.T @ X @ Acl + (d * Acl.T @ X @ Bi + s) @ Kbr
        Xn = 0.5 * (Xn + Xn.T)
        if np.linalg.norm(Xn - X) <= 1e-15 * np.linalg.norm(Xn):
            X = Xn
            break
        X = Xn
    Kbr = -np.linalg.solve(r + d * Bi.T @ X @ Bi, d * Bi.T @ X @ Acl + s.T)
    return Kbr, X


@pytest.mark.parametrize('seed', range(4))
def test_limit_passes_best_response_certificate(seed):
    rng = np.random.default_rng(400 + seed)
    N = 2 + seed % 3
    raw, game, lim = random_ok_game(rng, N, int(rng.integers(2, 4)), 2, rho=0.7, bscale=0.5)
    for i in range(N):
        Kbr, X = best_response_by_value_iteration(raw, lim.K, i)
        assert_rel(lim.K[raw.rows[i]], Kbr, 1e-8, f'K^{i}* vs best response')
        assert_rel(lim.P[i], X, 1e-8, f'P^{i}* vs best-response value')
    assert np.all(lim.best_response_gap < 1e-8)
    assert lim.nash_residual < 1e-10


def test_paper_limit_passes_best_response_certificate():
    game = load_game(CONFIG / 'paper_example.yaml')
    raw = raw_from_game(game)
    lim = limit_fne(game)
    for i in range(2):
        Kbr, X = best_response_by_value_iteration(raw, lim.K, i)
        assert_rel(lim.K[raw.rows[i]], Kbr, 1e-9, f'K^{i}*')
        assert_rel(lim.P[i], X, 1e-9, f'P^{i}*')


# ---------------------------------------------------------------------------
# Definition 1: stage-wise optimality of the finite-horizon FNE
# ---------------------------------------------------------------------------

def cost_to_go(raw, fne, i, t, x, v):
    """Return player i's cost from stage t when it adds ``v`` to its FNE control at t only."""
    d = raw.players[i]['delta']
    cost, disc = 0.0, 1.0
    x = np.array(x, dtype=float)
    for s in range(t, fne.horizon + 1):
        u = fne.K[s - 1] @ x + fne.L[s - 1]
        if s == t:
            u[raw.rows[i]] += v
        cost += disc * stage_cost(raw, i, x, u, s)
        disc *= d
        x = raw.A @ x + raw.B @ u
    return cost


@pytest.mark.parametrize('seed', range(4))
def test_finite_horizon_fne_is_stagewise_optimal(seed):
    rng = np.random.default_rng(500 + seed)
    N = 2 + seed % 2
    raw = random_raw(rng, N, 3, 2, refs='seq', rho=1.0, seq_len=4)
    T = 7
    fne = solve_fne(raw.game(), T, all_stages=True)
    for t in (1, 4, T):
        x = 2.0 * rng.standard_normal(raw.n)
        for i in range(N):
            pi = raw.players[i]
            c0 = cost_to_go(raw, fne, i, t, x, np.zeros(raw.m[i]))
            for _ in range(5):
                v = rng.standard_normal(raw.m[i]) * rng.choice([1e-3, 0.1, 3.0])
                assert cost_to_go(raw, fne, i, t, x, v) >= c0 - 1e-12 * (1 + abs(c0))
            # exactly quadratic with zero slope; the curvature is the player's own block of H
            P_next = fne.P[t, i] if t < T else np.zeros((raw.n, raw.n))
            Hii = pi['R'][i] + pi['D'].T @ pi['Q'] @ pi['D'] + pi['delta'] * pi[
                'B'].T @ P_next @ pi['B']
            e = rng.standard_normal(raw.m[i])
            e /= np.linalg.norm(e)
            for h in (0.3, 1.0):
                up = cost_to_go(raw, fne, i, t, x, h * e)
                down = cost_to_go(raw, fne, i, t, x, -h * e)
                assert up > c0 and down > c0
                assert abs(up - down) / h <= 1e-9 * (1 + abs(c0))
                assert (up + down - 2 * c0) / h ** 2 == pytest.approx(e @ Hii @ e, rel=1e-7)


# ---------------------------------------------------------------------------
# closed-loop costs against long explicit simulations
# ---------------------------------------------------------------------------

STAGES = 3000


@pytest.mark.parametrize('horizons', [(3, 8), (1, 1), (20, 5), (math.inf, 4)])
def test_closed_loop_cost_paper_game_equals_simulation(horizons):
    game = load_game(CONFIG / 'paper_example.yaml')
    raw = raw_from_game(game)
    control, maps = receding_horizon_control(raw, horizons, settle=1)
    K = maps[1][0]
    # T = 1 leaves the loop unstable (rho > 1) but the discounted cost finite; the simulated tail
    # after STAGES stages is below (delta rho^2)^STAGES
    rho = max(abs(np.linalg.eigvals(raw.A + raw.B @ K)))
    assert max(game.delta) * rho ** 2 < 0.99
    truth = simulated_costs(raw, control, game.x0, STAGES)
    strat = FiniteHorizonStrategy(game, list(horizons))
    assert_rel(strat.K, K, 1e-8, 'strategy gains')
    assert_rel(closed_loop_costs(game, strat), truth, 1e-9, 'closed-loop cost')


def test_closed_loop_cost_three_players_time_varying_reference_equals_simulation():
    game = load_game(CONFIG / 'three_players.yaml')
    raw = raw_from_game(game)
    assert not game.constant_reference
    horizons = game.horizons                              # (6, 10, 4) from the file
    settle = len(raw.players[2]['ref'])                   # p3's sequence has 5 entries
    control, _ = receding_horizon_control(raw, horizons, settle=settle)
    truth = simulated_costs(raw, control, game.x0, STAGES)
    assert_rel(closed_loop_costs(game, FiniteHorizonStrategy(game)), truth, 1e-9, 'three players')


def test_closed_loop_cost_three_players_with_limit_player_equals_simulation():
    game = load_game(CONFIG / 'three_players.yaml')
    raw = raw_from_game(game)
    horizons = (6, math.inf, 2)
    control, _ = receding_horizon_control(raw, horizons, settle=5, limit_T=500)
    truth = simulated_costs(raw, control, game.x0, STAGES)
    assert_rel(closed_loop_costs(game, FiniteHorizonStrategy(game, list(horizons))), truth, 1e-8,
               'three players, one at the limit')


@pytest.mark.parametrize('seed', range(3))
def test_closed_loop_cost_random_three_players_heterogeneous_horizons(seed):
    rng = np.random.default_rng(600 + seed)
    raw, game, _ = random_ok_game(rng, 3, 3, 2, refs='const' if seed else 'seq', rho=0.7,
                                  bscale=0.5)
    horizons = (2, 5, 9)
    settle = max(len(pl['ref']) for pl in raw.players)
    control, _ = receding_horizon_control(raw, horizons, settle=settle)
    truth = simulated_costs(raw, control, raw.x0, STAGES)
    assert_rel(closed_loop_costs(game, FiniteHorizonStrategy(game, list(horizons))), truth, 1e-9,
               'N=3')


def test_stationary_costs_equal_simulation_for_given_gains():
    rng = np.random.default_rng(11)
    raw = random_raw(rng, 3, 3, 2, refs='const', rho=0.6)
    game = raw.game()
    K = 0.1 * rng.standard_normal((sum(raw.m), raw.n))
    L = rng.standard_normal(sum(raw.m))
    assert max(abs(np.linalg.eigvals(raw.A + raw.B @ K))) < 1.0
    truth = simulated_costs(raw, lambda t, x: K @ x + L, raw.x0, STAGES)
    assert_rel(stationary_costs(game, K, L, raw.x0), truth, 1e-10, 'stationary cost')


# ---------------------------------------------------------------------------
# the stationary limiting FNE: 1/2 x'P*x + S*'x + w*
# ---------------------------------------------------------------------------

def _limit_cases():
    rng = np.random.default_rng(12)
    yield 'paper', load_game(CONFIG / 'paper_example.yaml')
    yield 'zero-ref', load_game(CONFIG / 'paper_example_zero_reference.yaml')
    raw, game, _ = random_ok_game(rng, 3, 3, 2, refs='const', rho=0.7, bscale=0.5)
    yield 'random-N3', game
    # an undiscounted player with zero reference: the x-block alone
    raw = random_raw(rng, 2, 2, 2, refs='zero', rho=0.5, bscale=0.4)
    raw.players[0]['delta'] = 1.0
    yield 'undiscounted', raw.game()


LIMIT_CASES = list(_limit_cases())


@pytest.mark.parametrize('name,game', LIMIT_CASES, ids=[c[0] for c in LIMIT_CASES])
def test_limit_value_equals_lyapunov_and_simulated_cost(name, game):
    lim = limit_fne(game).require()
    x = game.x0
    value = lim.costs(x)
    lyap = stationary_costs(game, lim.K, lim.L, x)
    assert_rel(value, lyap, 1e-10, f'{name}: 1/2 x\'P*x + S*\'x + w* vs Lyapunov')
    raw = raw_from_game(game)
    stages = STAGES if np.all(game.delta < 1) else 6000
    truth = simulated_costs(raw, lambda t, z: lim.K @ z + lim.L, x, stages)
    assert_rel(value, truth, 1e-10, f'{name}: vs simulation')


# ---------------------------------------------------------------------------
# Theorem 1
# ---------------------------------------------------------------------------

def zeta_series(r, delta):
    """Sum ``sum_{t>=2} (t-1) r^(2t-3) delta^(t-1)`` term by term until the tail is negligible."""
    total, t = 0.0, 2
    while True:
        term = (t - 1) * r ** (2 * t - 3) * delta ** (t - 1)
        total += term
        if t > 10 and term <= 1e-18 * total:
            return total
        t += 1


def theta_from_paper(game, lim, eps, i):
    """Return theta^i(eps) = G11 + G21 + (phi1 + phi2) zeta^i (Theorem 1, eta = eps)."""
    nrm = lambda M: np.linalg.norm(M, 2)  # noqa: E731
    Ks = [lim.K[s] for s in game.slices]
    Bs = [pl.B for pl in game.players]
    Ds = [pl.D for pl in game.players]
    F = game.A + sum(B @ K for B, K in zip(Bs, Ks))
    G = game.C + sum(D @ K for D, K in zip(Ds, Ks))
    lam, g = nrm(F), nrm(G)
    b, d = sum(nrm(B) for B in Bs), sum(nrm(D) for D in Ds)
    q = nrm(game.players[i].Q)
    Rn = [nrm(R) for R in game.players[i].R]
    Kn = [nrm(K) for K in Ks]
    zeta = zeta_series(lam + b * eps, game.players[i].discount)
    G11 = 2 * d * eps * q * (g + d * eps)
    G21 = eps ** 2 * sum(Rn) + 2 * eps * sum(r * k for r, k in zip(Rn, Kn))
    phi1 = (b * d * eps ** 2 + (b * g + d * lam) * eps) * q * (g + d * eps)
    phi2 = (eps ** 2 * sum(r * (k * b + 1) for r, k in zip(Rn, Kn))
            + 2 * eps * sum(r * k * (k * b + 1) for r, k in zip(Rn, Kn)))
    return G11 + G21 + (phi1 + phi2) * zeta, zeta, (lam, b, d, g)


def _theorem_games():
    rng = np.random.default_rng(2024)
    out = []
    while len(out) < 30:
        N = int(rng.integers(1, 4))
        raw = random_raw(rng, N, int(rng.integers(1, 4)), int(rng.integers(1, 4)), refs='zero',
                         rho=float(rng.uniform(0.2, 0.9)), bscale=float(rng.uniform(0.2, 1.2)))
        horizons = [int(rng.integers(1, 12)) for _ in range(N)]
        out.append((raw, horizons))
    return out


def test_theorem1_bound_holds_on_random_games():
    used = 0
    for k, (raw, horizons) in enumerate(_theorem_games()):
        game = raw.game()
        lim = limit_fne(game)
        if not lim.ok:
            continue
        tb = theorem1_bound(game, horizons, limit=lim)
        assert tb.zero_reference
        # epsilon from the textbook first-stage gains K^i_1(T^i)
        K = np.vstack([textbook_fne(raw, T)[1]['K'][s] for T, s in zip(horizons, raw.rows)])
        eps = max(np.linalg.norm(K[s] - lim.K[s], 2) for s in raw.rows)
        assert tb.epsilon == pytest.approx(eps, rel=1e-8, abs=1e-14)
        if not tb.condition:
            assert np.all(np.isinf(tb.bound)) and not tb.applicable
            continue
        used += 1
        assert tb.applicable
        # J~ against an explicit simulation of the strategy (zero reference: no offsets)
        if max(abs(np.linalg.eigvals(raw.A + raw.B @ K))) < 0.97:
            truth = simulated_costs(raw, lambda t, x: K @ x, raw.x0, 1500)
            assert_rel(tb.J_tilde, truth, 1e-9, f'game {k}: J~')
        slack = 1e-12 * np.abs(tb.J) + 1e-15
        # the proof's constant: the stated one can fall short (docs/numerics.md, errata 2)
        assert np.all(tb.gap <= tb.bound_proof + slack), \
            f'game {k}: gap {tb.gap} > bound {tb.bound_proof}'
    assert used >= 15


def test_theorem1_bound_paper_game_long_horizons():
    """The bound shrinks below 1e-10 at long horizons; the reported gap must stay below it."""
    game = load_game(CONFIG / 'paper_example_zero_reference.yaml')
    lim = limit_fne(game)
    for T in (20, 40, 50, 60, 80):
        tb = theorem1_bound(game, [T, T], limit=lim)
        assert tb.applicable
        assert np.all(tb.gap <= tb.bound), f'T={T}: gap {tb.gap} > bound {tb.bound}'


def test_theorem1_epsilon_and_bound_decrease_to_zero():
    game = load_game(CONFIG / 'paper_example_zero_reference.yaml')
    lim = limit_fne(game)
    Ts = [1, 2, 3, 5, 10, 15, 20, 30, 40]
    tbs = [theorem1_bound(game, [T, T], limit=lim) for T in Ts]
    eps = np.array([tb.epsilon for tb in tbs])
    assert np.all(np.diff(eps) < 0), eps
    assert eps[-1] < 1e-9 * np.linalg.norm(lim.K, 2)
    finite = [tb for tb in tbs if tb.condition]
    assert len(finite) >= 5 and not tbs[0].condition       # eps(1) is too large for the condition
    bounds = np.array([tb.bound for tb in finite])
    assert np.all(np.diff(bounds, axis=0) < 0)
    assert np.all(bounds[-1] < 1e-7 * np.abs(finite[-1].J))


@pytest.mark.parametrize('which', ['paper', 'random-0', 'random-1', 'random-2'])
def test_theorem1_theta_expansion_and_zeta(which):
    if which == 'paper':
        game = load_game(CONFIG / 'paper_example_zero_reference.yaml')
        horizons = [5, 8]
    else:
        rng = np.random.default_rng(700 + int(which[-1]))
        _, game, _ = random_ok_game(rng, 3, 3, 2, rho=0.6, bscale=0.4)
        horizons = [3, 4, 6]
    lim = limit_fne(game)
    tb = theorem1_bound(game, horizons, limit=lim)
    assert tb.condition
    eps = tb.epsilon
    x = game.x0
    for i in range(game.N):
        theta, zeta, (lam, b, d, g) = theta_from_paper(game, lim, eps, i)
        assert (tb.lam, tb.b, tb.d, tb.g_norm) == pytest.approx((lam, b, d, g), rel=1e-12)
        assert tb.zeta[i] == pytest.approx(zeta, rel=1e-11)
        t1, t2, t3 = tb.theta[i]
        assert t1 * eps + t2 * eps ** 2 + t3 * eps ** 3 == pytest.approx(theta, rel=1e-11)
        assert tb.bound[i] == pytest.approx(0.5 * (x @ x) * theta, rel=1e-11)
    # the expansion is a polynomial with non-negative coefficients
    assert np.all(tb.theta >= 0)


# ---------------------------------------------------------------------------
# the affine part is linear in the references; K is not affected
# ---------------------------------------------------------------------------

def test_affine_part_linear_in_references():
    rng = np.random.default_rng(13)
    raw = random_raw(rng, 3, 3, 2, refs='seq', seq_len=6)
    T = 9
    one = solve_fne(raw.game(), T, all_stages=True)
    two = solve_fne(raw.scaled_references(2.0).game(), T, all_stages=True)
    zero = solve_fne(raw.scaled_references(0.0).game(), T, all_stages=True)
    np.testing.assert_allclose(two.K, one.K, rtol=1e-13, atol=0)
    np.testing.assert_allclose(two.P, one.P, rtol=1e-13, atol=0)
    np.testing.assert_allclose(zero.K, one.K, rtol=1e-13, atol=0)
    assert_rel(two.L, 2 * one.L, 1e-12, 'L')
    assert_rel(two.S, 2 * one.S, 1e-12, 'S')
    assert_rel(two.w, 4 * one.w, 1e-12, 'w (quadratic)')
    assert not np.any(zero.L) and not np.any(zero.S) and not np.any(zero.w)


# ---------------------------------------------------------------------------
# finite-horizon strategy offsets = first-stage L of the auxiliary game at t
# ---------------------------------------------------------------------------

def test_strategy_offsets_equal_auxiliary_game_first_stage_three_players():
    game = load_game(CONFIG / 'three_players.yaml')
    strat = FiniteHorizonStrategy(game)
    for t in range(1, 10):
        for i, (pl, ps) in enumerate(zip(game.players, strat.players)):
            aux = solve_fne(game, pl.horizon, t0=t)
            sl = game.slices[i]
            assert_rel(ps.offset(t), aux.L[sl], 1e-10, f'{pl.name} offset at t={t}')
            assert_rel(ps.K, aux.K[sl], 1e-12, f'{pl.name} gain')
        stacked = np.concatenate([solve_fne(game, pl.horizon, t0=t).L[game.slices[i]]
                                  for i, pl in enumerate(game.players)])
        assert_rel(strat.offsets(t), stacked, 1e-10, f'stacked offsets at t={t}')


def test_strategy_offsets_random_sequence_and_limit_player():
    rng = np.random.default_rng(14)
    raw, game, _ = random_ok_game(rng, 3, 3, 2, refs='seq', rho=0.6, bscale=0.5, seq_len=7)
    horizons = [3, 5, math.inf]
    strat = FiniteHorizonStrategy(game, horizons)
    for t in range(1, 11):
        for i, T in enumerate(horizons):
            aux = textbook_fne(raw, 300 if T == math.inf else T, t0=t)[t]
            rtol = 1e-8 if T == math.inf else 1e-10
            assert_rel(strat.players[i].offset(t), aux['L'][raw.rows[i]], rtol,
                       f'player {i} at t={t}')


# ---------------------------------------------------------------------------
# failures are reported, not hidden
# ---------------------------------------------------------------------------

C_SING = 2.9


def _coupled_game(b2=1.0, c=3.0, B=0.0):
    """N=2, n=1, p=2: det H(0) = 9 - c^2 (c = 3: singular at the last stage)."""
    return make_game([[0.5]], [[1.0], [1.0]], [
        dict(name='a', B=[[B]], D=[[1.0], [0.0]], Q=[[1, c], [c, c * c]], R={'a': 2.0},
             discount=1.0),
        dict(name='b', B=[[B * b2]], D=[[0.0], [1.0]], Q=[[c * c, c], [c, 1]], R={'b': 2.0},
             discount=0.01),
    ], x0=[1.0])


def test_singular_coupled_system_names_the_last_stage(recursion_path):
    game = make_game([[0.5]], [[1.0], [1.0]], [
        dict(name='a', B=[[0.0]], D=[[1.0], [0.0]], Q=[[1, 3], [3, 9]], R={'a': 2.0},
             discount=0.9),
        dict(name='b', B=[[0.0]], D=[[0.0], [1.0]], Q=[[9, 3], [3, 1]], R={'b': 2.0},
             discount=0.9),
    ])
    with pytest.raises(SingularCoupledSystemError, match=r'stage t=5 of the 5-stage game') as info:
        solve_fne(game, 5)
    assert info.value.stage == 5 and info.value.step == 1
    assert info.value.cond == math.inf or info.value.cond > 1e12
    with pytest.raises(SingularCoupledSystemError, match=r'stage t=1 of the 1-stage game'):
        solve_fne(game, 1)
    lim = limit_fne(game)
    assert not lim.invertible and not lim.ok
    with pytest.raises(ConvergenceError, match='no limiting FNE'):
        lim.require()


def test_singular_coupled_system_at_an_inner_stage_is_named(recursion_path):
    """H(P_{t+1}) is regular at the last stage, singular one step earlier (a textbook root)."""
    def raw_for(s):
        return raw_from_game(_coupled_game(b2=s, c=C_SING, B=1.0))

    def det_step2(s):
        raw = raw_for(s)
        P = textbook_fne(raw, 1)[1]['P']            # P_T, the input of step 2
        H = np.array([[pi['D'][:, 0] @ pi['Q'] @ pj['D'][:, 0]
                       + (pi['R'][i][0, 0] if i == j else 0.0)
                       + pi['delta'] * pi['B'][0, 0] * P[i, 0, 0] * pj['B'][0, 0]
                       for j, pj in enumerate(raw.players)] for i, pi in enumerate(raw.players)])
        return np.linalg.det(H)

    assert det_step2(1.0) > 0 > det_step2(1.5)
    s0 = brentq(det_step2, 1.0, 1.5, xtol=1e-15, rtol=4 * np.finfo(float).eps)
    game = _coupled_game(b2=s0, c=C_SING, B=1.0)
    solve_fne(game, 1)                               # the last stage alone is fine
    with pytest.raises(SingularCoupledSystemError, match=r'stage t=4 of the 5-stage game') as info:
        solve_fne(game, 5)
    assert info.value.stage == 4 and info.value.step == 2


def _scalar_game(A, B, discount, N=1):
    return make_game([[A]], [[1.0]], [dict(name=f'p{i}', B=[[B]], D=[[0.0]], Q=[[1.0]],
                                           R={f'p{i}': 1.0}, discount=discount) for i in range(N)],
                     x0=[1.0])


def test_limit_reports_iteration_cap():
    game = load_game(CONFIG / 'paper_example.yaml')
    lim = limit_fne(game, max_iter=3)
    assert not lim.converged and not lim.ok and lim.iterations == 3
    assert 'no convergence within 3 iterations' in lim.failure
    with pytest.raises(ConvergenceError,
                       match='no limiting FNE: no convergence within 3 iterations'):
        lim.require()


@pytest.mark.parametrize('N', [1, 2])
def test_limit_reports_unstable_limit(N):
    """A = 2, players that barely act or care: the recursion converges, the loop is unstable."""
    lim = limit_fne(_scalar_game(2.0, 1e-3, 0.1, N=N))
    assert lim.converged and lim.invertible and not lim.stable and not lim.ok
    assert lim.closed_loop_norm > 1.9
    with pytest.raises(ConvergenceError, match=r'not stable in the sense of Assumption 1\(iii\)'):
        lim.require()


def test_limit_reports_divergence():
    """No one acts on an unstable mode the undiscounted player pays for: P grows without bound."""
    lim = limit_fne(_scalar_game(2.0, 0.0, 1.0))
    assert not lim.converged and not lim.ok
    assert 'diverge' in lim.failure
    with pytest.raises(ConvergenceError, match='no limiting FNE: the cost matrices diverge'):
        lim.require()
    with pytest.raises(ConvergenceError):
        theorem1_bound(_scalar_game(2.0, 0.0, 1.0), [3])


# ---------------------------------------------------------------------------
# resources and imports
# ---------------------------------------------------------------------------

def test_memory_does_not_grow_with_horizon():
    game = load_game(CONFIG / 'paper_example.yaml')
    short = solve_fne(game, 10)
    peaks, fnes = {}, {}
    for T in (2000, 20000):
        tracemalloc.start()
        try:
            fnes[T] = solve_fne(game, T)
            peaks[T] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    for key in 'KLPSw':
        assert getattr(fnes[20000], key).shape == getattr(short, key).shape
    # O(1) in T: the peak is a few stages' worth of arrays, not 20000 of them
    assert peaks[20000] <= 1.5 * peaks[2000], peaks
    assert peaks[20000] < 200_000, peaks


def test_core_imports_without_rclpy():
    code = ("import sys, lqgame_ros.core, lqgame_ros.gamefile; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
