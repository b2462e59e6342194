"""
Run ids: two plants on one domain, a restarted plant; players never mix runs.

The contract is docs/protocol.md ("Runs"): every vector's ``frame_id`` is
``<sender>@<run id>``; the plant rejects controls of another run (reason
'run'); a player bound to a run ignores other runs' states and plants, and
re-binds after its run is done (``exit_on_done:=false``).
"""

import json
import os
import subprocess

import pytest

from runtime_helpers import (
    assert_gone, check_recorded_run, load, PAPER, played_costs, PY, rel_close, spawn_node,
    stop_processes)

from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.launcher import Launch, allocate_domain, child_env
from lqgame_ros.protocol.evaluate import evaluate

pytestmark = [pytest.mark.ros, pytest.mark.slow]

H_A = {'p1': 3, 'p2': 8}
# other horizons: a control mixed into the other run would change its costs
H_B = {'p1': 5, 'p2': 2}


def spawn(module, name, params, env, log_dir):
    return spawn_node(module, params, env, os.path.join(log_dir, f'{name}.log'), name=name)


def expected_costs(horizons, stages, x0=None):
    game = load(PAPER).with_horizons(horizons)
    if x0 is not None:
        game = game.with_x0(x0)
    traj = simulate(game, FiniteHorizonStrategy(game, horizons), stages)
    return game, dict(zip(game.names, map(float, traj.cost)))


@pytest.mark.timeout(120)
def test_two_plants_on_one_domain_do_not_mix(tmp_path):
    """
    Run B (plant + p1, by hand, run id rB) waits on the domain of run A (a Launch, recorded).

    B's p2 is started only once A is over, so B is alive, subscribed and in its
    handshake for the whole of A: A's controls reach plant B (which rejects
    them as 'run'), A's hellos and states reach B's plant and p1 (which ignore
    them), B's p1's hello reaches plant A (ignored) and A's recorder (not
    written).
    Both runs then complete with exactly the costs of their own horizons.
    """
    logs = tmp_path / 'logs'
    logs.mkdir()
    S_A, S_B = 45, 30
    # paced so that A outlasts B's start-up; a player late by half a period (100 ms) on a loaded
    # machine is held, not the run's end
    launch = Launch(PAPER, S_A, horizons=H_A, record=tmp_path / 'bag', rate_hz=5, log_dir=logs,
                    on_timeout='hold')
    procs = []
    result_b = tmp_path / 'result_b.json'
    with launch:
        env = child_env(launch.domain_id, log_dir=logs)
        plant_b = spawn('lqgame_ros.runtime.plant', 'plant_b',
                        {'game_file': PAPER, 'stages': S_B, 'run_id': 'rB',
                         'result_file': result_b,
                         'timeout_s': '10.0'}, env, logs)
        procs.append(plant_b)
        procs.append(spawn('lqgame_ros.runtime.player', 'b_p1',
                           {'player': 'p1', 'horizon': H_B['p1'], 'run_id': 'rB',
                            'game_file': PAPER}, env, logs))
        try:
            res = launch.wait(timeout=90)
            assert plant_b.poll() is None, 'plant B ended while waiting for its p2'
            procs.append(spawn('lqgame_ros.runtime.player', 'b_p2',
                               {'player': 'p2', 'horizon': H_B['p2'], 'run_id': 'rB'}, env, logs))
            assert plant_b.wait(timeout=60) == 0, (logs / 'plant_b.log').read_text()[-3000:]
            for proc in procs[1:]:
                proc.wait(timeout=30)
        finally:
            stop_processes(procs)
    assert_gone(list(res.nodes.values()) + [p.pid for p in procs])
    # run A: exact (as played: a player late by half a period on a loaded machine is held at
    # those stages), and its recording holds run A only
    assert res.outcome in ('completed', 'completed_with_faults') and not res.errors, res.errors
    assert all(f['reason'] == 'late' for f in res.faults), res.faults
    want_a = played_costs(load(PAPER), H_A, S_A, res.faults)
    for name in H_A:
        assert rel_close(res.costs[name], want_a[name]) and rel_close(res.plant_costs[name],
                                                                      want_a[name])
    if not res.faults:
        check_recorded_run(res.record, load(PAPER).with_horizons(H_A), H_A, S_A)
    ev = evaluate(res.record)
    assert ev.run_id == res.run_id and ev.stages == S_A and not ev.truncated
    # run B: exact too; it rejected A's controls as another run's
    out_b = json.loads(result_b.read_text())
    assert out_b['run_id'] == 'rB' and out_b['outcome'] == 'completed' and out_b['stages'] == S_B
    _game_b, want_b = expected_costs(H_B, S_B)
    for name in H_B:
        assert rel_close(out_b['players'][name]['cost'], want_b[name])
        assert out_b['players'][name]['horizon'] == H_B[name]
    rej_b = {name: p['rejected'] for name, p in out_b['players'].items()}
    assert rej_b['p1'].get('run', 0) > 0 and rej_b['p2'].get('run', 0) > 0, rej_b
    assert set(rej_b['p1']) | set(rej_b['p2']) == {'run'}, rej_b
    assert set().union(*map(set, res.rejected.values())) <= {'run'}, res.rejected
    # A's players ignored plant B (whether B's p1 heard any of A's states depends on when it
    # matched plant A: plant B's count of A's controls above is the mixing that did happen)
    assert 'ignoring run rB' in (logs / 'lqgame_player_p1.log').read_text()


