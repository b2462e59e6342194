"""
Faults: a player killed mid-run.

Abort and hold policies; bad node parameters, the events executor.

Rogue and malformed controls: tests/test_reliability_faults.py.
"""

import importlib
import os
import re
import signal
import subprocess

import pytest

from runtime_helpers import (PAPER, PY, ExpectedControls, assert_gone, by_stage, load,
                             read_rosbags, rel_close,
                             undocumented_keys)

from lqgame_ros import cli
from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros import launcher as launch_mod
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.evaluate import evaluate
from lqgame_ros.launcher import Launch, allocate_domain, child_env

pytestmark = pytest.mark.ros

H = {'p1': 3, 'p2': 8}


@pytest.fixture(scope='module')
def killed_run(tmp_path_factory):
    """
    Lockstep run; p2 SIGKILLed mid-run; on_timeout=abort with a 3 s timeout.

    1 s flaked under load.
    """
    bag = tmp_path_factory.mktemp('killed') / 'bag'
    launch = Launch(PAPER, 10 ** 6, horizons=H, record=bag, timeout_s=3.0)
    with launch:
        reached = launch.wait_for_stage(20, timeout=60)
        assert reached >= 20
        os.kill(launch.nodes['lqgame_player_p2'], signal.SIGKILL)
        res = launch.wait(timeout=60)
    assert_gone(res.nodes.values())
    return res


def _last_control_lost(res, msgs=None):
    """
    Whether p2's control of the last played stage is missing from the recording.

    A reliable sample whose writer is killed is not repaired for every reader: the plant may
    have taken it and the recorder not (then the recorder says its recording is incomplete).
    """
    if msgs is None:
        _conns, msgs = read_rosbags(res.record)
    return res.stages not in by_stage(msgs, '/lqgame/control/p2')


@pytest.mark.timeout(120)
def test_killed_player_aborts_the_run(killed_run):
    res = killed_run
    assert not res.ok and res.outcome == 'aborted' and res.returncode == wire.EXIT_ABORTED
    assert res.exit_codes['lqgame_player_p2'] == -signal.SIGKILL
    recorder = wire.EXIT_FAULTS if _last_control_lost(res) else wire.EXIT_OK  # incomplete: said
    assert res.exit_codes['lqgame_recorder'] == recorder
    assert res.exit_codes['lqgame_player_p1'] == 0
    k = res.stages
    assert 20 <= k < 10 ** 6
    assert res.faults == [{'player': 'p2', 'stage': k + 1, 'reason': 'timeout', 'policy': 'abort'}]
    with open(os.path.join(res.logs, f'{wire.PLANT_NODE}.log'), encoding='utf-8',
              errors='replace') as fh:
        plant_log = fh.read().splitlines()
    abort = (f'p2 missed stage {k + 1} (timeout); aborted; raise timeout_s, or set '
             'on_timeout:=hold|zero '
             'to play on without it')
    assert [line for line in plant_log if 'missed stage' in line][0].endswith(abort), plant_log


@pytest.mark.timeout(120)
def test_recording_of_an_aborted_run_holds_every_completed_stage(killed_run):
    res = killed_run
    k = res.stages
    _conns, msgs = read_rosbags(res.record)
    lost = _last_control_lost(res, msgs)
    ev = evaluate(res.record)
    assert ev.stages == k - lost and ev.outcome == 'aborted' and not ev.truncated
    if lost:   # said, not hidden
        assert f'the plant played {k} stages but {k - 1} are complete in the recording' in ev.notes
    assert undocumented_keys(res.record) == set()
    assert [(f['player'], f['stage']) for f in ev.faults] == [('p2', k + 1)]
    states = by_stage(msgs, '/lqgame/state')
    outputs = by_stage(msgs, '/lqgame/output')
    # x_{k+1} went out; the plant got no answer of p2 to it
    assert sorted(states) == list(range(1, k + 2))
    assert sorted(outputs) == list(range(1, k + 1))
    assert all(len(v) == 1 for v in states.values()) and all(len(v) == 1 for v in outputs.values())
    game = load(PAPER).with_horizons(H)
    expected = ExpectedControls(game, H)
    for name, last in (('p1', k + 1), ('p2', k)):
        table = by_stage(msgs, f'/lqgame/control/{name}')
        # a control the killed p2 sent as it died may reach the recorder and not the plant (a
        # reliable sample whose writer is gone is not repaired for every reader): recorded, never
        # applied
        allowed = [list(range(1, last + 1))]
        if name == 'p2':
            allowed += [list(range(1, last + 2)), list(range(1, last))]
        assert sorted(table) in allowed, name
        for t in [t for t in sorted(table) if t <= last]:
            assert rel_close(table[t][0][1], expected(name, states[t][0][1], t))
    traj = simulate(game, FiniteHorizonStrategy(game, H), k - lost)
    for i, name in enumerate(game.names):
        assert rel_close(ev.costs[name], traj.cost[i])


