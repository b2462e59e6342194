"""
The nodes' user-facing messages: ``<field>: <fact>; <what to do>``, one line each.

Bad node parameters (exit 2): tests/test_runtime_faults.py::test_bad_node_parameters_exit_2; the
abort line of a killed player: test_runtime_faults.py::test_killed_player_aborts_the_run.
"""

import subprocess

import pytest
import yaml

from runtime_helpers import assert_gone, PAPER, PY, spawn_node, stop_processes, wait_until

from lqgame_ros import cli
from lqgame_ros.protocol import wire
from lqgame_ros.runtime.common import DEFAULT_EXECUTOR
from lqgame_ros.launcher import RunConfig, allocate_domain, child_env
from lqgame_ros.runtime.player import no_plant_message

NO_PLANT_HINT = ('; start the plant with the same ROS_DOMAIN_ID, and use '
                 'ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET '
                 '(lqgame run --network) across hosts')


def _lines(log):
    with open(log, encoding='utf-8', errors='replace') as fh:
        return fh.read().splitlines()


def _wait_for(log, text, timeout):
    return wait_until(lambda: any(text in line for line in _lines(log)), timeout, 0.1)


def test_no_plant_message_names_the_domain_and_the_discovery_range():
    assert no_plant_message(
        30, {'ROS_DOMAIN_ID': '17', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    ) == (
        'no plant seen on /lqgame/state after 30 s (ROS_DOMAIN_ID 17, discovery LOCALHOST)'
        + NO_PLANT_HINT
    )
    assert no_plant_message(2.5, {}) == (
        'no plant seen on /lqgame/state after 2.5 s (ROS_DOMAIN_ID 0 (unset), discovery unset)'
        + NO_PLANT_HINT)


@pytest.mark.ros
@pytest.mark.timeout(90)
def test_player_without_a_plant_warns_once_and_keeps_waiting(tmp_path):
    """
    A player started by hand with no plant on its domain says so once.

    Not per timer tick; then keeps waiting; killed afterwards, it is gone.

    The clock of "three more warning delays" is a second player (p2, no plant either) started after
    p1's warning with a delay of 3 s: its own warning comes after those three delays of p1.
    """
    log, witness_log = tmp_path / 'player.log', tmp_path / 'witness.log'
    procs = []
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path)
        player = spawn_node('player', {'player': 'p1', 'game_file': PAPER,
                                       'plant_wait_warn_s': 1}, env, log)
        procs.append(player)
        try:
            assert _wait_for(log, 'no plant seen', 60), _lines(log)
            procs.append(spawn_node('player', {'player': 'p2', 'game_file': PAPER,
                                               'plant_wait_warn_s': 3}, env, witness_log))
            # three delays of p1 later
            assert _wait_for(witness_log, 'no plant seen', 60), _lines(witness_log)
            assert player.poll() is None, _lines(log)   # still one warning (below), still waiting
        finally:
            stop_processes(procs)
    assert_gone([proc.pid for proc in procs])
    warnings = [line for line in _lines(log) if 'no plant seen' in line]
    want = (f'no plant seen on /lqgame/state after 1 s (ROS_DOMAIN_ID {lease.domain_id}, '
            'discovery LOCALHOST)'
            + NO_PLANT_HINT)
    assert len(warnings) == 1 and warnings[0].startswith('[WARN]') and warnings[0].endswith(
        ']: ' + want), warnings


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_a_late_plant_is_played_and_a_seen_plant_gives_no_warning(tmp_path):
    """
    p1 warns (no plant yet), then the plant comes and the run completes with p1.

    p2, started after the plant, never warns although the run lasts longer than its warning delay.
    """
    logs = {name: tmp_path / f'{name}.log' for name in ('p1', 'p2', 'plant')}
    procs = []
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path)
        try:
            procs.append(spawn_node('player', {'player': 'p1', 'horizon': 3,
                                               'plant_wait_warn_s': 1}, env, logs['p1']))
            assert _wait_for(logs['p1'], 'no plant seen', 60), _lines(logs['p1'])
            procs.append(spawn_node('plant', {'game_file': PAPER, 'stages': 11, 'rate_hz': 2},
                                    env, logs['plant']))
            assert _wait_for(logs['plant'], 'waiting for players', 60), _lines(logs['plant'])
            procs.append(spawn_node('player', {'player': 'p2', 'horizon': 8,
                                               'plant_wait_warn_s': 4}, env, logs['p2']))
            codes = [proc.wait(timeout=90) for proc in procs]
        finally:
            stop_processes(procs)
    assert_gone([proc.pid for proc in procs])
    assert codes == [0, 0, 0], {name: _lines(log)[-5:] for name, log in logs.items()}
    assert any('completed: 11 of 11 stages' in line for line in _lines(logs['plant']))
    assert sum('no plant seen' in line for line in _lines(logs['p1'])) == 1
    assert not [line for line in _lines(logs['p2']) if 'no plant seen' in line]


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_player_names_the_solver_failure_and_what_may_help(tmp_path):
    """
    A T^i = inf player on a game without a limiting FNE.

    The core's reason plus the CLI's solver hint.
    """
    game = tmp_path / 'diverges.yaml'
    game.write_text(
        yaml.safe_dump(
            {
                'name': 'diverges',
                'A': [[2.0]],
                'C': [[1.0]],
                'x0': [1.0],
                'players': [
                    {
                        'name': 'p1',
                        'B': [[0.0]],
                        'D': [[0.0]],
                        'Q': [[1.0]],
                        'R': {'p1': 1.0},
                        'discount': 1.0,
                        'horizon': 'inf',
                    }
                ],
            }
        )
    )
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path)
        proc = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'node', 'player', '--ros-args', '-p',
                               'player:=p1',
                               '-p', f'game_file:={game}'], capture_output=True, text=True,
                              timeout=50, env=env)
    assert proc.returncode == wire.EXIT_ABORTED, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith('[ERROR]')]
    assert len(errors) == 1, proc.stderr
    assert ']: cannot solve the inf-stage auxiliary game: ' in errors[0] and 'diverge' in errors[0]
    assert errors[0].endswith("; the costs grow without bound, often an unstable mode of A that "
                              "no player's B can "
                              'steer; check A and B, or lower the discounts (that bounds the '
                              'costs but may not '
                              'stabilise the loop)'), errors[0]


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_plant_names_the_missing_nodes_when_the_handshake_times_out(tmp_path):
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path)
        proc = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'node', 'plant', '--ros-args', '-p',
                               f'game_file:={PAPER}',
                               '-p', 'startup_timeout_s:=1'], capture_output=True, text=True,
                              timeout=50, env=env)
    assert proc.returncode == wire.EXIT_ABORTED, proc.stderr
    line = [line for line in proc.stderr.splitlines() if 'handshake not complete' in line]
    assert len(line) == 1 and line[0].endswith(
        ']: handshake not complete after 1 s; missing: hello from p1, hello from p2, state '
        'subscribers (0 of 2); '
        'start the missing nodes with the same ROS_DOMAIN_ID and discovery range, or raise '
        'startup_timeout_s'), line


def test_replay_rate_refusal_says_what_the_rates_mean(tmp_path, capsys):
    code = cli.main(['replay', str(tmp_path / 'nothing'), '--rate', '-1'])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().splitlines() == [
        'lqgame replay: error: --rate: must be >= 0, got -1.0; 0 replays as fast as possible, 1 '
        'at the recorded speed']


def test_executor_texts_name_the_events_executor_as_the_default(capsys):
    assert DEFAULT_EXECUTOR == 'events'
    with pytest.raises(SystemExit):
        cli.main(['run', '--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert "--executor {single,events} nodes' rclpy executor: events (the default:" in text
    assert 'single (default)' not in text
    doc = ' '.join(RunConfig.__doc__.split())
    assert (
        "(default: ``LQGAME_EXECUTOR`` if set, else 'events'" in doc and "or 'single')" not in doc
    )
