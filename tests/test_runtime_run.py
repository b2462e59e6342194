"""
End-to-end runs: plant, players and recorder as separate ROS 2 processes.

Every run gets its own ROS_DOMAIN_ID from the launcher's allocator and
LOCALHOST discovery; the launcher stops every process it started, and each
test checks that the pids are gone.
"""

import json
import math
import os
import threading

import numpy as np
import pytest

from runtime_helpers import (PAPER, THREE, assert_gone, check_recorded_run, load,
                             override_node_parameter, rel_close,
                             run_cli)

from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs, simulate, stationary_costs
from lqgame_ros.launcher import LEASE_ENV, DomainLease, allocate_domain, run
from lqgame_ros.protocol.evaluate import evaluate

pytestmark = pytest.mark.ros

PAPER_H = {'p1': 3, 'p2': 8}


def _core_costs(game, horizons, stages):
    strat = FiniteHorizonStrategy(game, horizons)
    return strat, simulate(game, strat, stages)


def _check_costs(game, horizons, stages, res, ev):
    """
    Record cost == the core's simulate over S stages.

    The analytic cost == it plus the discounted tail.
    """
    strat, traj = _core_costs(game, horizons, stages)
    for i, name in enumerate(game.names):
        assert rel_close(ev.costs[name], traj.cost[i]), (name, ev.costs[name], traj.cost[i])
        assert res.costs[name] == ev.costs[name]  # run reports what evaluate gives
    np.testing.assert_allclose(res.final_state, traj.x[-1], rtol=1e-9, atol=1e-12)
    # the analytic closed-loop cost is the realised one plus delta^S times the cost-to-go from
    # x_{S+1}
    analytic = closed_loop_costs(game, strat)
    tail = stationary_costs(game, strat.K, strat.offsets(stages + 1), np.asarray(res.final_state),
                            stages + 1)
    for i, name in enumerate(game.names):
        discounted_tail = game.delta[i] ** stages * tail[i]
        assert 0 <= discounted_tail
        assert abs(analytic[i] - ev.costs[name]) <= discounted_tail * (1 + 1e-9) + 1e-9
        assert rel_close(ev.costs[name] + discounted_tail, analytic[i], 1e-8)
        assert rel_close(ev.analytic_costs[name], analytic[i])
        assert rel_close(res.analytic_costs[name], analytic[i])


