"""
Ctrl-C / SIGTERM to ``lqgame run`` at any moment, and what it says then; a SIGKILLed recorder.

Orphans are found independently of the launcher's bookkeeping: every node it
starts has ``LQGAME_PARENT_PID=<launcher pid>`` in its environment, so after
the launcher has exited no process on the machine may carry that variable.
"""

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest
import yaml

from runtime_helpers import (
    assert_gone, by_stage, PAPER, PY, read_rosbags, run_cli, takes_ctrl_c, wait_until)

from lqgame_ros.bag import open_bag
from lqgame_ros.launcher import Launch

pytestmark = pytest.mark.ros

pytestmark = [pytest.mark.ros, pytest.mark.slow]

H = {'p1': 3, 'p2': 8}


def children_of_launcher(launcher_pid):
    """Pids of live processes started by the launcher ``launcher_pid`` (from their environment)."""
    mark = f'LQGAME_PARENT_PID={launcher_pid}'.encode()
    out = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/environ', 'rb') as fh:
                env = fh.read().split(b'\0')
            with open(f'/proc/{entry}/stat', 'rb') as fh:
                state = fh.read().rsplit(b')', 1)[1].split()[0]
        except OSError:
            continue
        if mark in env and state != b'Z':
            out.append(int(entry))
    return out


def assert_finalised(bag):
    """Assert the recording (if the recorder created it) is whole and rosbags reads all of it."""
    if not (bag.exists() and any(bag.glob('*.mcap'))):
        return None
    reader = open_bag(bag)
    assert not reader.truncated, 'the recording was not finalised'
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    _conns, msgs = read_rosbags(bag)
    assert len(msgs) == sum(reader.message_counts.values()) == info['message_count']
    states = by_stage(msgs, '/lqgame/state')
    assert all(len(v) == 1 for v in states.values())
    return msgs


def _leads_session(pid):
    try:
        with open(f'/proc/{pid}/stat', 'rb') as fh:
            return int(fh.read().rsplit(b')', 1)[1].split()[3]) == pid
    except (OSError, IndexError, ValueError):
        return False


def _nodes_of_launcher(launcher_pid):
    """
    Pids of the launcher's node processes: each leads its own session.

    Its fork server, if any, does not.
    """
    return [pid for pid in children_of_launcher(launcher_pid) if _leads_session(pid)]


def _moment_handshake(proc, bag, logs):
    # p2 is external and never started: the run waits in its handshake, everything else is up
    nodes = _nodes_of_launcher(proc.pid)
    return bool(len(nodes) == 3 and (bag / 'metadata.yaml').exists()
                and len(list(Path(logs).glob('python_*.log'))) == 3)


@pytest.mark.timeout(600)   # the bound under load; every wait below is on a condition
@pytest.mark.parametrize('moment,sig', [
    ('at-once', signal.SIGTERM),        # while the launcher spawns / the nodes import
    ('handshake', signal.SIGINT),       # nodes up, discovery / handshake in progress, no stage yet
    ('handshake', signal.SIGTERM),
    # the plant is done (result written), nodes are winding down
    ('finishing', signal.SIGTERM),
])
def test_signal_to_lqgame_run_at_any_moment(tmp_path, moment, sig):
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    args = [PY, '-m', 'lqgame_ros.cli', 'run', str(PAPER), '--record', str(bag), '--log-dir',
            str(logs),
            '--horizon', 'p1=3', '--horizon', 'p2=8']
    if moment == 'handshake':   # a start-up timeout longer than any load: the run waits for p2
        args += ['--stages', '50', '--external-player', 'p2', '--startup-timeout', '500']
    elif moment == 'finishing':
        args += ['--stages', '300']
    else:
        args += ['--stages', '100000']
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=takes_ctrl_c)
    try:
        # each wait ends on its condition or on the run's end (then the assertion says which)
        if moment == 'at-once':
            assert wait_until(lambda: _nodes_of_launcher(proc.pid) or proc.poll() is not None,
                              550, 0.005) and proc.poll() is None, 'no node started'
        elif moment == 'handshake':
            assert wait_until(lambda: _moment_handshake(proc, bag, logs)
                              or proc.poll() is not None,
                              550, 0.02) and proc.poll() is None, 'the nodes did not come up'
        else:
            assert wait_until(lambda: (logs / 'result.json').exists() or proc.poll() is not None,
                              550, 0.002)
        seen = children_of_launcher(proc.pid)
        proc.send_signal(sig)
        _out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if moment == 'finishing':
        assert proc.returncode in (0, 130), err  # the run may be over by the time the signal lands
    else:
        assert proc.returncode == 130, err
    assert 'Traceback' not in err, err
    if proc.returncode == 130:  # what was played and where the logs are
        last = err.rstrip().splitlines()[-1]
        assert last.startswith(f'lqgame run: interrupted: {_played(logs)} of '
                               f'{args[args.index("--stages") + 1]} '
                               'stages, interrupted') and last.endswith(
                                   f'; node logs in {logs}'), err
    # no orphans: nothing the launcher started is alive (children of an interrupted spawn leave by
    # themselves once they see that their launcher is gone)
    wait_until(lambda: not children_of_launcher(proc.pid), 20, 0.1)
    assert children_of_launcher(proc.pid) == []
    assert_gone(seen)
    msgs = assert_finalised(bag)
    if moment == 'handshake':
        # no stage was played; a recorder signalled while still starting leaves nothing (no empty
        # recording)
        assert (msgs is None and not bag.exists()) or not by_stage(msgs, '/lqgame/state')
    if moment == 'finishing':
        assert msgs is not None and by_stage(msgs, '/lqgame/state')
        result = json.loads((logs / 'result.json').read_text())
        assert result['outcome'] == 'completed' and result['stages'] == 300


