"""
An independent plant and player.

examples/third_party, plain Cyclone DDS, written from docs/protocol.md alone; interoperate with the
project's nodes.

Each run is on its own leased domain with LOCALHOST discovery. The recording is judged by
``lqgame evaluate --json`` against an independent truth: :func:`lqgame_ros.core.simulate` of
the finite-horizon strategy profile, and the strategy deviation of every player.
"""

import importlib.util
import json
import os
import secrets
import signal
import subprocess
import time
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('cyclonedds')

from lqgame_ros.core import FiniteHorizonStrategy, simulate  # noqa: E402
from lqgame_ros.gamefile import load_game  # noqa: E402

try:
    from lqgame_ros.launcher import isolated_domain
except ImportError:  # the launcher's home in older trees
    from lqgame_ros.runtime.launch import isolated_domain

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parent.parent
GAME = ROOT / 'config' / 'paper_example.yaml'
THIRD = ROOT / 'examples' / 'third_party'
STAGES = 60
HORIZONS = {'p1': 3, 'p2': 8}
RUN_S = 120  # a run that has not ended by then has hung


def _env():
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(ROOT), env.get('PYTHONPATH')) if p)
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    return env


@contextmanager
def processes(tmp_path):
    """
    Yield ``start(name, argv)``, which starts a process with its log in ``tmp_path``.

    None survives the block.
    """
    procs = {}
    env = _env()

    def start(name, argv):
        log = open(tmp_path / f'{name}.log', 'wb')
        procs[name] = (subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                        cwd=ROOT,
                                        start_new_session=True), log)
        return procs[name][0]

    try:
        yield start
    finally:
        for proc, _ in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for proc, log in procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            log.close()


def _logs(tmp_path):
    return '\n'.join(f'--- {p.name}\n{p.read_text(errors="replace")[-3000:]}'
                     for p in sorted(tmp_path.glob('*.log')))


def _wait_all(procs, tmp_path):
    codes = {}
    for name, proc in procs.items():
        try:
            codes[name] = proc.wait(timeout=RUN_S)
        except subprocess.TimeoutExpired:
            codes[name] = None
    assert codes == {name: 0 for name in procs}, _logs(tmp_path)


def project_plant(key=None, run_id='tp'):
    argv = [sys.executable, '-m', 'lqgame_ros.runtime.plant', '--ros-args', '-p',
            f'game_file:={GAME}',
            '-p', f'stages:={STAGES}', '-p', 'wait_for_recorder:=true', '-p', f'run_id:={run_id}']
    return argv + (['-p', f'key_file:={key}'] if key else [])


def project_player(name, key=None):
    argv = [sys.executable, '-m', 'lqgame_ros.runtime.player', '--ros-args', '-p',
            f'player:={name}',
            '-p', f'horizon:={HORIZONS[name]}']
    return argv + (['-p', f'key_file:={key}'] if key else [])


def project_recorder(bag, key=None):
    argv = [sys.executable, '-m', 'lqgame_ros.runtime.recorder', '--ros-args', '-p',
            f'output:={bag}']
    return argv + (['-p', f'key_file:={key}'] if key else [])


def our_player(name, key=None):
    argv = [sys.executable, str(THIRD / 'player.py'), '--player', name, '--horizon',
            str(HORIZONS[name]),
            '--timeout', str(RUN_S - 20)]
    return argv + (['--key-file', str(key)] if key else [])


def our_plant(result, key=None, run_id='tq'):
    argv = [sys.executable, str(THIRD / 'plant.py'), '--game-file', str(GAME), '--stages',
            str(STAGES),
            '--recorder', '--run-id', run_id, '--result-file', str(result)]
    return argv + (['--key-file', str(key)] if key else [])


def _third_party_wire():
    """examples/third_party/wire.py, loaded under its own name."""
    spec = importlib.util.spec_from_file_location('third_party_wire', THIRD / 'wire.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _key_file(tmp_path):
    path = tmp_path / 'key.hex'
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, 'w') as fh:
        fh.write(secrets.token_hex(32) + '\n')
    return path


def _truth():
    game = load_game(GAME)
    return simulate(game, FiniteHorizonStrategy(game, HORIZONS), STAGES)


