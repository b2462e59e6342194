"""
Smoke tests of examples/: each script runs as a user runs it and its output is checked.

Every script runs as a subprocess (``sys.executable``, or bash for the shell
script) in its own session, from a fresh temporary directory (so none of them
depends on the working directory), with few stages. Scripts that call
``launch.run`` pick their own ROS domain; ``players_by_hand.sh`` leases one
through ``lqgame domain`` unless it is given ROS_DOMAIN_ID (both ways run);
``replay_listener.py`` runs inside this process's ``isolated_domain()``.
After each script its process group and every node pid it printed must be
gone.
"""

import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
import yaml

from runtime_helpers import (
    assert_gone, domain_held, lease_holder_command, load, PAPER, PY, rel_close, ROOT,
    stop_processes, THREE, wait_until)

from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs, simulate
from lqgame_ros.protocol.recording import read_recording
from lqgame_ros.protocol.evaluate import evaluate
from lqgame_ros.launcher import LEASE_ENV, allocate_domain, child_env, isolated_domain, run

pytestmark = pytest.mark.ros

EXAMPLES = ROOT / 'examples'
PAPER_K = {'p1': [-0.527, 0.217, 0.075], 'p2': [-0.160, -0.210, 0.306]}
PAPER_L = {'p1': 1.235, 'p2': -0.401}
PAPER_J = {'p1': 38.784, 'p2': 17.050}
FLOAT = r'[-+]?\d+\.\d+(?:e[-+]\d+)?'


def _env(base=None):
    env = dict(os.environ if base is None else base)
    env['OPENBLAS_NUM_THREADS'] = '1'
    env.setdefault('PYTHON', sys.executable)  # the scripts' interpreter: the one running the tests
    return env


def _no_domain_env():
    """Return the user's environment without any ROS domain: the script must lease one itself."""
    env = _env()
    for name in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', LEASE_ENV):
        env.pop(name, None)
    env['ROS_LOCALHOST_ONLY'] = '1'  # deprecated: `lqgame domain` must drop it
    return env


def _leased_domain(out):
    """Return the domain `lqgame domain` leased for the script, from its notice."""
    m = re.search(r'^lqgame domain: ROS_DOMAIN_ID=(\d+) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST',
                  out, re.M)
    assert m, out
    return m.group(1)