def _played(logs):
    """Stages the plant says it played (its result file; 0 if it wrote none)."""
    try:
        return json.loads((Path(logs) / 'result.json').read_text())['stages']
    except (OSError, ValueError):
        return 0


@pytest.mark.timeout(90)
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_interrupted_run_summarises(tmp_path, sig):
    """
    A signal mid-run: the stages played, the recording kept and how to evaluate it.

    Outcome interrupted.
    """
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    # hold: a player late at 100 Hz on a loaded machine must not end the run before the signal
    proc = subprocess.Popen([PY, '-m', 'lqgame_ros.cli', 'run', str(PAPER), '--stages', '100000',
                             '--rate', '100', '--on-timeout', 'hold',
                             '--record', str(bag), '--log-dir', str(logs), '--json'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=takes_ctrl_c)
    try:
        assert wait_until(lambda: 'starting' in _read(logs / 'lqgame_plant.log')
                          or proc.poll() is not None, 60, 0.02)
        assert proc.poll() is None
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and 'Traceback' not in err, err
    result = json.loads((logs / 'result.json').read_text())
    assert result['outcome'] == 'interrupted'
    payload = json.loads(out)
    assert payload['outcome'] == 'interrupted' and payload['interrupted'] is True and payload[
        'ok'] is False
    assert payload['stages'] == result['stages'] and payload['record'] == str(bag) and payload[
        'logs'] == str(logs)
    assert err.rstrip().splitlines()[-1] == (
        f'lqgame run: interrupted: {result["stages"]} of 100000 stages, interrupted; recording '
        f'kept in {bag} '
        f'(next: lqgame evaluate {bag}); node logs in {logs}'), err
    ev = run_cli('evaluate', bag, '--json')
    assert ev.returncode == 0, ev.stderr
    assert json.loads(ev.stdout)['stages'] <= result['stages']


@pytest.mark.timeout(90)
def test_interrupted_recording_says_interrupted(tmp_path):
    bag = tmp_path / 'bag'
    # hold: a player late at 100 Hz on a loaded machine must not end the run before the signal
    launch = Launch(PAPER, 100000, horizons=H, record=bag, rate_hz=100, on_timeout='hold')
    with launch:
        assert launch.wait_for_stage(5, timeout=60) >= 5
        res = launch.interrupted_result()
    assert res.outcome == 'interrupted' and res.returncode == 130
    ev = run_cli('evaluate', bag, '--json')
    assert json.loads(ev.stdout)['outcome'] == 'interrupted'


def _read(path):
    try:
        return Path(path).read_text()
    except OSError:
        return ''


@pytest.mark.timeout(300)
def test_recorder_sigkill_evaluate_names_truncation(tmp_path):
    """
    Recorder SIGKILLed mid-run: every flushed chunk reads.

    ``lqgame evaluate`` says TRUNCATED and costs it.
    """
    bag = tmp_path / 'bag'
    launch = Launch(PAPER, 100000, horizons=H, record=bag, rate_hz=200, on_timeout='hold')
    with launch:
        assert launch.wait_for_stage(300) >= 300  # > 1 s: chunks were flushed (or the plant ended)
        info_before = yaml.safe_load((bag / 'metadata.yaml').read_text())[
            'rosbag2_bagfile_information']
        os.kill(launch.nodes['lqgame_recorder'], signal.SIGKILL)
        res = launch.wait()   # the launcher ends the run on the recorder's death
    assert_gone(res.nodes.values())
    assert res.exit_codes['lqgame_recorder'] == -signal.SIGKILL and not res.ok
    assert res.errors[
        0] == 'lqgame_recorder was killed by signal 9; see lqgame_recorder.log in the node logs', \
        res.errors
    reader = open_bag(bag)
    assert reader.truncated
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    held = sum(reader.message_counts.values())
    # the recording holds at least what metadata.yaml said was flushed before the kill, and
    # metadata.yaml (rewritten after every chunk) counts exactly what the file holds
    assert held >= info_before['message_count'] and held == info['message_count']
    _conns, msgs = read_rosbags(bag)
    assert len(msgs) == held
    human = run_cli('evaluate', bag)
    assert human.returncode == 0, human.stderr
    assert 'TRUNCATED' in human.stdout and 'evaluated what it holds' in human.stdout
    js = run_cli('evaluate', bag, '--json')
    out = json.loads(js.stdout)
    assert out['truncated'] is True and out['stages'] >= 1  # what the flushed chunks hold
    states = by_stage(msgs, '/lqgame/state')
    assert out['stages'] <= max(states)
    assert all(out['players'][n]['cost'] > 0 for n in H)
