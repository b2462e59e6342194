"""
The run options of authentication and noise (RunConfig), ROS-free.

What the nodes get, and refusals.
"""

import os

import pytest

from runtime_helpers import PAPER

from lqgame_ros.launcher.errors import RunConfigError
from lqgame_ros.core.noise import parse_noise
from lqgame_ros.launcher import RunConfig
from lqgame_ros.protocol.auth import write_key_file


@pytest.mark.parametrize('noise, text', [
    (0.05, '0.05'), ('0.05', '0.05'), ([0.1, 0.2, 0.3], '[0.1,0.2,0.3]'),
    ('0.1,0.2,0.3', '0.1,0.2,0.3'),
    ([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]], '[1.0,0.0,0.0,0.0,2.0,0.0,0.0,0.0,3.0]'),
])
def test_noise_reaches_the_plant_in_a_form_it_reads(noise, text):
    cfg = RunConfig(PAPER, 10, noise=noise, seed=4)
    params = cfg.plant_params('result.json', 'r1')
    assert params['noise'] == text and params['seed'] == '4'
    import yaml
    value = yaml.safe_load(text)  # how ROS reads -p noise:=<text>
    assert parse_noise(value, 3).cov.shape == (3, 3)


@pytest.mark.parametrize('noise, fragment', [
    (-1.0, 'noise'), ([0.1, 0.2], 'noise'), ('a,b', 'noise'),
    ([[1.0, 2.0, 0], [0, 1.0, 0], [0, 0, 1.0]], 'noise'),
])
def test_bad_noise_is_refused_before_the_run(noise, fragment):
    with pytest.raises(RunConfigError) as err:
        RunConfig(PAPER, 10, noise=noise)
    assert str(err.value).startswith(f'{fragment}: ') and '\n' not in str(err.value)


def test_key_file_options(tmp_path):
    assert not RunConfig(PAPER, 10).authenticated and RunConfig(PAPER, 10,
                                                                authenticate=True).authenticated
    key = tmp_path / 'run.key'
    write_key_file(key)
    cfg = RunConfig(PAPER, 10, key_file=key)
    assert cfg.authenticated
    for params in (cfg.plant_params('r.json', 'r1'), cfg.player_params('p1', 'r1'), RunConfig(
            PAPER, 10, key_file=key, record=tmp_path / 'rec').recorder_params('r1')):
        assert params['key_file'] == str(key)
    with pytest.raises(RunConfigError, match='no such file'):
        RunConfig(PAPER, 10, key_file=tmp_path / 'none.key')
    os.chmod(key, 0o644)
    with pytest.raises(RunConfigError, match=f'chmod 600 {key}'):
        RunConfig(PAPER, 10, key_file=key)


def test_lqgame_key_writes_a_private_key_once(tmp_path, capsys):
    import json

    from lqgame_ros import cli
    from lqgame_ros.protocol.auth import read_key_file
    path = tmp_path / 'run.key'
    assert cli.main(['key', str(path), '--json']) == 0
    assert json.loads(capsys.readouterr().out) == {'key_file': str(path), 'mode': '0600'}
    assert oct(os.stat(path).st_mode & 0o777) == '0o600' and len(read_key_file(path)) == 32
    before = path.read_text()
    assert cli.main(['key', str(path)]) == 2  # never overwrites a key
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'already exists' in err[0] and path.read_text() == before
    assert cli.main(['key', str(tmp_path / 'no' / 'dir' / 'k')]) == 2
    assert 'cannot create it' in capsys.readouterr().err


def test_a_game_object_is_a_run_option():
    """``run(game, ...)`` takes a Game: the config's game is it, with the run's horizons."""
    from lqgame_ros.gamefile import load_game
    game = load_game(PAPER)
    cfg = RunConfig(game, 10, horizons={'p2': 8}, noise=0.1)
    assert cfg.game.horizons == (game.horizons[0], 8) and cfg.base_game is game


@pytest.mark.parametrize('options', [
    dict(game_file=['x'] * 500), dict(game_file=PAPER, stages='9' * 500),
    dict(game_file=PAPER, on_timeout='h' * 500), dict(game_file=PAPER, x0=['a' * 500]),
    dict(game_file=PAPER, horizons=['p' * 500]), dict(game_file=PAPER, domain_id=10 ** 500),
    dict(game_file=PAPER, external_players=['q' * 500]), dict(game_file=PAPER, seed=[1] * 500),
])
def test_errors_never_print_a_whole_object(options):
    options.setdefault('stages', 10)
    with pytest.raises(RunConfigError) as err:
        RunConfig(**options)
    assert len(str(err.value)) < 300, str(err.value)


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_run_takes_a_game_object(tmp_path):
    """The README's ``run(game, ...)``: the nodes play the in-memory game, edited after loading."""
    import dataclasses

    import numpy as np

    from lqgame_ros.core import FiniteHorizonStrategy, simulate
    from lqgame_ros.gamefile import load_game
    from lqgame_ros.launcher import run
    base = load_game(PAPER)
    game = dataclasses.replace(base, A=base.A * 0.9, name='edited')   # not the file's game
    res = run(game, 12, horizons={'p1': 3, 'p2': 'inf'}, record=str(tmp_path / 'rec'), timeout=200)
    assert res.ok, (res.errors, res.faults)
    played = game.with_horizons({'p1': 3, 'p2': 'inf'})
    traj = simulate(played, FiniteHorizonStrategy(played), 12)
    for i, name in enumerate(game.names):
        assert np.isclose(res.costs[name], traj.cost[i], rtol=1e-9, atol=0)


def test_every_option_reaches_the_cli_the_nodes_and_the_spec_from_its_declaration():
    """
    Each RunConfig field: its lqgame run option, the node parameters it feeds.

    The nodes' tables name it with the same default; and, declared spec=True, an experiment spec
    key.
    """
    import argparse
    import dataclasses

    from lqgame_ros.cli import build_parser
    from lqgame_ros.experiment.spec import RUN_OPTIONS, SPEC_KEYS
    from lqgame_ros.runtime import player, plant, recorder
    tables = {'plant': plant.PARAMETERS, 'player': player.PARAMETERS,
              'recorder': recorder.PARAMETERS}
    run_parser = next(a for a in build_parser()._actions
                      if isinstance(a, argparse._SubParsersAction)).choices['run']
    dests = {a.dest: a for a in run_parser._actions}
    fields = [f for f in dataclasses.fields(RunConfig) if f.name != 'via']
    for f in fields:
        meta = f.metadata
        if meta['cli']:   # the CLI option, with the declared help
            assert f.name in dests and dests[f.name].help == meta['help'], f.name
            flag = RunConfig.flag(f.name)
            assert flag is None or flag in dests[f.name].option_strings, f.name
        else:
            assert f.name not in dests, f.name
        for node in meta['nodes']:   # the node parameter, with the same default
            param = meta['param'] or f.name
            declared = {p.name: p for p in tables[node]}
            assert param in declared, (f.name, node)
            if f.default not in (None, dataclasses.MISSING) and not isinstance(f.default, bool):
                assert declared[param].default == f.default, (f.name, node,
                                                              declared[param].default)
        if meta.get('spec'):   # the experiment spec key, with the declared help
            assert f.name in RUN_OPTIONS and SPEC_KEYS[f.name] == (False, meta['help']), f.name
    assert set(RUN_OPTIONS) == {f.name for f in fields if f.metadata.get('spec')}