def test_cli_names_the_fault_and_exits_non_zero(killed_run, monkeypatch, capsys):
    monkeypatch.setattr('lqgame_ros.launcher.run', lambda *a, **kw: killed_run)
    code = cli.main(['run', str(PAPER), '--stages', '5', '--json'])
    err = capsys.readouterr().err
    assert code == wire.EXIT_ABORTED
    assert (f'fault: p2 missed stage {killed_run.stages + 1} (timeout; its process exited with '
            '-9); '
            'aborted; a slow or stopped player: raise --timeout') in err


@pytest.mark.timeout(120)
def test_hold_policy_keeps_playing_with_the_last_control(tmp_path):
    """
    Paced run (20 Hz), p2 killed: every later stage holds p2's last control.

    The recording says so.
    """
    bag = tmp_path / 'bag'
    stages = 40
    launch = Launch(PAPER, stages, horizons=H, record=bag, rate_hz=20, on_timeout='hold')
    with launch:
        assert launch.wait_for_stage(8, timeout=60) >= 8
        os.kill(launch.nodes['lqgame_player_p2'], signal.SIGKILL)
        res = launch.wait(timeout=60)
    assert_gone(res.nodes.values())
    assert (
        res.outcome == 'completed_with_faults'
        and res.returncode == wire.EXIT_FAULTS
        and not res.ok
    )
    assert res.stages == stages
    held = [f for f in res.faults if f['player'] == 'p2']
    assert held and all(f['reason'] == 'late' and f['policy'] == 'hold' for f in held)
    stages_held = [f['stage'] for f in held]
    assert stages_held == list(range(stages_held[0], stages + 1))  # from the kill to the end
    assert all(f['applied'] == held[0]['applied'] for f in held)
    ev = evaluate(bag)
    assert ev.stages == stages  # the fault events fill in the held controls
    _conns, msgs = read_rosbags(bag)
    p2 = by_stage(msgs, '/lqgame/control/p2')
    last_sent = max(t for t in p2 if t < stages_held[0])
    assert held[0]['applied'] == pytest.approx(list(p2[last_sent][0][1]), rel=0, abs=0)
    for name in H:
        assert rel_close(ev.costs[name], res.plant_costs[name])  # evaluate == the plant's own sum
    assert ev.max_output_residual < 1e-12 and ev.max_state_residual < 1e-12
    assert undocumented_keys(bag) == set()  # fault events with 'applied' included


def _stages_said(line):
    """Return how many stages a fault line says its player missed."""
    for pattern in (r'missed (\d+) stages in \d+ runs', r'missed stages \d+-\d+ \((\d+) stages'):
        found = re.search(pattern, line)
        if found:
            return int(found.group(1))
    assert re.search(r'missed stage \d+ \(', line), line
    return 1


