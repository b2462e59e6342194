"""
Games the benchmarks play: the shipped ones and generated ones.

The shipped games are found as an installed package finds them.
"""

import numpy as np

from ..core import make_game
from ..resources import config_path

__all__ = ['shipped', 'random_game', 'four_player_game', 'varying_paper_game']


def shipped(name):
    """
    Return the path (str) of a game shipped with the package (``'paper_example.yaml'``).

    Raises
    ------
    FileNotFoundError
        If no checkout or install holds it.

    """
    path = config_path(name)
    if path is None:
        raise FileNotFoundError(
            f'{name}: not found in the package\'s config directories; reinstall lqgame_ros')
    return str(path)


def random_game(n, N, m, seed=0):
    """Return a random stable-ish game with p = max(1, n // 2) outputs (used for scaling runs)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    p = max(1, n // 2)
    C = rng.standard_normal((p, n)) / np.sqrt(n)
    players = []
    for i in range(N):
        players.append(dict(name=f'p{i + 1}', B=0.3 * rng.standard_normal((n, m)),
                            D=0.1 * rng.standard_normal((p, m)), Q=np.eye(p),
                            R={f'p{i + 1}': np.eye(m)}, discount=0.95, reference=np.ones(p)))
    return make_game(A, C, players, name=f'random_n{n}_N{N}_m{m}')


def four_player_game(path, horizons=(5, 10, 20, 40)):
    """Write a 4-player game to ``path`` (n=4, one input each, constant references, finite T)."""
    from ..gamefile import dumps_game
    game = random_game(4, 4, 1, seed=5).with_x0([1.0, -0.5, 0.8, 0.2])
    game = game.with_horizons(dict(zip(game.names, horizons)))
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(dumps_game(game))
    return path


def varying_paper_game(path, length=2000):
    """Return the paper example with time-varying references of ``length`` stages (each player)."""
    import yaml
    with open(shipped('paper_example.yaml'), encoding='utf-8') as fh:
        data = yaml.safe_load(fh)
    for k, pl in enumerate(data['players']):
        base = np.asarray(pl.get('reference', [1.0, 1.0]), dtype=float)
        t = np.arange(length)[:, None]
        pl['reference'] = {'sequence': (base + 0.5 * np.sin(0.01 * (k + 1) * t)).round(6).tolist()}
    data['name'] = 'paper_example_varying'
    with open(path, 'w', encoding='utf-8') as fh:
        yaml.safe_dump(data, fh)
    return path