def _check_recording(bag, authenticated):
    out = subprocess.run([sys.executable, '-m', 'lqgame_ros.cli', 'evaluate', '--json', str(bag)],
                         capture_output=True, text=True, env=_env(), cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    ev = json.loads(out.stdout)
    truth = _truth()
    assert ev['outcome'] == 'completed' and ev['stages'] == STAGES
    assert ev['authenticated'] is authenticated
    assert ev['horizons'] == HORIZONS
    assert ev['faults'] == [] and ev['duplicates'] == {}
    assert ev['rejected'] == {'p1': {}, 'p2': {}}
    for topic in ('/lqgame/state', '/lqgame/output', '/lqgame/control/p1', '/lqgame/control/p2'):
        assert ev['message_counts'][topic] == STAGES, topic
    scale = max(1.0, float(np.abs(truth.u).max()))
    for i, name in enumerate(('p1', 'p2')):
        player = ev['players'][name]
        assert player['cost'] == pytest.approx(truth.cost[i], rel=1e-9, abs=0), name
        assert player['strategy_deviation'] <= 1e-12 * scale, name
        assert player['plays_strategy'] is True
    return ev


@pytest.mark.parametrize('authenticated', [False, True], ids=['open', 'authenticated'])
def test_our_player_with_project_plant_recorder_and_player(tmp_path, authenticated):
    key = _key_file(tmp_path) if authenticated else None
    bag = tmp_path / 'bag'
    with isolated_domain(), processes(tmp_path) as start:
        procs = {
            'plant': start('plant', project_plant(key)),
            'recorder': start('recorder', project_recorder(bag, key)),
            'p1': start('p1', project_player('p1', key)),
            'p2': start('p2', our_player('p2', key)),
        }
        _wait_all(procs, tmp_path)
    _check_recording(bag, authenticated)
    assert 'done: completed, answered 60 stages, refused {}' in (tmp_path / 'p2.log').read_text()


@pytest.mark.parametrize('authenticated', [False, True], ids=['open', 'authenticated'])
def test_our_plant_with_project_players_and_recorder(tmp_path, authenticated):
    key = _key_file(tmp_path) if authenticated else None
    bag, result = tmp_path / 'bag', tmp_path / 'result.json'
    with isolated_domain(), processes(tmp_path) as start:
        procs = {
            'plant': start('plant', our_plant(result, key)),
            'recorder': start('recorder', project_recorder(bag, key)),
            'p1': start('p1', project_player('p1', key)),
            'p2': start('p2', project_player('p2', key)),
        }
        _wait_all(procs, tmp_path)
    ev = _check_recording(bag, authenticated)
    done = json.loads(result.read_text())
    truth = _truth()
    assert done['outcome'] == 'completed' and done['rejected'] == {'p1': {}, 'p2': {}}
    closed = done['recorder_closed']  # the project's recorder agrees with our `expect`
    assert closed['state'] == 'closed' and closed['complete'] is True and closed['run_id'] == 'tq'
    np.testing.assert_allclose([done['costs']['p1'], done['costs']['p2']], truth.cost, rtol=1e-9,
                               atol=0)
    np.testing.assert_allclose(done['final_state'], truth.x[-1], rtol=1e-9, atol=1e-12)
    assert [ev['players'][p]['cost'] for p in ('p1', 'p2')] == [done['costs']['p1'],
                                                                done['costs']['p2']]


def test_our_plant_and_player_with_project_recorder(tmp_path):
    """Both independent nodes, the project's p1 and recorder: one authenticated run."""
    key = _key_file(tmp_path)
    bag, result = tmp_path / 'bag', tmp_path / 'result.json'
    with isolated_domain(), processes(tmp_path) as start:
        procs = {
            'plant': start('plant', our_plant(result, key)),
            'recorder': start('recorder', project_recorder(bag, key)),
            'p1': start('p1', project_player('p1', key)),
            'p2': start('p2', our_player('p2', key)),
        }
        _wait_all(procs, tmp_path)
    _check_recording(bag, True)


def _run_with_forged_hellos(tmp_path):
    """
    Return an authenticated run of the project's plant and p1 in which, before our p2 starts.

    a process on the domain without the key sends a wrongly signed and an unsigned hello for p2
    (horizon 1). Returns every status event of the run, verified with the key.
    """
    wire = _third_party_wire()
    key = _key_file(tmp_path)
    secret, wrong = wire.read_key(key), bytes(32)
    events = []
    with isolated_domain(), processes(tmp_path) as start:
        plant = start('plant', [sys.executable, '-m', 'lqgame_ros.runtime.plant', '--ros-args',
                                '-p', f'game_file:={GAME}', '-p', f'stages:={STAGES}', '-p',
                                'run_id:=tf',
                                '-p', f'key_file:={key}'])
        p1 = start('p1', project_player('p1', key))
        node = wire.Node()
        status = node.reader('/lqgame/status')
        hello = node.writer('/lqgame/hello')
        deadline = wire.Deadline(RUN_S)

        def wait_for(pred, within=None):
            until = wire.Deadline(within) if within else deadline
            while not until.passed():
                for s in wire.take(status):
                    obj, reason = wire.parse_json(secret, '/lqgame/status', s.data)
                    assert reason is None, s.data
                    events.append(obj)
                if any(pred(e) for e in events):
                    return True
                time.sleep(0.05)
            return False

        assert wait_for(lambda e: e['event'] == 'waiting'), _logs(tmp_path)
        forged = wire.to_json({'player': 'p2', 'run_id': 'tf', 'horizon': 1,
                               'control_subscribers': 1})
        hello.write(wire.String_(data=wire.sign_json(wrong, '/lqgame/hello', forged)))
        hello.write(wire.String_(data=forged))
        # the plant reads hellos as they come: give it the time a refusal takes to be reported
        wait_for(lambda e: e['event'] == 'rejected', within=3)
        p2 = start('p2', our_player('p2', key))
        _wait_all({'plant': plant, 'p1': p1, 'p2': p2}, tmp_path)
        assert wait_for(lambda e: e['event'] == 'done'), _logs(tmp_path)
    return events


def test_forged_hellos_never_used(tmp_path):
    events = _run_with_forged_hellos(tmp_path)
    start_event = next(e for e in events if e['event'] == 'start')
    done = next(e for e in events if e['event'] == 'done')
    assert start_event['horizons'] == HORIZONS
    assert done['outcome'] == 'completed'
    np.testing.assert_allclose([done['costs']['p1'], done['costs']['p2']], _truth().cost,
                               rtol=1e-9, atol=0)


def test_forged_hellos_reported_as_rejected(tmp_path):
    events = _run_with_forged_hellos(tmp_path)
    rejected = [e for e in events if e['event'] == 'rejected']
    assert any(e['player'] == 'p2' and e['reason'] == 'auth' and e['count'] >= 1
               for e in rejected), events
