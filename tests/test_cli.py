"""The analysis CLI (docs/cli.md): JSON keys, values consistent with the core, exit codes."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from runtime_helpers import cli_json, cli_main, PAPER, THREE, ZERO

import lqgame_ros
from lqgame_ros import cli
from lqgame_ros.core import limit_fne, solve_fne, theorem1_bound
from lqgame_ros.gamefile import load_game

PAPER_J = {'p1': 38.784, 'p2': 17.050}
PLAYER_KEYS = {'K', 'L', 'P', 'S', 'w', 'cost'}


run, run_json = cli_main, cli_json


@pytest.mark.parametrize('path,T', [(PAPER, 20), (PAPER, 1), (THREE, 7)])
def test_solve_json_matches_core(capsys, path, T):
    data = run_json(capsys, 'solve', path, '--horizon', T)
    game = load_game(path)
    fne = solve_fne(game, T)
    cost = fne.costs()
    assert data['horizon'] == T
    assert set(data['players']) == set(game.names)
    for i, name in enumerate(game.names):
        block = data['players'][name]
        assert PLAYER_KEYS <= set(block)
        sl = game.slices[i]
        np.testing.assert_allclose(block['K'], fne.K[sl], rtol=1e-14, atol=0)
        np.testing.assert_allclose(block['L'], fne.L[sl], rtol=1e-14, atol=0)
        np.testing.assert_allclose(block['P'], fne.P[i], rtol=1e-14, atol=0)
        np.testing.assert_allclose(block['S'], fne.S[i], rtol=1e-14, atol=0)
        assert block['w'] == pytest.approx(fne.w[i], rel=1e-14)
        assert block['cost'] == pytest.approx(cost[i], rel=1e-14)
        assert np.asarray(block['K']).shape == (game.m[i], game.n)


def test_solve_x0_override(capsys):
    data = run_json(capsys, 'solve', PAPER, '--horizon', 5, '--x0', '1,0,0')
    fne = solve_fne(load_game(PAPER), 5)
    for i, name in enumerate(('p1', 'p2')):
        expect = 0.5 * fne.P[i][0, 0] + fne.S[i][0] + fne.w[i]
        assert data['players'][name]['cost'] == pytest.approx(expect, rel=1e-13)


def test_limit_json_matches_paper_and_core(capsys):
    data = run_json(capsys, 'limit', PAPER)
    for key in ('converged', 'iterations', 'closed_loop_norm', 'spectral_radius', 'nash_residual',
                'players'):
        assert key in data
    assert data['converged'] is True
    lim = limit_fne(load_game(PAPER))
    assert data['iterations'] == lim.iterations
    assert data['closed_loop_norm'] == pytest.approx(lim.closed_loop_norm, rel=1e-14)
    assert data['spectral_radius'] <= data['closed_loop_norm'] < 1
    assert data['nash_residual'] < 1e-10
    for i, name in enumerate(('p1', 'p2')):
        block = data['players'][name]
        assert PLAYER_KEYS <= set(block)
        assert abs(block['cost'] - PAPER_J[name]) <= 5e-3
        np.testing.assert_allclose(block['K'], lim.K[i:i + 1], rtol=1e-14)


def test_sweep_json_converges_to_limit(capsys):
    data = run_json(capsys, 'sweep', PAPER, '--horizons', '1:50')
    assert data['horizons'] == list(range(1, 51))
    for name in ('p1', 'p2'):
        block = data['players'][name]
        assert set(block) >= {'K', 'L', 'cost'}
        assert len(block['K']) == len(block['L']) == len(block['cost']) == 50
        J = data['limit'][name]['cost']
        assert abs(J - PAPER_J[name]) <= 5e-3
        gaps = np.abs(np.array(block['cost']) - J) / J
        assert gaps[-1] < 1e-6
        assert gaps[-1] < 1e-3 * gaps[4]
    # K of the sweep is the stage-1 gain of each T-stage game
    game = load_game(PAPER)
    np.testing.assert_allclose(data['players']['p2']['K'][9], solve_fne(game, 10).K[1:2],
                               rtol=1e-12)


def test_sweep_step_and_list(capsys):
    assert run_json(capsys, 'sweep', PAPER, '--horizons', '2:20:6')['horizons'] == [2, 8, 14, 20]
    assert run_json(capsys, 'sweep', PAPER, '--horizons', '3,1,7')['horizons'] == [1, 3, 7]


def test_bound_json(capsys):
    data = run_json(capsys, 'bound', ZERO, '--horizon', 'p1=10', '--horizon', 'p2=12')
    for key in ('epsilon', 'lambda', 'b', 'd', 'applicable', 'players'):
        assert key in data
    assert data['applicable'] is True
    game = load_game(ZERO)
    tb = theorem1_bound(game, [10, 12])
    assert data['epsilon'] == pytest.approx(tb.epsilon, rel=1e-14)
    assert data['lambda'] == pytest.approx(tb.lam, rel=1e-14)
    assert (data['b'], data['d']) == pytest.approx((tb.b, tb.d), rel=1e-14)
    assert 0 < data['lambda'] + data['b'] * data['epsilon'] < 1
    for i, name in enumerate(game.names):
        block = data['players'][name]
        assert len(block['theta']) == 3 and all(t >= 0 for t in block['theta'])
        assert block['bound'] == pytest.approx(tb.bound[i], rel=1e-14)
        assert block['gap'] == pytest.approx(tb.gap[i], rel=1e-12, abs=1e-15)
        assert block['gap'] <= block['bound']


def test_bound_not_applicable_reports_inf(capsys):
    """At T = 1 the condition lambda + b eps < 1 fails: the bound is infinite, not a number."""
    data = run_json(capsys, 'bound', ZERO, '--horizon', 'p1=1', '--horizon', 'p2=1')
    assert data['applicable'] is False
    assert data['players']['p1']['bound'] == 'inf'
    assert data['players']['p1']['theta'] == ['inf'] * 3


def test_bound_nonzero_reference_not_applicable(capsys):
    data = run_json(capsys, 'bound', PAPER)
    assert data['applicable'] is False and data['zero_reference'] is False


@pytest.mark.parametrize('argv', [
    ['solve', PAPER, '--horizon', '4'],
    ['limit', PAPER],
    ['sweep', PAPER, '--horizons', '1:5'],
    ['bound', ZERO],
    ['solve', THREE, '-T', '3'],
])
def test_human_output_names_players(capsys, argv):
    code, out, err = run(capsys, *argv)
    assert code == 0, err
    assert not out.lstrip().startswith('{')
    names = load_game(argv[1]).names
    for name in names:
        assert name in out
    assert 'Traceback' not in out + err


def test_human_limit_shows_paper_costs(capsys):
    code, out, _ = run(capsys, 'limit', PAPER)
    assert code == 0
    assert '38.78' in out and '17.04' in out


def test_init_writes_loadable_game(tmp_path, capsys):
    target = tmp_path / 'mine.yaml'
    code, out, err = run(capsys, 'init', 'mine', '--output', target)
    assert code == 0, err
    assert out.strip() == str(target)
    game = load_game(target)
    assert game.name == 'mine' and game.N >= 1 and game.x0 is not None
    # the template solves, and its limit exists
    assert run_json(capsys, 'solve', target, '--horizon', 3)['horizon'] == 3
    assert run_json(capsys, 'limit', target)['converged'] is True
    # refuses to overwrite without --force
    code, _, err = run(capsys, 'init', 'mine', '--output', target)
    assert code == 2 and len(err.splitlines()) == 1
    assert (
        err
        == f'lqgame init: {target} exists; pass --force to overwrite it, '
        'or choose another --output\n'
    )
    assert run(capsys, 'init', 'mine', '--output', target, '--force')[0] == 0


def test_init_default_path_and_bad_name(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert run(capsys, 'init', 'demo_1')[0] == 0
    assert load_game(tmp_path / 'demo_1.yaml').name == 'demo_1'
    code, _, err = run(capsys, 'init', '9lives')
    assert code == 2 and err.startswith('lqgame init: error: NAME: ') and len(
        err.splitlines()) == 1
    assert not (tmp_path / '9lives.yaml').exists()


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(['--version'])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f'lqgame_ros {lqgame_ros.__version__}'


def test_version_console_script():
    exe = Path(sys.executable).with_name('lqgame')
    cmd = [str(exe)] if exe.exists() else [sys.executable, '-m', 'lqgame_ros.cli']
    proc = subprocess.run(cmd + ['--version'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert proc.stdout.strip() == f'lqgame_ros {lqgame_ros.__version__}'


def _scalar_game_file(tmp_path, A, B, discount, name='bad'):
    data = {'name': name, 'A': [[A]], 'C': [[1.0]], 'x0': [1.0], 'players': [
        {'name': 'p1', 'B': [[B]], 'D': [[0.0]], 'Q': [[1.0]], 'R': {'p1': 1.0},
         'discount': discount}]}
    path = tmp_path / f'{name}.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


NOT_STABLE_HINT = (
    '; discounts closer to 1, or larger Q relative to R, often give a stabilising equilibrium'
)
DIVERGE_HINT = ("; the costs grow without bound, often an unstable mode of A that no player's B "
                "can steer; "
                'check A and B, or lower the discounts (that bounds the costs but may not '
                'stabilise the loop)')


@pytest.mark.parametrize('A,B,discount,why,hint', [
    (2.0, 1e-3, 0.1, 'not stable: ||A + sum_j B^j K^j*||_2 = 2 >= 1 (spectral radius 2)',
     NOT_STABLE_HINT),                       # converges, loop unstable
    (2.0, 0.0, 1.0, 'diverge', DIVERGE_HINT),  # P grows without bound
])
def test_limit_exit_1_when_assumption_1_fails(tmp_path, capsys, A, B, discount, why, hint):
    path = _scalar_game_file(tmp_path, A, B, discount)
    code, out, err = run(capsys, 'limit', path, '--json')
    assert code == 1
    data = json.loads(out)
    assert data['converged'] is False or data['closed_loop_norm'] >= 1
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith('lqgame limit: Assumption 1 fails: ')
    assert why in lines[0]
    assert lines[0].endswith(hint), lines[0]
    # bound needs the limit: the same hint after its numerical failure
    code, _, err = run(capsys, 'bound', path)
    assert code == 1 and len(err.splitlines()) == 1 and err.rstrip().endswith(hint), err
    code, out, err = run(capsys, 'limit', path)
    assert code == 1 and 'NO' in out and len(err.splitlines()) == 1


def test_limit_exit_1_on_iteration_cap(capsys):
    code, out, err = run(capsys, 'limit', PAPER, '--max-iter', '3', '--json')
    assert code == 1
    assert json.loads(out)['converged'] is False
    assert 'no convergence within 3 iterations' in err and len(err.splitlines()) == 1
    assert err.rstrip().endswith('; the iteration may be slow (try a larger --max-iter than 3, or '
                                 'a looser --rtol) '
                                 'or have no limit; smaller discounts often converge faster'), err


def test_bound_exit_1_without_limit(tmp_path, capsys):
    path = _scalar_game_file(tmp_path, 2.0, 0.0, 1.0)
    code, out, err = run(capsys, 'bound', path, '--json')
    assert code == 1 and out == ''
    assert err.startswith('lqgame bound: numerical failure: ') and len(err.splitlines()) == 1


def test_solve_singular_exit_1(tmp_path, capsys):
    data = {'A': [[0.5]], 'C': [[1.0], [1.0]], 'players': [
        {'name': 'a', 'B': [[0.0]], 'D': [[1.0], [0.0]], 'Q': [[1, 3], [3, 9]], 'R': {'a': 2.0},
         'discount': 0.9},
        {'name': 'b', 'B': [[0.0]], 'D': [[0.0], [1.0]], 'Q': [[9, 3], [3, 1]], 'R': {'b': 2.0},
         'discount': 0.9}]}
    path = tmp_path / 'singular.yaml'
    path.write_text(yaml.safe_dump(data))
    code, out, err = run(capsys, 'solve', path, '--horizon', 5)
    assert code == 1 and out == ''
    assert len(err.splitlines()) == 1
    assert 'numerical failure' in err and 'stage t=5' in err and 'Traceback' not in err
    assert err.rstrip().endswith(
        '; larger own control costs R^ii often make the gain equations solvable'), err
    # and it does here: R^ii = 3 instead of 2 makes H(P) = [[4, 3], [3, 4]] invertible
    data['players'][0]['R'] = {'a': 3.0}
    data['players'][1]['R'] = {'b': 3.0}
    path.write_text(yaml.safe_dump(data))
    assert run(capsys, 'solve', path, '--horizon', 5)[0] == 0


def test_solve_without_x0_has_no_cost(tmp_path, capsys):
    data = yaml.safe_load(PAPER.read_text())
    del data['x0']
    path = tmp_path / 'nox0.yaml'
    path.write_text(yaml.safe_dump(data))
    out = run_json(capsys, 'solve', path, '--horizon', 3)
    assert out['players']['p1']['cost'] is None
    code, _, err = run(capsys, 'sweep', path, '--horizons', '1:3')
    assert code == 2 and 'x0' in err and len(err.splitlines()) == 1


def test_json_has_no_nan_tokens(capsys, tmp_path):
    """Non-finite numbers are spelled as strings, so strict JSON parsers accept the output."""
    path = _scalar_game_file(tmp_path, 2.0, 0.0, 1.0)
    _, out, _ = run(capsys, 'limit', path, '--json')
    data = json.loads(out, parse_constant=lambda c: pytest.fail(f'non-standard JSON constant {c}'))
    assert data['converged'] is False
    assert data['best_response_gap']['p1'] == 'nan'        # the DARE has no stabilising solution


def test_solver_hint_texts():
    from lqgame_ros.core.errors import solver_hint
    assert solver_hint('something unknown') is None
    assert '--max-iter' in solver_hint(
        'no convergence within 10 iterations (last relative change 1 > rtol 1e-12)')
    assert "B can steer" in solver_hint(
        'the iterates became non-finite at iteration 3 (the recursion diverges)')
    assert 'discounts closer to 1' in solver_hint(
        'the limiting FNE is not stable in the sense of ...')


def test_limit_norm_only_failure_says_the_loop_converges(tmp_path, capsys):
    """
    Spectral radius < 1 but ||F||_2 >= 1.

    The hint says only the norm test of Assumption 1(iii) fails.
    """
    from types import SimpleNamespace
    lim = SimpleNamespace(failure=None, closed_loop_norm=1.2, spectral_radius=0.5)
    text = cli._limit_failure(lim, SimpleNamespace(max_iter=10))
    assert text == ('the limiting FNE is not stable: ||A + sum_j B^j K^j*||_2 = 1.2 >= 1 '
                    '(spectral radius 0.5); '
                    'the loop still converges (spectral radius < 1); only the norm test of '
                    'Assumption 1(iii) '
                    "fails, which the paper's results need")


@pytest.mark.parametrize('fault,external,hint', [
    ({'reason': 'timeout', 'player': 'p2', 'stage': 4, 'policy': 'abort'}, (),
     'a slow or stopped player: raise --timeout, or use --on-timeout hold|zero to keep playing '
     'without it '
     '(--log-dir DIR keeps the node logs)'),
    ({'reason': 'late', 'player': 'p2', 'stage': 4, 'policy': 'hold'}, (),
     'why p2 was late: its log (--log-dir DIR keeps the node logs)'),
    ({'reason': 'timeout', 'player': 'p2', 'stage': 4, 'policy': 'zero'}, (),
     'why p2 stopped: its log (--log-dir DIR keeps the node logs)'),
    ({'reason': 'timeout', 'player': 'p2', 'stage': 4, 'policy': 'hold'}, ('p2',),
     'p2 runs elsewhere: its own terminal or log says why p2 stopped'),
    ({'reason': 'startup', 'missing': ['hello from p2']}, ('p2',),
     'start the external players with the same --domain-id (and --network when they run on '
     'another host), '
     'or raise --startup-timeout; --log-dir DIR keeps the node logs'),
    ({'reason': 'startup', 'missing': ['recorder ready']}, (),
     'a node may have failed at start-up or be slow; raise --startup-timeout, or read the logs '
     '(--log-dir DIR keeps the node logs)'),
    ({'reason': 'other'}, (), None),
])
def test_run_fault_hints(fault, external, hint):
    from lqgame_ros.cli.run import fault_hint
    assert fault_hint(fault, external) == hint


@pytest.mark.parametrize('extra,expected', [
    (['--stages', '0'], '--stages: must be a positive integer, got 0; e.g. --stages 60'),
    (['--stages', '3', '--record', '{used}'],
     '--record: {used}: already exists and is not an empty directory; choose a new directory (a '
     'run never '
     'overwrites a recording)'),
    (['--stages', '3', '--timeout', '-1'],
     '--timeout: must be a positive number of seconds, got -1.0; seconds to wait for each '
     'control, e.g. --timeout 10'),
    (['--stages', '3', '--rate', '-2'],
     '--rate: must be >= 0, got -2.0; stages per second (0: lockstep, as fast as possible), e.g. '
     '--rate 20'),
    (['--stages', '3', '--external-player', 'p3'],
     "--external-player: unknown player 'p3'; the game has p1, p2"),
    (['--stages', '3', '--foxglove-wait', '5'],
     '--foxglove-wait: is the wait of a watched run; give --foxglove too, e.g. --foxglove 8765'),

    (['--stages', '3', '--horizon', 'P1=3'],
     "horizon[P1]: unknown player 'P1'; did you mean 'p1'? (the game has p1, p2)"),
    (['--stages', '3', '--x0', '1,2'],
     '--x0: must have length 3, got 2; x0 has one entry per state (A is 3x3)'),
    (['--stages', '3', '--domain-id', '500'],
     '--domain-id: must be an integer in 0..232, got 500; or leave --domain-id out to get a free '
     'one'),
])
def test_run_refuses_bad_arguments_by_flag_with_hint(tmp_path, capsys, extra, expected):
    """Refused before any process starts: the flag the user typed, the fact, what to do."""
    used = tmp_path / 'used'
    used.mkdir()
    (used / 'x').write_text('x')
    code, out, err = run(capsys, 'run', PAPER, *[a.format(used=used) for a in extra])
    assert code == 2 and out == '' and 'Traceback' not in err
    assert err == f'lqgame run: error: {expected.format(used=used)}\n'


@pytest.mark.parametrize('wait,expected', [
    ('-1', '--foxglove-wait: must be a number of seconds >= 0, got -1.0; seconds to wait for a '
           'Foxglove client, e.g. --foxglove-wait 10'),
    ('90', "--foxglove-wait: must be below the start-up handshake's 60 s, got 90; raise "
           '--startup-timeout too, e.g. --foxglove-wait 90 --startup-timeout 150'),
])
def test_run_refuses_a_bad_foxglove_wait(capsys, wait, expected):
    import socket
    with socket.socket() as sock:   # a port of this host that was free a moment ago
        sock.bind(('127.0.0.1', 0))
        port = sock.getsockname()[1]
    code, out, err = run(capsys, 'run', PAPER, '--stages', '3', '--foxglove', str(port),
                         '--foxglove-wait', wait)
    assert code == 2 and out == '' and err == f'lqgame run: error: {expected}\n'


@pytest.fixture
def no_process(monkeypatch):
    """``lqgame run`` must refuse before it starts any process."""
    import subprocess as sp

    from lqgame_ros.launcher import warm

    def refuse(*args, **kwargs):
        raise AssertionError(f'a process was started: {args[0] if args else kwargs}')
    monkeypatch.setattr(sp, 'Popen', refuse)
    # a fork server an earlier test started forks nodes without Popen
    monkeypatch.setattr(warm, 'spawn', refuse)
    monkeypatch.setattr(warm, 'prestart', refuse)


def test_run_refuses_a_player_at_inf_without_a_limit(tmp_path, capsys, no_process):
    """
    An unstable mode no B steers, horizon inf.

    Exit 1 at once with what `lqgame limit` says, no run.
    """
    path = _scalar_game_file(tmp_path, 2.0, 0.0, 1.0, name='unstable')
    code, out, err = run(capsys, 'run', path, '--stages', 5, '--horizon', 'p1=inf')
    assert code == 1 and out == '' and 'interrupted' not in err and 'Traceback' not in err
    assert len(err.splitlines()) == 1 and err.rstrip().endswith(DIVERGE_HINT), err
    prefix = (
        'lqgame run: numerical failure: player p1 at horizon inf: the game has no limiting FNE: '
    )
    assert err.startswith(prefix), err
    _, _, limit_err = run(capsys, 'limit', path)
    assert err[len(prefix):] == limit_err[len('lqgame limit: Assumption 1 fails: '):]
    # a finite horizon has no such problem: the same game is accepted up to the first process
    with pytest.raises(AssertionError, match='a process was started'):
        run(capsys, 'run', path, '--stages', 5, '--horizon', 'p1=5')


def test_run_refuses_a_singular_H_at_a_players_horizon(tmp_path, capsys, no_process):
    data = {'A': [[0.5]], 'C': [[1.0], [1.0]], 'x0': [1.0], 'players': [
        {'name': 'a', 'B': [[0.0]], 'D': [[1.0], [0.0]], 'Q': [[1, 3], [3, 9]], 'R': {'a': 2.0},
         'discount': 0.9},
        {'name': 'b', 'B': [[0.0]], 'D': [[0.0], [1.0]], 'Q': [[9, 3], [3, 1]], 'R': {'b': 2.0},
         'discount': 0.9}]}
    path = tmp_path / 'singular.yaml'
    path.write_text(yaml.safe_dump(data))
    code, out, err = run(capsys, 'run', path, '--stages', 5, '--horizon', 'a=3', '--horizon',
                         'b=1')
    assert code == 1 and out == '' and len(err.splitlines()) == 1, err
    assert err.startswith(
        'lqgame run: numerical failure: a (horizon 3), b (horizon 1): H(P_{t+1}) is singular'), err
    assert err.rstrip().endswith(
        '; larger own control costs R^ii often make the gain equations solvable'), err


@pytest.mark.parametrize('extra,expected', [
    (['--record', '{file}/bag'],
     '--record: {file}/bag: {file} is a file, not a directory; choose a path in a directory'),
    (['--log-dir', '{file}'], '--log-dir: {file}: is a file, not a directory; choose a directory'),
    (['--horizon', 'p1'],
     "--horizon: expected NAME=T (e.g. p1=5 or p2=inf), got 'p1'; give one --horizon NAME=T per "
     'player, e.g. --horizon p1=5 --horizon p2=inf'),
    (['--x0', '1,a'], "--x0: expected comma-separated numbers, got '1,a'; e.g. --x0=1,0,0.5"),
])
def test_run_refuses_paths_and_values_it_cannot_use(tmp_path, capsys, no_process, extra, expected):
    file = tmp_path / 'file'
    file.write_text('x')
    code, out, err = run(capsys, 'run', PAPER, '--stages', 3,
                         *[a.format(file=file) for a in extra])
    assert code == 2 and out == '' and len(err.splitlines()) == 1 and 'Traceback' not in err, err
    assert err == f'lqgame run: error: {expected.format(file=file)}\n'


def test_run_config_is_the_one_source_of_run_options():
    """
    Every RunConfig option the CLI has is an `lqgame run` option, with the same default.

    Python-only ones are not.
    """
    import argparse
    import dataclasses

    from lqgame_ros.launcher import RunConfig
    parser = argparse.ArgumentParser()
    RunConfig.add_arguments(parser)
    actions = {a.dest: a for a in parser._actions if a.dest != 'help'}
    fields = {f.name: f for f in dataclasses.fields(RunConfig)}
    assert set(actions) == {n for n, f in fields.items() if f.metadata['cli']}
    assert {'progress', 'timeout'} <= set(fields) - set(actions)
    args = parser.parse_args([str(PAPER), '--stages', '7'])
    cfg = RunConfig.from_args(args)
    assert cfg == RunConfig(str(PAPER), 7)   # the CLI's defaults are the API's
    params = cfg.plant_params(result_file='/r.json', run_id='r1')
    assert params['timeout_s'] == '10.0' and params['stages'] == '7' and params[
        'wait_for_recorder'] == 'false'
    assert params['x0'] == '[' + ','.join(repr(float(v)) for v in load_game(PAPER).x0) + ']'
    assert cfg.player_params('p2', 'r1') == {'player': 'p2',
                                             'horizon': str(load_game(PAPER).horizons[1]),
                                             'run_id': 'r1', 'game_file': str(PAPER)}
    assert cfg.recorder_params('r1') is None


@pytest.mark.parametrize('options,match', [
    ({'stages': 0}, r'^stages: must be a positive integer, got 0; e\.g\. stages=60$'),
    ({'timeout_s': float('inf')},
     r'^timeout_s: must be a positive number of seconds, got inf; seconds to wait for '
     r'each control, e\.g\. timeout_s=10$'),
    ({'executor': 'event'},
     r"^executor: must be one of single, events, got 'event'; did you mean 'events'\?"),
    ({'horizon': {'p1': 3}}, r'^horizon: is no run option; did you mean horizons\?$'),
    ({'x0': [1, 'a', 2]},
     r"^x0: expected a list of numbers, got \[1, 'a', 2\]; e\.g\. x0=1,0,0\.5$"),
])
def test_run_options_in_python_are_named_as_python_sees_them(options, match):
    from lqgame_ros.core.errors import InputError
    from lqgame_ros.launcher.errors import RunConfigError
    from lqgame_ros.launcher import RunConfig
    stages = options.pop('stages', 5)
    with pytest.raises(RunConfigError, match=match) as info:
        RunConfig.build(PAPER, stages, **options)
    assert isinstance(info.value, InputError) and isinstance(info.value, ValueError)


def test_run_config_hints_are_fixes():
    """Applying the value a hint suggests gives a config that is accepted."""
    import re

    from lqgame_ros.launcher.errors import RunConfigError
    from lqgame_ros.launcher import RunConfig
    for name, bad in [('stages', -1), ('timeout_s', 0), ('rate_hz', -1.0),
                      ('startup_timeout_s', 'x'),
                      ('x0', 'a,b'), ('domain_id', 999)]:
        opts = {'stages': 5, name: bad}
        with pytest.raises(RunConfigError) as info:
            RunConfig.build(PAPER, opts.pop('stages'), **opts)
        suggested = re.search(rf'e\.g\. {name}=(\S+)$', info.value.hint or '')
        if name == 'domain_id':
            assert info.value.hint == 'or leave domain_id out to get a free one'
            continue
        assert suggested, info.value
        text = suggested.group(1)
        value = text if name == 'x0' else (int(text) if name == 'stages' else float(text))
        if name == 'x0':
            # the example's form, with this game's length
            value = ','.join(['0'] * load_game(PAPER).n)
            assert re.fullmatch(r'[-\d.,]+', text)
        opts = {'stages': 5, name: value}
        RunConfig.build(PAPER, opts.pop('stages'), **opts)


def test_a_new_run_option_is_one_declaration():
    """
    One field with its metadata gives the CLI option, the check.

    The Python keyword and the node parameter.
    """
    import argparse
    import dataclasses

    from lqgame_ros.launcher.errors import RunConfigError
    from lqgame_ros.launcher.checks import check_positive_int
    from lqgame_ros.launcher.config import RunConfig, option

    @dataclasses.dataclass(frozen=True)
    class WithSeed(RunConfig):
        seed: int = option(None, kind='int', example='7', check=lambda cfg, name, v: v if v is None
                           else
                           check_positive_int(cfg, name, v), nodes=('plant',), help='noise seed')

    parser = argparse.ArgumentParser()
    WithSeed.add_arguments(parser)
    cfg = WithSeed.from_args(parser.parse_args([str(PAPER), '--stages', '3', '--seed', '5']))
    assert cfg.plant_params('/r.json', 'r1')['seed'] == '5'
    assert 'seed' not in WithSeed.build(PAPER, 3).plant_params('/r.json', 'r1')
    with pytest.raises(RunConfigError,
                       match=r'^--seed: must be a positive integer, got 0; e\.g\. --seed 7$'):
        WithSeed.from_args(parser.parse_args([str(PAPER), '--stages', '3', '--seed', '0']))
    with pytest.raises(RunConfigError,
                       match=r'^seed: must be a positive integer, got 0; e\.g\. seed=7$'):
        WithSeed.build(PAPER, 3, seed=0)
