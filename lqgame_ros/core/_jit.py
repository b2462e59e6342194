"""
Compiled backward recursion (optional: needs numba).

The numpy step (:func:`lqgame_ros.core.riccati.step_value`) spends most of
its time in Python overhead for small state sizes (about 25 numpy calls per
stage for arrays of a few entries) and, for states of about a hundred, in
element-wise passes numpy cannot fuse. This module runs many stages of the
same recursion (the same augmented-value formulas, see
:class:`~lqgame_ros.core.riccati.Consts`) in one compiled loop: every
product by explicit loops for small games, BLAS products on blocks in place
and one fused pass per player for larger ones.

Differences from the numpy step, both deliberate:

* ``H`` is factored by an unblocked LU with partial pivoting written here
  (LAPACK's ``dgetrf`` on the numpy path; the same algorithm for these sizes);
* the reciprocal condition number is exact (``1 / (||H||_1 ||H^-1||_1)`` from
  the factors) instead of LAPACK's ``dgecon`` estimate, which is at least as
  large; so this path flags a singular ``H`` no later than the numpy path.

numba is imported on first use only: its import and the load of the cached
machine code cost about 0.25 s per process (the first compile, once per
checkout, about 10 s), which pays off only from about ten thousand stages of
a small game (see :func:`use_for`). The kernels are in :mod:`._jit_kernels`.
"""

import os

import numpy as np

__all__ = ['available', 'use_for', 'run']

# Loading numba and its cached machine code takes about 0.25 s; the numpy step
# of a small game about 20 us: fewer stages than this are faster on numpy in
# a process that has not loaded numba yet.
MIN_STAGES = 10000
# Up to this augmented state size n+1 and control size M the compiled loop
# forms every product itself; above it BLAS does the n x n products.
MAX_SIZE = 16
# A larger game loads numba once its recursion has at least this much work,
# counted as N (n+1)^3 per stage: about 1 s of the numpy step here (n = 100,
# N = 4: 0.5 ms a stage, 2000 stages), where the compiled loop's 1.4-1.7x
# has paid for the load several times over.
MIN_WORK = 8e9

OK, SINGULAR, NONFINITE = 0, 1, 2

_kernel = None
_failed = False


def available():
    """Whether numba can be imported (and ``LQGAME_ROS_JIT`` is not ``0``)."""
    global _failed
    if _kernel is not None:
        return True
    if _failed or os.environ.get('LQGAME_ROS_JIT', '1') == '0':
        return False
    try:
        _compile()
    except ImportError:
        _failed = True
        return False
    return True


def use_for(game, stages):
    """
    Whether the compiled path should run ``stages`` stages of ``game``.

    Once numba is loaded in this process, always. Before that only where
    loading it pays: a small game (n+1 and M at most :data:`MAX_SIZE`, where
    the compiled loop is about 40x faster than numpy) over at least
    :data:`MIN_STAGES` stages; a larger game (1.4-1.7x faster at n = 100: the
    same BLAS products, on blocks in place, the element-wise passes fused)
    from :data:`MIN_WORK`, about a second of numpy work.
    ``LQGAME_ROS_JIT=0`` turns the compiled path off, ``LQGAME_ROS_JIT=always``
    uses it for every game (tests and benchmarks use both).
    """
    mode = os.environ.get('LQGAME_ROS_JIT', '1')
    if mode == '0':
        return False
    if mode != 'always' and _kernel is None:
        if game.n + 1 <= MAX_SIZE and game.M <= MAX_SIZE:
            if stages < MIN_STAGES:
                return False
        elif stages * game.N * (game.n + 1) ** 3 < MIN_WORK:
            return False
    return available()


def run(c, V, stages, keep_all, rcond_singular, rcond_warn, keep_steps=None):
    """
    Run ``stages`` backward steps from the augmented value ``V`` with constant references.

    Parameters
    ----------
    c : riccati.Consts
        With the reference already applied (``c.with_reference(l)``).
    V : ndarray, shape (N, n+1, n+1)
        Value at the last stage + 1; not modified.
    stages : int
        How many backward steps to run.
    keep_all : int
        0: only the last step; 1: also every step's ``[K L]``; 2: every
        step's ``[K L]`` and ``V`` (memory O(stages)); 3: ``[K L]`` at the
        steps in ``keep_steps`` only (memory O(len(keep_steps))).
    keep_steps : array_like of int, optional
        Sorted step numbers (1-based) for ``keep_all=3``.
    rcond_singular, rcond_warn : float
        Thresholds of the numpy path.

    Returns
    -------
    dict
        ``V`` (N, n+1, n+1) and ``KL`` (M, n+1) of the last step done;
        ``KL_all``, ``V_all`` (steps done first) when ``keep_all``; ``done``
        steps done; ``code`` OK / SINGULAR / NONFINITE for step ``done + 1``
        with ``rcond`` there; ``warn_step`` (0 if none) and ``warn_rcond``
        for the first step with ``rcond < rcond_warn``.

    """
    kernel = _compile()
    g = c.game
    n1, M = g.n + 1, g.M
    steps = np.asarray(keep_steps if keep_all == 3 else [0], dtype=np.int64)
    KL_all = np.empty((steps.size if keep_all == 3 else stages if keep_all else 1, M, n1))
    V_all = np.empty((stages if keep_all == 2 else 1, g.N, n1, n1))
    Vw = np.array(V, dtype=float, order='C')
    stats = np.zeros(4)
    loop = kernel.recursion_small if n1 <= MAX_SIZE and M <= MAX_SIZE else kernel.recursion_blas
    starts = np.array([s.start for s in g.slices] + [M], dtype=np.int64)
    arrays = map(np.ascontiguousarray, (c.Aaug, c.Baug, c.BdT, starts, c.own.astype(np.int64),
                                        c.Hc, c.rhs_c,
                                        c.W_half, c.CQD, c.CQC_half, c.dhalf[:, 0, 0]))
    done, code = loop(*arrays, Vw, int(stages), int(keep_all),
                      float(rcond_singular), float(rcond_warn), steps, KL_all, V_all, stats)
    out = dict(done=int(done), code=int(code), rcond=float(stats[0]), warn_step=int(stats[1]),
               warn_rcond=float(stats[2]), V=Vw)
    if keep_all == 3:
        out['KL_all'] = KL_all[:np.searchsorted(steps, done, side='right')]
        out['KL'] = None
    elif keep_all:
        out['KL_all'] = KL_all[:done]
        out['KL'] = KL_all[done - 1] if done else None
    else:
        out['KL'] = KL_all[0] if done else None
    if keep_all == 2:
        out['V_all'] = V_all[:done]
    return out


def _compile():
    global _kernel
    if _kernel is None:
        from . import _jit_kernels
        _kernel = _jit_kernels
    return _kernel