def run_example(args, cwd, env=None, timeout=60):
    """Run one example to completion; returns (returncode, output). Leaves nothing running."""
    proc = subprocess.Popen([str(a) for a in args], cwd=cwd, env=env or _env(),
                            stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop_processes([proc], grace=5, orphans=True)
        out, _ = proc.communicate()
        pytest.fail(f'{args[1]} did not finish within {timeout} s:\n{out}')
    try:
        assert_gone([proc.pid])       # nothing left in the script's process group
    finally:
        stop_processes([proc], grace=5, orphans=True)
    return proc.returncode, out


def _pids(out):
    pids = [int(p) for p in re.findall(r'\bpid (\d+)', out)]
    assert pids, out
    return pids


def _is_png(path):
    return path.is_file() and path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def three_bag(tmp_path_factory):
    """
    Return a short recording of the three-player game.

    2-input player, time-varying reference.
    """
    path = tmp_path_factory.mktemp('three') / 'bag'
    res = run(THREE, 12, record=path, timeout=60)
    assert_gone(res.nodes.values())
    assert res.ok, (res.errors, res.faults)
    return path


@pytest.mark.timeout(90)
def test_paper_example(tmp_path):
    bag, figs = tmp_path / 'bag', tmp_path / 'figs'
    code, out = run_example([PY, EXAMPLES / 'paper_example.py', '--stages', 20, '--out', bag,
                             '--plots', figs],
                            cwd=tmp_path)
    assert code == 0, out
    assert_gone(_pids(out))
    # 1. the limiting FNE printed next to the paper, equal to it to 3 decimals
    for name in ('p1', 'p2'):
        K = [float(v) for v in re.search(rf'{name}: K\* = \[([^\]]*)\]', out).group(1).split(',')]
        assert [round(k, 3) for k in K] == PAPER_K[name], (name, K)
        L = float(re.search(rf'{name}: L\* = \[({FLOAT})\]', out).group(1))
        assert round(L, 3) == PAPER_L[name]
        J = float(re.search(rf'{name}: J  = ({FLOAT})', out).group(1))
        assert abs(J - PAPER_J[name]) < 5e-3
    # 2. the sweep converges: the gap to the limit shrinks from T = 10 on and is tiny at T = 50
    rows = {int(m.group(1)): [float(v) for v in m.group(2).split()]
            for m in re.finditer(rf'^\s+(\d+)((?:\s+{FLOAT}){{4}})\s*$', out, re.M)}
    assert {1, 10, 20, 30, 50} <= set(rows)
    for col in (1, 3):  # |J~ - J| of p1, p2
        gaps = [rows[T][col] for T in (10, 20, 30, 50)]
        assert gaps == sorted(gaps, reverse=True) and gaps[-1] < 1e-6, gaps
    # 3. Theorem 1: printed where it applies, never violated
    assert 'no bound' in out and 'VIOLATED' not in out
    assert len(re.findall(r'\bholds$', out, re.M)) == 8
    # 4. the printed recorded costs are evaluate's, and the core's over the same stages
    ev = evaluate(bag)
    assert ev.stages == 20 and ev.outcome == 'completed' and ev.horizons == {'p1': 3, 'p2': 8}
    game = load(PAPER).with_horizons(ev.horizons)
    core = simulate(game, FiniteHorizonStrategy(game), 20).cost
    for i, name in enumerate(('p1', 'p2')):
        m = re.search(rf'^\s+{name}\s+\d+\s+({FLOAT})\s+({FLOAT})\s+({FLOAT})', out, re.M)
        recorded, printed_core = float(m.group(1)), float(m.group(2))
        assert abs(recorded - ev.costs[name]) <= 1e-9 * max(1, abs(ev.costs[name]))
        assert rel_close(ev.costs[name], core[i]) and abs(printed_core
                                                          - core[i]) <= 1e-9 * abs(core[i])
    for fig in ('gains.png', 'costs.png', 'run.png'):
        assert _is_png(figs / fig), fig


@pytest.mark.timeout(90)
def test_three_players(tmp_path):
    bag = tmp_path / 'bag'
    code, out = run_example([PY, EXAMPLES / 'three_players.py', '--stages', 12, '--horizon',
                             'p3=16',
                             '--out', bag], cwd=tmp_path)
    assert code == 0, out
    assert_gone(_pids(out))
    game = load(THREE)
    # part 1: the row "p3 at T = 16, the others at the file's 6 and 10" is the core's closed-loop
    # cost
    horizons = {'p1': 6, 'p2': 10, 'p3': 16}
    want = closed_loop_costs(game, FiniteHorizonStrategy(game, horizons))
    section = out[out.index('p3 changes its horizon'):]
    row = re.search(r'^\s+16((?:\s+' + FLOAT + r'\*?\s*[-+]\d+\.\d+){3})', section, re.M).group(1)
    printed = [float(v) for v in re.findall(r'(\d+\.\d+)\*?\s*[-+]', row)]
    np.testing.assert_allclose(printed, want, atol=1e-6)
    # part 2: the ROS run at heterogeneous horizons matches the core
    u_diff = float(re.search(
        rf'max \|u recorded - u core\| over 12 stages and 3 players: ({FLOAT})', out).group(1))
    assert u_diff < 1e-9
    ev = evaluate(bag)
    assert ev.stages == 12 and ev.horizons == horizons
    gh = game.with_horizons(horizons)
    core = simulate(gh, FiniteHorizonStrategy(gh), 12).cost
    table = out[out.index('2. ROS 2 run'):]
    for i, name in enumerate(game.names):
        m = re.search(rf'^\s+{name}\s+{horizons[name]}\s+({FLOAT})\s+({FLOAT})', table, re.M)
        assert abs(float(m.group(1)) - ev.costs[name]) <= 1e-9 * max(1, ev.costs[name])
        assert rel_close(ev.costs[name], core[i])


@pytest.mark.timeout(90)
def test_players_by_hand(tmp_path):
    """No ROS_DOMAIN_ID given: the script runs itself under `lqgame domain`, which leases one."""
    code, out = run_example(['bash', EXAMPLES / 'players_by_hand.sh', 'rec', 15], cwd=tmp_path,
                            env=_no_domain_env())
    assert code == 0, out
    domain = _leased_domain(out)
    started = re.findall(r'started (\w+) pid (\d+) \(domain (\d+)\)', out)
    assert sorted(name for name, _pid, _dom in started) == ['p1', 'p2', 'plant', 'recorder']
    assert {dom for _n, _p, dom in started} == {domain}  # every node on the leased domain
    # released when the script ended (another test's run may hold it by now)
    assert 'players_by_hand' not in lease_holder_command(int(domain))
    assert_gone([int(pid) for _n, pid, _d in started])
    # relative to the caller's directory, although the script cds to the repo
    bag = tmp_path / 'rec'
    ev = evaluate(bag)
    assert ev.stages == 15 and ev.outcome == 'completed' and not ev.truncated
    assert ev.horizons == {'p1': 3, 'p2': 8}  # the params file's
    game = load(PAPER).with_horizons(ev.horizons)
    core = simulate(game, FiniteHorizonStrategy(game), 15).cost
    assert rel_close([ev.costs['p1'], ev.costs['p2']], core)
    assert '15 stages recorded of 15 requested, completed' in out  # its own `lqgame evaluate`
    assert (tmp_path / 'rec.logs' / 'plant.log').is_file()


def _started_log(log, proc, bag):
    """
    Wait until the script's bag has stages on disk (or it died); how many states it holds.

    Read from the ``metadata.yaml`` the recorder rewrites after every chunk: cheap, where
    reading the growing bag at every poll would cost more with every stage.
    """
    def states():
        try:
            info = yaml.safe_load((bag / 'metadata.yaml').read_text())
        except (OSError, yaml.YAMLError):
            return 0   # not created yet, or being rewritten
        counts = {t['topic_metadata']['name']: t['message_count'] for t in
                  (info or {}).get('rosbag2_bagfile_information', {}).get(
                      'topics_with_message_count', [])}
        return counts.get('/lqgame/state', 0)
    wait_until(lambda: states() or proc.poll() is not None, 60, 0.5)
    found = states()
    assert found > 0, log.read_text()
    return found


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize('domain', ['given', 'leased'])
def test_players_by_hand_cleans_up_on_sigterm(tmp_path, domain):
    """
    SIGTERM to the script (not to its group): the trap stops the four nodes; the bag is complete.

    'given': ROS_DOMAIN_ID set, the signal goes to bash itself; 'leased': the script re-ran itself
    under `lqgame domain`, which gets the signal, passes it on, returns 143 and releases the lease.
    """
    bag, log = tmp_path / 'rec', tmp_path / 'out.txt'
    with allocate_domain() as lease, open(log, 'w') as fh:
        env = _env(child_env(lease.domain_id)) if domain == 'given' else _no_domain_env()
        proc = subprocess.Popen(['bash', str(EXAMPLES / 'players_by_hand.sh'), str(bag),
                                 '1000000'], cwd=tmp_path,
                                env=env, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            stages = _started_log(log, proc, bag)
            if domain == 'leased':
                leased = int(_leased_domain(log.read_text()))
                assert domain_held(leased) and leased != lease.domain_id
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(timeout=30)
        finally:
            out = log.read_text()
            # only if the script itself still runs: assert_gone below
            stop_processes([proc], grace=5)
    assert code == 143, out
    assert 'stopping' in out
    assert_gone([proc.pid] + _pids(out))
    if domain == 'leased':   # released (another test's run may hold it by now)
        assert 'players_by_hand' not in lease_holder_command(leased)
    ev = evaluate(bag)
    assert not ev.truncated and ev.stages >= stages - 1   # x_t on disk: stage t-1 was played


@pytest.mark.timeout(90)
@pytest.mark.parametrize('form', ['directory', 'mcap'])
def test_read_recording(tmp_path, three_bag, form):
    pytest.importorskip('rosbags')
    target = three_bag if form == 'directory' else next(three_bag.glob('*.mcap'))
    arrays = tmp_path / 'arrays.npz'
    code, out = run_example([PY, EXAMPLES / 'read_recording.py', target, '--save', arrays],
                            cwd=tmp_path)
    assert code == 0, out
    assert 'identical: True' in out  # the game in the MCAP metadata and on /lqgame/game
    ev = evaluate(three_bag)
    for name in ev.game.names:
        mine, theirs = map(float,
                           re.search(rf'^\s+{name}\s+({FLOAT})\s+({FLOAT})', out, re.M).groups())
        assert abs(mine - theirs) <= 1e-9 * abs(theirs)
        assert abs(theirs - ev.costs[name]) <= 1e-11 * abs(ev.costs[name])
    data = np.load(arrays)
    assert data['Y'].shape == (12, 3) and data['U'].shape == (12, 4) and data['X'].shape[1] == 4
    np.testing.assert_allclose(data['cost'], [ev.costs[n] for n in ev.game.names], rtol=1e-9)
    states = read_recording(three_bag).states
    np.testing.assert_array_equal(data['X'], [states[t][0] for t in range(1, len(data['X']) + 1)])


@pytest.mark.timeout(90)
@pytest.mark.parametrize('domain', ['inherited', 'own'])
def test_replay_listener(tmp_path, three_bag, domain):
    """
    'inherited': inside this process's isolated_domain() the script uses that lease.

    'own': a stale ROS_DOMAIN_ID=0 (as from ~/.bashrc) is not trusted, the script leases a free
    domain.
    """
    if domain == 'inherited':
        with isolated_domain() as ours:
            code, out = run_example([PY, EXAMPLES / 'replay_listener.py', three_bag], cwd=tmp_path,
                                    env=_env())
        assert f'ROS_DOMAIN_ID={ours} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' in out
    else:
        env = dict(_no_domain_env(), ROS_DOMAIN_ID='0')
        code, out = run_example([PY, EXAMPLES / 'replay_listener.py', three_bag], cwd=tmp_path,
                                env=env)
        used = int(re.search(r'^ROS_DOMAIN_ID=(\d+) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST$', out,
                             re.M).group(1))
        # released: whoever holds it now (another test's run, soon) is not the script's replay
        assert used != 0 and str(three_bag) not in lease_holder_command(used)
    assert code == 0, out
    assert 'name: three_players' in out
    assert ('received 12/12 states and 12 outputs; identical to the recording: True; '
            'replay exit code 0') in out
