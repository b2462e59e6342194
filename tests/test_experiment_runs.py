"""
``lqgame experiment`` through the ROS runtime.

a 2 x 2 horizon grid of the paper example, its rerun, a seeded noisy cell, and a player killed
mid-run under on_timeout=hold.
"""

import json
import os

import numpy as np
import pytest
import yaml

from runtime_helpers import PAPER, played_costs, read_rosbags, rel_close

from lqgame_ros import cli
from lqgame_ros.core import Disturbance, FiniteHorizonStrategy, nash_gap, simulate, simulate_noisy
from lqgame_ros.gamefile import load_game
from lqgame_ros.protocol.evaluate import evaluate

pytestmark = pytest.mark.ros

STAGES = 60
GRID = {'p1': [3, 8], 'p2': [2, 8]}


def _write(path, **data):
    path.write_text(yaml.safe_dump({'game': str(PAPER), 'stages': STAGES, **data}))
    return path


def _cli(capsys, *argv):
    code = cli.main(['experiment', *map(str, argv), '--json'])
    out = capsys.readouterr()
    return code, json.loads(out.out), out.err


@pytest.fixture(scope='module')
def grid(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('grid')
    spec = _write(tmp / 'grid.yaml', horizons=GRID, output='out')
    from lqgame_ros.experiment import load_spec, run_experiment
    res = run_experiment(load_spec(spec), jobs=2)
    return spec, res


@pytest.mark.timeout(300)
def test_every_cell_records_the_finite_horizon_costs(grid):
    _spec, res = grid
    game = load_game(PAPER)
    assert res.ran == 4 and res.skipped == 0 and res.runs_per_minute > 0
    assert [r['horizons'] for r in res.rows] == [{'p1': a, 'p2': b} for a in GRID['p1']
                                                 for b in GRID['p2']]
    for row in res.rows:
        assert row['ok'] and row['outcome'] == 'completed' and row['stages'] == STAGES, row
        h = row['horizons']
        g = game.with_horizons(h)
        truth = simulate(g, FiniteHorizonStrategy(g, h), STAGES).cost
        for i, name in enumerate(game.names):
            assert rel_close(row['costs'][name], truth[i], 1e-9), (h, name, row['costs'][name],
                                                                   truth[i])
        gap = nash_gap(g)
        assert row['epsilon'] == pytest.approx(gap.epsilon, rel=1e-12)
        assert evaluate(row['record']).stages == STAGES
    out = res.output
    with open(os.path.join(out, 'results.json')) as fh:
        data = json.load(fh)
    assert [r['costs'] for r in data['runs']] == [r['costs'] for r in res.rows]
    assert open(os.path.join(out, 'results.csv')).read().count('\n') == 5
    from lqgame_ros.experiment import load_spec, write_heatmap
    heatmap = write_heatmap(load_spec(_spec), res.rows)   # the command line writes it
    assert open(heatmap, 'rb').read(8) == b'\x89PNG\r\n\x1a\n'


@pytest.mark.timeout(120)
def test_a_rerun_skips_every_finished_cell(grid, capsys):
    spec, res = grid
    code, payload, _err = _cli(capsys, spec)
    assert code == 0
    assert payload['ran'] == 0 and payload['skipped'] == 4 and payload['runs_per_minute'] is None
    assert [r['costs'] for r in payload['runs']] == [r['costs'] for r in res.rows]
    assert {'horizons', 'costs', 'analytic_costs', 'gap', 'ok'} <= set(payload['runs'][0])


@pytest.mark.timeout(300)
def test_a_seeded_noisy_cell_reproduces_and_a_killed_player_is_held(tmp_path, capsys):
    faults = [None, {'player': 'p2', 'stage': 20, 'action': 'kill'}]
    spec = _write(tmp_path / 'noisy.yaml', horizons={'p1': [3], 'p2': [8]}, seeds=[7],
                  noise=[0.05],
                  # paced: the kill lands mid-run
                  on_timeout=['hold'], faults=faults, rate_hz=30, output='a')
    code, first, err = _cli(capsys, spec)
    noisy, killed = first['runs']
    # a player late by half a period (17 ms) on a loaded machine is held: a fault of its own
    assert all(f['reason'] == 'late' and f['policy'] == 'hold'
               for row in (noisy, killed) for f in row['faults'])
    assert noisy['stages'] == STAGES and noisy['fault'] is None and noisy['seed'] == 7, err
    assert noisy['ok'] or noisy['faults'], noisy
    assert noisy['expected_costs'] and all(np.isfinite(v)
                                           for v in noisy['expected_costs'].values())
    assert killed['fault'] == faults[1] and 20 <= killed['fault_injected_at'] < STAGES, killed
    assert killed['outcome'] == 'completed_with_faults' and not killed['ok'] and killed[
        'stages'] == STAGES
    held = {f['stage'] for f in killed['faults'] if f['player'] == 'p2'}
    first_held = STAGES
    while first_held - 1 in held:
        first_held -= 1
    # from the kill on, to the end, one line
    assert STAGES in held and first_held > 20, killed['faults']
    p2_lines = [line for line in killed['fault_ranges'] if line.startswith('p2 ')]
    assert f'stages {first_held}-{STAGES}' in p2_lines[-1], p2_lines
    # a fault cell that completed with its faults is what was asked for; a late player in the
    # other is a fault nobody asked for, and the command says so
    assert code == (0 if noisy['ok'] else 1), err
    again = _write(tmp_path / 'again.yaml', horizons={'p1': [3], 'p2': [8]}, seeds=[7, 8],
                   noise=[0.05],
                   on_timeout=['hold'], output='b', reuse_players=True)
    code, second, err = _cli(capsys, again, '--jobs', '1')
    assert code == 0, err
    seven, eight = second['runs']
    if not noisy['faults']:
        assert seven['costs'] == noisy['costs']  # the same seed: the same run, exactly
    # one worker: its players re-bound to the second run
    assert eight['players_kept'] == ['p1', 'p2']
    game = load_game(PAPER).with_horizons({'p1': 3, 'p2': 8})
    strategy = FiniteHorizonStrategy(game, {'p1': 3, 'p2': 8})
    for row in (seven, eight):
        truth = simulate_noisy(game, strategy,
                               Disturbance(game, 0.05, seed=row['seed']).samples(STAGES)).cost
        for i, name in enumerate(game.names):
            assert rel_close(row['costs'][name], truth[i], 1e-9), (row['seed'], name)
    # the paced run as played: its late stages (if any) held
    truth = played_costs(game, {'p1': 3, 'p2': 8}, STAGES, noisy['faults'],
                         Disturbance(game, 0.05, seed=7).samples(STAGES))
    assert rel_close([noisy['costs'][n] for n in game.names], [truth[n] for n in game.names],
                     1e-9)
    assert seven['costs'] != eight['costs']


@pytest.mark.timeout(300)
def test_a_paused_player_comes_back(tmp_path, capsys):
    """
    SIGSTOP for 0.7 s at stage 10 of a 30 Hz run, on_timeout=zero.

    Late stages, then p2 answers again.
    """
    fault = {'player': 'p2', 'stage': 10, 'action': 'pause', 'seconds': 0.7}
    spec = _write(tmp_path / 'pause.yaml', horizons={'p1': [3], 'p2': [8]}, on_timeout=['zero'],
                  faults=[fault],
                  rate_hz=30, output='out')
    code, payload, err = _cli(capsys, spec)
    row, = payload['runs']
    assert code == 0, err
    assert row['fault'] == fault and row['fault_injected_at'] >= 10
    assert row['outcome'] == 'completed_with_faults' and row['stages'] == STAGES
    late = [f['stage'] for f in row['faults'] if f['player'] == 'p2']
    assert late and all(f['policy'] == 'zero' for f in row['faults'])
    # p1 on a stage p2 missed too (a stopped process can hold Fast DDS's shared memory:
    # docs/reliability.md), else now and then late by half a period on a loaded machine
    p1 = [f for f in row['faults'] if f['player'] != 'p2']
    assert all(f['reason'] == 'late' for f in p1), p1
    assert len([f for f in p1 if f['stage'] not in late]) <= STAGES // 10, row['faults']
    assert late[0] > 10 and late[-1] < STAGES, late  # p2 answered again before the end


@pytest.mark.timeout(300)
def test_kept_players_serve_authenticated_runs(tmp_path, capsys):
    """reuse_players with authenticate: one pool key signs every run; the players re-bind."""
    spec = _write(tmp_path / 'auth.yaml', horizons={'p1': [3], 'p2': [8]}, seeds=[7, 8],
                  noise=[0.05], output='out', reuse_players=True, authenticate=True)
    code, payload, err = _cli(capsys, spec, '--jobs', '1')
    assert code == 0, err
    first, second = payload['runs']
    assert first['ok'] and second['ok'], (first['errors'], second['errors'])
    assert first['players_kept'] == [] and second['players_kept'] == ['p1', 'p2']
    game = load_game(PAPER).with_horizons({'p1': 3, 'p2': 8})
    strategy = FiniteHorizonStrategy(game, {'p1': 3, 'p2': 8})
    for row in (first, second):
        truth = simulate_noisy(game, strategy,
                               Disturbance(game, 0.05, seed=row['seed']).samples(STAGES)).cost
        for i, name in enumerate(game.names):
            assert rel_close(row['costs'][name], truth[i], 1e-9), (row['seed'], name)
        info = evaluate(row['record'])
        assert info.stages == STAGES and info.authenticated, row['record']
        # kept players say they stay (the plant and the recorder do not wait for them to leave)
        _conns, msgs = read_rosbags(row['record'])
        hellos = {(h['player'], h.get('node'), h.get('stays')) for h in
                  (json.loads(m.data) for topic, _t, m in msgs if topic == '/lqgame/hello')}
        assert hellos == {('p1', 'lqgame_player_p1', True), ('p2', 'lqgame_player_p2', True)}