@pytest.mark.timeout(600)
def test_a_long_held_run_says_its_faults_in_a_few_lines(tmp_path, monkeypatch, capsys):
    """10,000 paced stages, p2 killed at stage 10 under hold: few fault lines, every fault kept."""
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    stages = 10000
    launch = Launch(PAPER, stages, horizons=H, record=bag, rate_hz=500, on_timeout='hold',
                    log_dir=str(logs))
    with launch:
        assert launch.wait_for_stage(10, timeout=120) >= 10
        os.kill(launch.nodes['lqgame_player_p2'], signal.SIGKILL)
        res = launch.wait(timeout=540)
    assert_gone(res.nodes.values())
    assert res.outcome == 'completed_with_faults' and res.stages == stages
    held = [f for f in res.faults if f['player'] == 'p2']
    assert len(held) > 9000 and len(res.payload()['faults']) == len(res.faults)  # all in --json
    monkeypatch.setattr('lqgame_ros.launcher.run', lambda *a, **kw: res)
    code = cli.main(['run', str(PAPER), '--stages', str(stages), '--json'])
    err = capsys.readouterr().err
    assert code == wire.EXIT_FAULTS
    lines = [line for line in err.splitlines() if 'fault:' in line]
    assert 1 <= len(lines) <= 5, err
    # p2's ranges (under load it may also be late at 500 Hz before the kill: another range)
    p2_lines = [line for line in lines if line.startswith('lqgame run: fault: p2 missed ')]
    assert sum(_stages_said(line) for line in p2_lines) == len(held), p2_lines
    assert held[-1]['stage'] == stages
    p2_line = next(line for line in p2_lines if f'-{stages} (' in line or f'to {stages} (' in line)
    assert 'its process exited with -9' in p2_line, p2_line
    assert f'its log {logs}/lqgame_player_p2.log' in p2_line
    assert '--on-timeout hold|zero' not in err  # the policy in force is not offered as the fix
    ev = evaluate(bag)
    recorded = [{k: v for k, v in f.items() if k not in ('event', 'run_id')} for f in ev.faults]
    # the recording's fault events are the plant's, every one, in order: the plant holds x_t
    # while the recorder has not written its fault events (a loaded recorder lags behind)
    assert recorded == res.faults, (len(recorded), len(res.faults))
    code = cli.main(['evaluate', str(bag)])
    out = capsys.readouterr().out
    ranges = [line.strip() for line in out.splitlines()
              if line.startswith('    p') or ' faults: p' in line]
    assert code == 0 and 1 <= len(ranges) <= 5, out
    p2_recorded = len([f for f in recorded if f['player'] == 'p2'])
    p2_ranges = [line for line in ranges if line.startswith('p2 missed')]
    assert sum(_stages_said(line) for line in p2_ranges) == p2_recorded, out


@pytest.mark.timeout(60)
@pytest.mark.parametrize('node,params,message', [
    ('plant', [],
     'game_file: parameter is required (the game file, or the name of a shipped game); '
     'e.g. --ros-args -p game_file:=paper_example'),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'on_timeout:=explode'],
     "on_timeout: must be one of abort, hold, zero, got 'explode'; choose from abort, hold, zero"),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'on_timeout:=hodl'],
     "on_timeout: must be one of abort, hold, zero, got 'hodl'; did you mean 'hold'? (choose from "
     "abort, hold, zero)"),
    # rclpy's own type check, reworded
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'on_timeout:=3'],
     "on_timeout: expected a STRING, got 3 (INTEGER); quote a value that would read as a number "
     "or a bool, "
     "e.g. -p on_timeout:=\"'3'\""),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'stages:=0'],
     'stages: must be a positive integer, got 0; e.g. -p stages:=60'),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'timeout_s:=0'],
     'timeout_s: must be a positive number, got 0.0; seconds to wait for each control, e.g. -p '
     'timeout_s:=10.0'),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'rate_hz:=-1'],
     'rate_hz: must be >= 0, got -1.0; stages per second, e.g. -p rate_hz:=20.0 (0: lockstep, as '
     'fast as possible)'),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'recorder_window:=-5'],
     'recorder_window: must be an integer >= 0, got -5; stages the plant may run ahead of the '
     'recorder, '
     'e.g. -p recorder_window:=256'),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'recorder_window:=4'],
     'recorder_window: must be 0 or at least 32, got 4 (the recorder reports its progress every '
     '16 '
     'outputs); e.g. -p recorder_window:=32'),
    ('player', [],
     "player: parameter is required (this player's name in the game); e.g. --ros-args -p "
     "player:=p1"),
    ('player', ['-p', 'player:=nobody', '-p', f'game_file:={PAPER}'],
     "player: unknown player 'nobody'; the game has p1, p2"),
    ('player', ['-p', 'player:=P1', '-p', f'game_file:={PAPER}'],
     "player: unknown player 'P1'; did you mean 'p1'? (the game has p1, p2)"),
    ('player', ['-p', 'player:=p1', '-p', 'horizon:=-3', '-p', f'game_file:={PAPER}'],
     'horizon: must be a positive integer or "inf", got -3; e.g. 10, or inf for the limiting FNE '
     'gain'),
    ('player', ['-p', 'player:=p1', '-p', 'plant_wait_warn_s:=-1'],
     'plant_wait_warn_s: must be a number >= 0, got -1.0; e.g. -p plant_wait_warn_s:=30 (0: never '
     'warn)'),
    ('recorder', [],
     'output: parameter is required (the recording directory, created: it must not exist or be '
     'empty); e.g. --ros-args -p output:=runs/my_run'),
    ('player', ['-p', 'player:=p1', '-p', 'horizn:=3'],
     "horizn: lqgame_player_p1 has no such parameter; did you mean 'horizon'? (--help lists them: "
     "player, horizon, "
     "game_file, exit_on_done, run_id, plant_wait_warn_s, key_file, belief_file, plant_lost_s)"),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'on_timout:=hold'],
     "on_timout: lqgame_plant has no such parameter; did you mean 'on_timeout'? (--help lists "
     "them: game_file, "
     "stages, x0, timeout_s, on_timeout, rate_hz, wait_for_recorder, wait_for_readers, "
     "recorder_window, "
     "startup_timeout_s, "
     "drain_timeout_s, stall_timeout_s, result_file, run_id, progress_period_s, key_file, noise, "
     "seed, horizons)"),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'stage:=10'],
     "stage: lqgame_plant has no such parameter; did you mean 'stages'? (--help lists them: "
     "game_file, "
     "stages, x0, timeout_s, on_timeout, rate_hz, wait_for_recorder, wait_for_readers, "
     "recorder_window, "
     "startup_timeout_s, "
     "drain_timeout_s, stall_timeout_s, result_file, run_id, progress_period_s, key_file, noise, "
     "seed, horizons)"),
    ('plant', ['-p', f'game_file:={PAPER}', '-p', 'run_id:=two words'],
     "run_id: 'two words' is not a run id (1-64 letters, digits, _ or -); e.g. -p run_id:=r"),
    ('player', ['-p', 'player:=p1', '-p', 'key_file:=/nonexistent/key.hex'],
     'key_file: /nonexistent/key.hex: no such file; give the key file of the run (lqgame run '
     '--authenticate writes '
     'key.hex in its log directory), or write one with `lqgame key PATH`'),
])
def test_bad_node_parameters_exit_2(node, params, message, tmp_path):
    """One error line, ``<field>: <fact>; <what to do>``, and exit code 2 before any work."""
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path)
        proc = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'node', node, '--ros-args', *params],
                              capture_output=True, text=True, timeout=50, env=env)
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith('[ERROR]')]
    assert len(errors) == 1, proc.stderr
    if message.endswith('run_id:=r'):  # a random example id follows
        assert re.search(re.escape(']: ' + message) + r'[0-9a-f]{11}$', errors[0]), errors[0]
    else:
        assert errors[0].endswith(']: ' + message), proc.stderr