@pytest.fixture(scope='module')
def paper_run(tmp_path_factory):
    """One recorded run of the paper example at T^1 = 3, T^2 = 8 (shared by the module's tests)."""
    bag = tmp_path_factory.mktemp('paper') / 'bag'
    res = run(PAPER, 60, horizons=PAPER_H, record=bag, timeout=120)
    assert_gone(res.nodes.values())
    return res


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_paper_example_end_to_end(paper_run):
    res = paper_run
    assert res.ok, (res.errors, res.faults, res.exit_codes)
    assert res.returncode == 0 and res.outcome == 'completed' and res.stages == 60
    assert set(res.nodes) == {'lqgame_plant', 'lqgame_recorder', 'lqgame_player_p1',
                              'lqgame_player_p2'}
    assert len(set(res.nodes.values())) == 4 and os.getpid() not in res.nodes.values()
    assert all(code == 0 for code in res.exit_codes.values())
    assert (
        res.cost_source == 'recording' and res.stages_per_second > 0 and 1 <= res.domain_id <= 101
    )
    game = load(PAPER).with_horizons(PAPER_H)
    check_recorded_run(res.record, game, PAPER_H, 60)
    ev = evaluate(res.record)
    assert ev.stages == 60 and ev.outcome == 'completed' and not ev.truncated and not ev.faults
    assert ev.horizons == PAPER_H and ev.run_id == res.run_id
    assert ev.max_output_residual < 1e-12 and ev.max_state_residual < 1e-12
    _check_costs(game, PAPER_H, 60, res, ev)
    # the limiting FNE costs of the paper
    assert abs(res.limit_costs['p1'] - 38.784) < 5e-3 and abs(res.limit_costs['p2']
                                                              - 17.050) < 5e-3


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_three_players_time_varying_reference(tmp_path):
    """
    N = 3, a 2-input player and p3's time-varying reference.

    Players take the game from the topic.
    """
    game = load(THREE)
    horizons = dict(zip(game.names, game.horizons))
    assert not game.constant_reference
    stages = 25
    log_dir = tmp_path / 'logs'
    res = run(THREE, stages, record=tmp_path / 'bag', players_game_file=False, log_dir=log_dir,
              timeout=120)
    try:
        assert res.ok, (res.errors, res.faults, res.exit_codes)
        check_recorded_run(res.record, game, horizons, stages)
        ev = evaluate(res.record)
        assert ev.stages == stages
        _check_costs(game, horizons, stages, res, ev)
        # a player without game_file got the game from the latched /lqgame/game topic
        for name in game.names:
            text = (log_dir / f'lqgame_player_{name}.log').read_text()
            assert 'game three_players from /lqgame/game' in text
    finally:
        assert_gone(res.nodes.values())


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_run_without_recording_and_infinite_horizon(tmp_path):
    """No recorder: the plant's own realised cost; p2 plays the limiting FNE gain (horizon inf)."""
    horizons = {'p1': 4, 'p2': math.inf}
    res = run(PAPER, 30, horizons=horizons, timeout=120)
    try:
        assert res.ok, (res.errors, res.faults)
        assert res.record is None and res.cost_source == 'plant'
        game = load(PAPER).with_horizons(horizons)
        _strat, traj = _core_costs(game, horizons, 30)
        for i, name in enumerate(game.names):
            assert rel_close(res.costs[name], traj.cost[i])
    finally:
        assert_gone(res.nodes.values())


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_cli_run_json_and_evaluate(tmp_path):
    """``lqgame run --json`` prints the keys of docs/cli.md; ``lqgame evaluate`` agrees."""
    bag = tmp_path / 'rec'
    proc = run_cli('run', PAPER, '--stages', 20, '--horizon', 'p1=3', '--horizon', 'p2=inf',
                   '--record', bag,
                   '--json')
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {'stages', 'record', 'stages_per_second', 'nodes', 'players', 'faults'} <= set(out)
    assert out['stages'] == 20 and out['faults'] == [] and out['record'] == str(bag)
    pids = [v['pid'] for v in out['nodes'].values()]
    assert len(set(pids)) == 4
    assert_gone(pids)
    assert out['players']['p2']['horizon'] == 'inf'
    ev = run_cli('evaluate', bag, '--json')
    assert ev.returncode == 0, ev.stderr
    evo = json.loads(ev.stdout)
    assert evo['stages'] == 20
    for name in ('p1', 'p2'):
        assert evo['players'][name]['cost'] == out['players'][name]['cost']
    human = run_cli('evaluate', bag)
    assert human.returncode == 0 and 'p1' in human.stdout and 'limiting FNE' in human.stdout


def test_domain_leases_are_exclusive():
    a = allocate_domain()
    try:
        b = allocate_domain()
        try:
            assert a.domain_id != b.domain_id
            assert DomainLease.try_acquire(a.domain_id) is None
            with pytest.raises(Exception, match='in use'):
                allocate_domain(b.domain_id)
        finally:
            b.release()
        again = DomainLease.try_acquire(b.domain_id)
        assert again is not None
        again.release()
    finally:
        a.release()


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_concurrent_runs_use_different_domains():
    results = {}

    def one(key):
        results[key] = run(PAPER, 15, horizons=PAPER_H, timeout=100)

    threads = [threading.Thread(target=one, args=(k,)) for k in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(results) == 2
    for res in results.values():
        assert res.ok, (res.errors, res.faults)
        assert_gone(res.nodes.values())
    assert results[0].domain_id != results[1].domain_id
    assert rel_close(results[0].costs['p1'], results[1].costs['p1'], 1e-12)


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_nodes_by_hand_with_the_params_file(tmp_path):
    """Each node started like ``ros2 run``, ``--params-file config/paper_example.params.yaml``."""
    import subprocess

    from runtime_helpers import PY, ROOT
    from lqgame_ros.launcher import child_env

    params = ROOT / 'config' / 'paper_example.params.yaml'
    bag = tmp_path / 'bag'
    commands = {  # p1 via the console module, the others via `lqgame node`
        'recorder': ['-m', 'lqgame_ros.cli', 'node', 'recorder', '--ros-args', '--params-file',
                     params,
                     '-p', f'output:={bag}'],
        'p1': ['-m', 'lqgame_ros.runtime.player', '--ros-args', '--params-file', params, '-p',
               'player:=p1'],
        'p2': ['-m', 'lqgame_ros.cli', 'node', 'player', '--ros-args', '--params-file', params,
               '-p', 'player:=p2'],
        'plant': ['-m', 'lqgame_ros.cli', 'node', 'plant', '--ros-args', '--params-file', params,
                  '-p', 'stages:=25'],
    }
    procs, out = {}, {}
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path / 'logs')
        try:
            for name, args in commands.items():
                procs[name] = subprocess.Popen([PY, *map(str, args)], cwd=ROOT, env=env, text=True,
                                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                               start_new_session=True)
            for name in ('plant', 'p1', 'p2', 'recorder'):
                out[name], _ = procs[name].communicate(timeout=60)
                assert procs[name].returncode == 0, (name, out[name])
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    assert_gone([p.pid for p in procs.values()])
    # p2 has no game_file
    assert '[lqgame_player_p1]' in out['p1'] and 'from /lqgame/game' in out['p2']
    ev = evaluate(bag)
    assert ev.stages == 25 and ev.horizons == PAPER_H  # the params file's horizons
    check_recorded_run(bag, load(PAPER).with_horizons(PAPER_H), PAPER_H, 25)