@pytest.mark.timeout(90)
def test_players_rebind_to_a_restarted_plant(tmp_path):
    """
    Players with exit_on_done:=false stay after run r1 and play run r2 of a new plant.

    exactly.
    """
    logs = tmp_path / 'logs'
    logs.mkdir()
    S = 20
    x0_2 = [2.0, -1.0, 0.5]
    procs = []
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=logs)
        try:
            for name in ('p1', 'p2'):  # no run_id parameter: bind to the first run seen
                procs.append(spawn('lqgame_ros.runtime.player', f'player_{name}',
                                   {'player': name, 'horizon': H_A[name], 'exit_on_done': 'false'},
                                   env, logs))
            results = []
            for k, x0 in ((1, None), (2, x0_2)):
                params = {'game_file': PAPER, 'stages': S, 'run_id': f'r{k}',
                          'result_file': tmp_path / f'r{k}.json'}
                if x0 is not None:
                    params['x0'] = '[' + ','.join(map(str, x0)) + ']'
                plant = spawn('lqgame_ros.runtime.plant', f'plant_{k}', params, env, logs)
                procs.append(plant)
                assert plant.wait(timeout=60) == 0, (logs / f'plant_{k}.log').read_text()[-3000:]
                results.append(json.loads((tmp_path / f'r{k}.json').read_text()))
            assert all(p.poll() is None
                       for p in procs[:2]), 'a player left although exit_on_done is false'
        finally:
            stop_processes(procs)
    assert_gone([p.pid for p in procs])
    for k, (out, x0) in enumerate(zip(results, (None, x0_2)), 1):
        assert out['run_id'] == f'r{k}' and out['outcome'] == 'completed' and out['stages'] == S
        assert out['rejected'] == 0, out['players']
        _game, want = expected_costs(H_A, S, x0)
        for name in H_A:
            assert rel_close(out['players'][name]['cost'], want[name]), (k, name)
    for name in ('p1', 'p2'):
        text = (logs / f'player_{name}.log').read_text()
        assert 'bound to run r1' in text and 're-binding to run r2' in text


@pytest.mark.timeout(120)
def test_two_lqgame_run_processes_at_once_do_not_see_each_other(tmp_path):
    """
    Two `lqgame run` commands started together, different horizons.

    Each gets its own domain, and each recording holds only its own run, control for control.
    """
    cases = {'a': {'p1': 3, 'p2': 8}, 'b': {'p1': 12, 'p2': 2}}
    procs = {}
    for key, hs in cases.items():
        args = [PY, '-m', 'lqgame_ros.cli', 'run', str(PAPER), '--stages', '40', '--json',
                '--record', str(tmp_path / key)]
        for name, T in hs.items():
            args += ['--horizon', f'{name}={T}']
        procs[key] = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True,
                                      start_new_session=True)
    out = {}
    try:
        for key, proc in procs.items():
            stdout, stderr = proc.communicate(timeout=100)
            assert proc.returncode == 0, stderr
            out[key] = json.loads(stdout)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert out['a']['domain_id'] != out['b']['domain_id'] and out['a']['run_id'] != out['b'][
        'run_id']
    for key, hs in cases.items():
        assert_gone([int(v['pid']) for v in out[key]['nodes'].values()])
        game = load(PAPER).with_horizons(hs)
        # every control is K x + L of ITS horizons
        check_recorded_run(tmp_path / key, game, hs, 40)