@pytest.mark.parametrize('node', ['plant', 'player', 'recorder'])
def test_node_help_lists_every_parameter(node):
    module = importlib.import_module(f'lqgame_ros.runtime.{node}')
    for argv in (
        [PY, '-m', f'lqgame_ros.runtime.{node}', '--help'],
        [PY, '-m', 'lqgame_ros.cli', 'node', node, '--help'],
    ):
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=50)
        assert proc.returncode == 0 and proc.stderr == '', proc.stderr
        lines = proc.stdout.splitlines()
        assert lines[0].startswith('usage: ') and '--ros-args' in lines[0]
        for p in module.PARAMETERS:
            row = next(line for line in lines if line.split()[:1] == [p.name])
            assert p.type_name in row and p.description in row
            assert ('required' if p.required else repr(p.default)) in row


@pytest.mark.parametrize('args, fixed', [(['-p', 'game_file:=x.yaml'], '-p game_file:=x.yaml'),
                                         (['game_file:=x.yaml'], '-p game_file:=x.yaml'),
                                         (['--params-file', 'f.yaml'], '--params-file f.yaml')])
def test_node_arguments_without_ros_args_are_refused(args, fixed):
    proc = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'node', 'plant', *args],
                          capture_output=True, text=True,
                          timeout=50)
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr
    line, = proc.stderr.splitlines()
    assert line.startswith('lqgame-plant: ') and 'did you forget --ros-args?' in line
    assert line.endswith(f'e.g. lqgame-plant --ros-args {fixed}')


@pytest.mark.timeout(60)
def test_events_executor_runs_too(tmp_path):
    """
    The EventsExecutor (the default), asked for explicitly.

    Plays the same game to the same numbers.
    """
    res = launch_mod.run(PAPER, 30, horizons=H, record=tmp_path / 'bag', executor='events',
                         timeout=50)
    assert_gone(res.nodes.values())
    assert res.ok, (res.errors, res.faults)
    game = load(PAPER).with_horizons(H)
    traj = simulate(game, FiniteHorizonStrategy(game, H), 30)
    for i, name in enumerate(game.names):
        assert rel_close(res.costs[name], traj.cost[i])