def test_cli_and_evaluate_stay_ros_free(tmp_path):
    """``lqgame solve``/``evaluate`` never import rclpy (the runtime commands import it lazily)."""
    import subprocess

    from runtime_helpers import PY
    code = ('import sys; from lqgame_ros import cli; cli.build_parser(); '
            'from lqgame_ros import launcher; from lqgame_ros.protocol import evaluate; '
            'from lqgame_ros.cli import run; '
            'assert "rclpy" not in sys.modules, sorted(m for m in sys.modules if "rcl" in m)')
    proc = subprocess.run([PY, '-c', code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_external_player_started_elsewhere(tmp_path):
    """A player the launcher does not start (as on another host): no game file, its own horizon."""
    import subprocess

    from runtime_helpers import PY
    from lqgame_ros.launcher import Launch, child_env

    launch = Launch(PAPER, 30, horizons={'p1': 3}, record=tmp_path / 'bag',
                    external_players=['p2'])
    with launch:
        assert set(launch.nodes) == {'lqgame_plant', 'lqgame_recorder', 'lqgame_player_p1'}
        env = child_env(launch.domain_id, log_dir=tmp_path / 'logs')
        remote = subprocess.Popen([PY, '-m', 'lqgame_ros.cli', 'node', 'player', '--ros-args',
                                   '-p', 'player:=p2',
                                   '-p', 'horizon:=8'], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT,
                                  text=True, start_new_session=True)
        try:
            res = launch.wait(timeout=90)
            out, _ = remote.communicate(timeout=30)
        finally:
            if remote.poll() is None:
                remote.kill()
                remote.wait()
    assert_gone(list(res.nodes.values()) + [remote.pid])
    assert res.ok, (res.errors, res.faults)
    assert remote.returncode == 0 and 'from /lqgame/game' in out
    assert res.horizons == PAPER_H  # p2's horizon comes from its hello
    game = load(PAPER).with_horizons(PAPER_H)
    check_recorded_run(res.record, game, PAPER_H, 30)
    _strat, traj = _core_costs(game, PAPER_H, 30)
    for i, name in enumerate(game.names):
        assert rel_close(res.costs[name], traj.cost[i])


@pytest.mark.timeout(90)
@pytest.mark.parametrize('node,param,value,expected', [
    ('player', 'plant_wait_warn_s', '-1.0',
     'lqgame_player_p2 exited with code 2 at start-up: plant_wait_warn_s: must be a number >= 0, '
     'got -1.0; e.g. '
     '-p plant_wait_warn_s:='),
    ('plant', 'recorder_window', '-1',
     'lqgame_plant exited with code 2 at start-up: recorder_window: must be an integer >= 0, got '
     '-1; stages the '
     'plant may run ahead of the recorder, e.g. -p recorder_window:=256'),
])
def test_a_node_failing_at_start_up_ends_the_run_with_its_own_error(tmp_path, monkeypatch, node,
                                                                    param, value,
                                                                    expected):
    """
    A node refuses its parameters.

    The run ends at once (not at the start-up timeout) with that node's line, hint included, and
    the node's exit code class (2: bad input); nothing is left running.
    """
    override_node_parameter(monkeypatch, node, param, value)
    res = run(PAPER, 40, horizons=PAPER_H, record=tmp_path / 'bag', startup_timeout_s=300,
              timeout=80,
              log_dir=tmp_path / 'logs')
    assert_gone(res.nodes.values())
    assert res.returncode == 2 and not res.ok and res.outcome == 'failed' and res.stages == 0
    assert res.errors[0].startswith(expected), res.errors
    # the nodes the launcher stopped are not reported as failures
    assert len(res.errors) == 1, res.errors
    assert res.logs == str(tmp_path / 'logs')


@pytest.mark.timeout(120)
def test_external_player_is_told_the_domain_before_the_wait(tmp_path):
    """
    With --external-player, the launcher prints its domain and the player's command at once.

    It prints its ROS_DOMAIN_ID and the command for the player as soon as it
    has its lease; that command, run as printed, plays the run to the end.
    """
    import shlex
    import subprocess

    from runtime_helpers import PY
    bag = tmp_path / 'bag'
    launcher = subprocess.Popen([PY, '-m', 'lqgame_ros.cli', 'run', str(PAPER), '--stages', '30',
                                 '--horizon',
                                 'p1=3', '--horizon', 'p2=8', '--external-player', 'p2',
                                 '--record', str(bag),
                                 '--json'], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    remote = None
    try:
        head = launcher.stderr.readline()
        command = launcher.stderr.readline().strip()
        domain = int(head.split('ROS_DOMAIN_ID ')[1].split(';')[0])
        assert head.startswith(
            f'lqgame run: ROS_DOMAIN_ID {domain}; waiting for the external player p2'), head
        words = shlex.split(command)
        env = dict(os.environ)
        while '=' in words[0]:
            key, _, val = words.pop(0).partition('=')
            env[key] = val
        assert env['ROS_DOMAIN_ID'] == str(domain) and words[:3] == ['lqgame', 'node',
                                                                     'player'], command
        assert '-p horizon:=8' in command
        remote = subprocess.Popen([PY, '-m', 'lqgame_ros.cli', *words[1:]], env=env,
                                  stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, start_new_session=True)
        out, err = launcher.communicate(timeout=90)
        remote_out, _ = remote.communicate(timeout=30)
    finally:
        for proc in (launcher, remote):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert launcher.returncode == 0, err
    res = json.loads(out)
    assert res['domain_id'] == domain and res['stages'] == 30 and res['players']['p2'][
        'horizon'] == 8
    assert remote.returncode == 0, remote_out
    assert_gone([v['pid'] for v in res['nodes'].values()] + [remote.pid])


@pytest.mark.timeout(120)
@pytest.mark.parametrize('how', ['default', 'leased id'])
def test_run_inside_lqgame_domain_uses_its_lease(tmp_path, how):
    """
    ``lqgame domain -- ... lqgame run ...``: the run plays on the leased id.

    Asked for or not.
    """
    import subprocess

    from runtime_helpers import PY
    run_cmd = f'{PY} -m lqgame_ros.cli run {PAPER} --stages 5 --json'
    if how == 'leased id':
        run_cmd += ' --domain-id $ROS_DOMAIN_ID'
    env = {k: v for k, v in os.environ.items() if k not in ('ROS_DOMAIN_ID', LEASE_ENV)}
    proc = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'domain', '--', 'bash', '-c',
                           f'echo $ROS_DOMAIN_ID; {run_cmd}'],
                          capture_output=True, text=True, timeout=100, env=env)
    assert proc.returncode == 0, proc.stderr
    leased, _, payload = proc.stdout.partition('\n')
    res = json.loads(payload)
    assert res['ok'] and res['domain_id'] == int(leased)
    assert proc.stderr.startswith(f'lqgame domain: ROS_DOMAIN_ID={leased} '), proc.stderr
    assert_gone([v['pid'] for v in res['nodes'].values()])
