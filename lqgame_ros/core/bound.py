"""Theorem 1 of the paper: the cubic bound on the closed-loop cost gap."""

import math
from dataclasses import dataclass

import numpy as np

from .limit import limit_fne
from .strategy import FiniteHorizonStrategy, closed_loop_costs

__all__ = ['TheoremBound', 'theorem1_bound', 'zeta', 'with_caveat']


def zeta(r, delta):
    """Return ``sum_{t>=2} (t-1) r^(2t-3) delta^(t-1) = r delta / (1 - r^2 delta)^2``."""
    q = r * r * delta
    if q >= 1.0:
        return math.inf
    return r * delta / (1.0 - q) ** 2


@dataclass(frozen=True, eq=False)
class TheoremBound:
    """
    Theorem 1 quantities for given player horizons.

    Attributes
    ----------
    epsilon : float
        ``max_i ||K^i_1(T^i) - K^i*||_2``.
    lam, b, d : float
        ``||F*||_2``, ``sum_j ||B^j||_2``, ``sum_j ||D^j||_2``.
    g_norm : float
        ``||G*||_2 = ||C + sum_j D^j K^j*||_2``.
    eta : float
        The constant of ``zeta^i``; the tightest admissible choice ``eta = epsilon``.
    condition : bool
        ``lam + b epsilon < 1``.
    zero_reference : bool
        The theorem covers zero-reference games only.
    applicable : bool
        Assumption 1 holds, the condition holds and the references are zero.
    theta : ndarray, shape (N, 3)
        ``theta^{i1}, theta^{i2}, theta^{i3}`` (with ``zeta^i`` at ``eta``).
    zeta : ndarray, shape (N,)
    bound : ndarray, shape (N,)
        ``1/2 |x1|^2 theta^i(epsilon)`` (``inf`` when the condition fails).
    theta_proof, bound_proof : ndarray
        The same with ``phi_1`` as the paper's proof derives it: the
        statement of Theorem 1 drops a factor 2 that the proof's bound on
        ``G^i_{1,t}`` carries, so ``bound_proof >= bound`` is the constant the
        proof supports (docs/numerics.md, "Paper errata").
    J_tilde, J, gap : ndarray, shape (N,)
        Closed-loop cost of the finite-horizon strategy, limiting-FNE cost and
        ``|J_tilde - J|``.

    """

    horizons: tuple
    epsilon: float
    lam: float
    b: float
    d: float
    g_norm: float
    eta: float
    condition: bool
    zero_reference: bool
    applicable: bool
    theta: np.ndarray
    zeta: np.ndarray
    bound: np.ndarray
    theta_proof: np.ndarray
    bound_proof: np.ndarray
    J_tilde: np.ndarray
    J: np.ndarray
    gap: np.ndarray

    @property
    def caveat(self):
        """
        Why the bound does not apply to this game and these horizons, or ``None`` when it does.

        Every output that prints the bound prints this next to it
        (:func:`with_caveat`): a number that does not apply can lie below the gap.
        """
        if not self.condition:
            return 'lambda + b*epsilon < 1 fails at these horizons'
        if not self.zero_reference:
            return 'Theorem 1 covers zero references only'
        return None

    @property
    def stated_falls_short(self):
        """
        Return the players whose gap exceeds the stated bound, where the theorem applies.

        The statement drops a factor 2 of its proof (docs/numerics.md, "Paper
        errata"): the stated bound can lie below the gap, the proof's cannot.
        Relative tolerance 1e-9 (a gap at rounding level is not a miss).
        """
        if not self.applicable:
            return ()
        return tuple(i for i, (gap, bound) in enumerate(zip(self.gap, self.bound))
                     if gap > bound * (1 + 1e-9) + 1e-15)


def with_caveat(text, caveat):
    """Return ``'1.2e-05'`` if the bound applies, else ``'1.2e-05 (does not apply: <caveat>)'``."""
    return text if caveat is None else f'{text} (does not apply: {caveat})'


def theorem1_bound(game, horizons=None, x0=None, limit=None, strategy=None):
    """
    Evaluate Theorem 1 for the finite-horizon strategy with ``horizons``.

    Raises
    ------
    ConvergenceError
        If Assumption 1 fails (no limiting FNE to compare with).

    """
    if limit is None:
        limit = limit_fne(game)
    limit.require()
    if strategy is None:
        strategy = FiniteHorizonStrategy(game, horizons, limit=limit)
    x = game.require_x0(x0)
    N = game.N
    Kstar = [limit.K[s] for s in game.slices]
    eps = max(float(np.linalg.norm(strategy.K[s] - Kstar[i], 2)) for i,
              s in enumerate(game.slices))
    lam = float(np.linalg.norm(game.A + game.B @ limit.K, 2))
    b = sum(float(np.linalg.norm(game.B[:, s], 2)) for s in game.slices)
    d = sum(float(np.linalg.norm(game.D[:, s], 2)) for s in game.slices)
    g = float(np.linalg.norm(game.C + game.D @ limit.K, 2))
    kn = np.array([np.linalg.norm(Ki, 2) for Ki in Kstar])
    eta = eps
    condition = lam + b * eps < 1.0
    theta = np.full((N, 3), np.inf)
    theta_proof = np.full((N, 3), np.inf)
    zetas = np.full(N, np.inf)
    for i in range(N):
        q = float(np.linalg.norm(game.Q[i], 2))
        rn = np.array([np.linalg.norm(Rij, 2) for Rij in game.players[i].R])
        sR, sRK = rn.sum(), (rn * kn).sum()
        sRb, sRKb = (rn * (kn * b + 1)).sum(), (rn * kn * (kn * b + 1)).sum()
        if not condition:
            continue
        z = zetas[i] = zeta(lam + b * eta, game.delta[i])
        # theta(eps) = G11 + G21 + (f phi1 + phi2) zeta expanded in powers of eps; f = 1 as
        # stated in Theorem 1, f = 2 as the proof derives phi1 (G_{1,t} carries a factor 2)
        for out, f in ((theta, 1.0), (theta_proof, 2.0)):
            out[i] = (2 * d * q * g + 2 * sRK + z * (f * q * (b * g + d * lam) * g + 2 * sRKb),
                      2 * d * d * q + sR + z * (f * q * (b * d * g + d * (b * g + d * lam)) + sRb),
                      z * f * q * b * d * d)
    powers = np.array([eps, eps ** 2, eps ** 3])
    half_x2 = 0.5 * float(x @ x)
    bound = half_x2 * (theta @ powers) if condition else np.full(N, np.inf)
    bound_proof = half_x2 * (theta_proof @ powers) if condition else np.full(N, np.inf)
    J_tilde = closed_loop_costs(game, strategy, x)
    # J by the same exact evaluator as J_tilde: 1/2 x'P*x carries the limit iteration's
    # stopping error (~1e-12 relative), which would swamp the bound at long horizons.
    J = closed_loop_costs(game, FiniteHorizonStrategy(game, [math.inf] * N, limit=limit), x)
    zero_ref = game.zero_reference
    return TheoremBound(horizons=strategy.horizons, epsilon=eps, lam=lam, b=b, d=d, g_norm=g,
                        eta=eta,
                        condition=bool(condition), zero_reference=zero_ref,
                        applicable=bool(condition and zero_ref and limit.ok), theta=theta,
                        zeta=zetas,
                        bound=bound, theta_proof=theta_proof, bound_proof=bound_proof,
                        J_tilde=J_tilde, J=J, gap=np.abs(J_tilde - J))
