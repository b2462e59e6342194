"""
The Python API and shell tools as a script author sees them.

* ``ros_env`` / ``isolated_domain`` / ``child_env``: putting a script (and
  what it starts) on a leased ROS domain without hand-editing ``os.environ``;
* ``lqgame domain``: the same for shell scripts, with the exit code passed
  through, signals forwarded and the lease released at the end;
* ``Game.R(i, j)`` / ``Game.player(name)``: lookups by player name;
* ``lqgame_ros.core.text``: readable one-line gains.

Tests that start ``lqgame domain`` or rclpy processes are marked ``ros``.
"""

import json
import os
import pty
import select
import signal
import subprocess
import textwrap
import time

import numpy as np
import pytest

from runtime_helpers import (domain_held, lease_holder_command, PAPER, PY, released_by,
                             THREE)

from lqgame_ros.core import GameError, limit_fne, solve_fne
from lqgame_ros.launcher import RunConfigError
from lqgame_ros.core.text import format_matrix, format_strategy
from lqgame_ros.gamefile import load_game
from lqgame_ros.launcher import (
    LEASE_ENV,
    RosEnv,
    allocate_domain,
    child_env,
    isolated_domain,
    ros_env,
)

LQGAME = [PY, '-m', 'lqgame_ros.cli']
ROS_VARS = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOCALHOST_ONLY', LEASE_ENV)
SHOW_ENV = ('import json, os; print(json.dumps({k: os.environ.get(k) for k in '
            f'{list(ROS_VARS)!r}}}), flush=True)')


@pytest.fixture
def clean_env(monkeypatch):
    """
    Return a user environment with a stale ``ROS_DOMAIN_ID=0``.

    As from ~/.bashrc; and ``ROS_LOCALHOST_ONLY``.
    """
    for name in ROS_VARS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv('ROS_DOMAIN_ID', '0')
    monkeypatch.setenv('ROS_LOCALHOST_ONLY', '1')
    return environ()


def environ():
    """``os.environ`` as a dict, without the variable pytest changes between phases."""
    return {k: v for k, v in os.environ.items() if k != 'PYTEST_CURRENT_TEST'}


# --------------------------------------------------------------------------- ros_env, child_env

def test_ros_env_is_only_the_changes():
    change = ros_env(42)
    assert isinstance(change, RosEnv)
    assert change.set == {'ROS_DOMAIN_ID': '42', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    assert change.unset == ('ROS_LOCALHOST_ONLY',)
    assert ros_env(7, network=True).set['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'


def test_ros_env_apply_copies_and_leaves_the_base_alone():
    base = {'PATH': '/bin', 'ROS_DOMAIN_ID': '0', 'ROS_LOCALHOST_ONLY': '1'}
    env = ros_env(9).apply(base)
    assert env == {'PATH': '/bin', 'ROS_DOMAIN_ID': '9',
                   'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    assert base == {'PATH': '/bin', 'ROS_DOMAIN_ID': '0', 'ROS_LOCALHOST_ONLY': '1'}
    assert ros_env(9).apply()['PATH'] == os.environ['PATH']  # default: a copy of os.environ


@pytest.mark.parametrize('bad', [-1, 233, '5', 5.0, True, None])
def test_ros_env_refuses_bad_ids(bad):
    with pytest.raises(RunConfigError, match=r'^domain_id: must be an integer in 0\.\.232'):
        ros_env(bad)


def test_child_env_still_gives_a_whole_node_environment(monkeypatch):
    monkeypatch.setenv('ROS_LOCALHOST_ONLY', '1')
    monkeypatch.delenv('RMW_IMPLEMENTATION', raising=False)
    env = child_env(12, log_dir='/tmp/logs')
    assert env['ROS_DOMAIN_ID'] == '12' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_LOCALHOST_ONLY' not in env and os.environ['ROS_LOCALHOST_ONLY'] == '1'
    assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp' and env['PYTHONUNBUFFERED'] == '1'
    assert env['ROS_LOG_DIR'] == '/tmp/logs' and env['PATH'] == os.environ['PATH']
    mine = child_env(3, network=True, base={'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'})
    assert mine['RMW_IMPLEMENTATION'] == 'rmw_cyclonedds_cpp' and 'PATH' not in mine
    assert mine['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'


# --------------------------------------------------------------------------- isolated_domain

def test_isolated_domain_sets_and_restores_os_environ(clean_env):
    with isolated_domain() as domain:
        assert isinstance(domain, int) and 1 <= domain <= 101  # never the stale 0
        assert os.environ['ROS_DOMAIN_ID'] == str(domain)
        assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
        assert 'ROS_LOCALHOST_ONLY' not in os.environ
        assert os.environ[LEASE_ENV] == str(domain)
        assert domain_held(domain)
        out = subprocess.run([PY, '-c', SHOW_ENV], capture_output=True, text=True,
                             check=True).stdout
        assert json.loads(out)['ROS_DOMAIN_ID'] == str(domain)  # children inherit it
    assert environ() == clean_env
    assert released_by(domain, os.getpid())


def test_isolated_domain_restores_after_an_exception(clean_env):
    with pytest.raises(RuntimeError, match='boom'):
        with isolated_domain() as domain:
            raise RuntimeError('boom')
    assert environ() == clean_env
    assert released_by(domain, os.getpid())


def test_isolated_domain_nested_uses_the_outer_lease(clean_env):
    with isolated_domain() as outer:
        with isolated_domain() as inner:
            assert inner == outer
        # the inner one restored nothing
        assert os.environ['ROS_DOMAIN_ID'] == str(outer) and domain_held(outer)
    assert environ() == clean_env


def test_isolated_domain_given_id_and_network(clean_env):
    lease = allocate_domain()
    wanted = lease.domain_id
    try:
        with pytest.raises(RunConfigError,
                           match=f'ROS_DOMAIN_ID {wanted} is in use by another lqgame run'):
            with isolated_domain(wanted):
                pass
    finally:
        lease.release()
    with isolated_domain(wanted, network=True) as domain:
        assert domain == wanted and os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert environ() == clean_env


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_rclpy_inside_isolated_domain_is_on_that_domain():
    pytest.importorskip('rclpy')
    code = textwrap.dedent("""
        import rclpy
        from lqgame_ros.launcher import isolated_domain
        with isolated_domain() as domain:
            rclpy.init()
            print(domain, rclpy.get_default_context().get_domain_id())
            rclpy.shutdown()
    """)
    env = {k: v for k, v in os.environ.items() if k not in ROS_VARS}
    out = subprocess.run([PY, '-c', code], capture_output=True, text=True, env=env, timeout=50,
                         check=True).stdout
    leased, used = out.split()
    assert leased == used


# --------------------------------------------------------------------------- lqgame domain

def domain_cmd(*args, env=None, **kw):
    return subprocess.run([*LQGAME, 'domain', *args], capture_output=True, text=True, timeout=60,
                          env=env, start_new_session=True, **kw)


@pytest.mark.ros
def test_domain_sets_the_environment_and_passes_the_exit_code(clean_env):
    res = domain_cmd('--', PY, '-c', SHOW_ENV + '; raise SystemExit(7)')
    assert res.returncode == 7, res.stderr
    env = json.loads(res.stdout)
    domain = int(env['ROS_DOMAIN_ID'])
    assert 1 <= domain <= 101
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env[
        'ROS_LOCALHOST_ONLY'] is None
    assert env[LEASE_ENV] == str(domain)
    assert res.stderr == (f'lqgame domain: ROS_DOMAIN_ID={domain} '
                          'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST '
                          f'(leased while {PY} runs)\n')
    assert 'SystemExit(7)' not in lease_holder_command(domain)  # released at its end


@pytest.mark.ros
def test_domain_options_and_no_dash_dash(clean_env):
    free = allocate_domain()
    wanted = free.domain_id
    free.release()
    res = domain_cmd('--network', '-q', '--domain-id', str(wanted), PY, '-c', SHOW_ENV)
    assert res.returncode == 0 and res.stderr == ''
    env = json.loads(res.stdout)
    assert env['ROS_DOMAIN_ID'] == str(wanted) and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    res = domain_cmd('-q', '--', PY, '-c', 'import sys; print(sys.argv[1:])', '--json',
                     '--domain-id', '3')
    # options after the command are its own
    assert res.stdout.strip() == "['--json', '--domain-id', '3']"


@pytest.mark.ros
def test_domain_signal_death_is_128_plus_n():
    res = domain_cmd('-q', '--', 'bash', '-c', 'kill -KILL $$')
    assert res.returncode == 128 + signal.SIGKILL


@pytest.mark.ros
def test_isolated_domain_inside_lqgame_domain_uses_its_lease():
    code = 'from lqgame_ros.launcher import isolated_domain\nwith isolated_domain() as d: print(d)'
    res = domain_cmd('--', 'bash', '-c', f'echo $ROS_DOMAIN_ID; {PY} -c "{code}"')
    outer, inner = res.stdout.split()
    assert outer == inner, res.stderr


# The command: counts the SIGINT/SIGTERM it receives (blocked and taken with sigwaitinfo, so a
# second delivery after the first is seen, not merged into it) and exits 40 + 10 * count + signal
# number.
CHILD = textwrap.dedent("""
    import os, signal, sys
    sigs = {signal.SIGINT, signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    print('ready', os.environ['ROS_DOMAIN_ID'], flush=True)
    first = signal.sigtimedwait(sigs, 30)
    if first is None:
        sys.exit(1)
    count = 1
    while signal.sigtimedwait(sigs, 0.5) is not None:      # a second delivery arrives by then
        count += 1
    sys.exit(40 + 10 * count + first.si_signo)
""")


@pytest.mark.ros
@pytest.mark.timeout(60)
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_domain_forwards_signals_and_releases_the_lease(sig):
    """
    Send kill -TERM / -INT to lqgame domain (no terminal).

    The command gets the signal once, its exit code comes back, the lease is released, nothing is
    left.
    """
    proc = subprocess.Popen([*LQGAME, 'domain', '-q', '--', PY, '-c', CHILD],
                            stdout=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        ready, domain = proc.stdout.readline().split()
        assert ready == 'ready' and domain_held(int(domain))
        proc.send_signal(sig)
        assert proc.wait(timeout=20) == 40 + 10 + sig
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert released_by(int(domain), proc.pid)
    with pytest.raises(ProcessLookupError):
        os.killpg(proc.pid, 0)  # the command was in its group: gone too


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_domain_ctrl_c_at_a_terminal_reaches_the_command_once():
    """
    Ctrl-C typed at the terminal signals the whole foreground group.

    Lqgame domain must not add a second.
    """
    pid, fd = pty.fork()
    if pid == 0:  # the child: session leader on the new pty, foreground group
        try:
            os.execv(PY, [*LQGAME, 'domain', '-q', '--', PY, '-c', CHILD])
        finally:
            os._exit(127)
    out = b''
    try:
        end = time.monotonic() + 30
        while b'ready' not in out and time.monotonic() < end:
            if select.select([fd], [], [], 0.5)[0]:
                out += os.read(fd, 1024)
        assert b'ready' in out, out
        # ^C: the line discipline sends SIGINT to the foreground process group
        os.write(fd, b'\x03')
        _, status = os.waitpid(pid, 0)
    finally:
        try:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass
        os.close(fd)
    # one SIGINT (two may merge, though)
    assert os.waitstatus_to_exitcode(status) == 40 + 10 + signal.SIGINT, out


def _in_pty(code, timeout=30):
    """
    Run python ``code`` as the session leader of a new pty (its foreground group).

    Its output.
    """
    pid, fd = pty.fork()
    if pid == 0:
        try:
            os.execv(PY, [PY, '-c', code])
        finally:
            os._exit(127)
    out = b''
    try:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if select.select([fd], [], [], 0.2)[0]:
                try:
                    chunk = os.read(fd, 1024)
                except OSError:  # EIO: the other side closed
                    break
                if not chunk:
                    break
                out += chunk
        _, status = os.waitpid(pid, 0)
    finally:
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 0, out
    return out.decode()


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_terminal_foreground_tells_who_gets_ctrl_c():
    """
    The test behind not forwarding a typed Ctrl-C.

    True only in the terminal's foreground group.
    """
    out = _in_pty(textwrap.dedent("""
        import os
        from lqgame_ros.launcher.domain import _terminal_foreground
        print('foreground', _terminal_foreground(), flush=True)
        pid = os.fork()
        if pid == 0:
            os.setpgid(0, 0)                   # a background job of that terminal
            print('background', _terminal_foreground(), flush=True)
            os._exit(0)
        os.waitpid(pid, 0)
    """))
    assert 'foreground True' in out and 'background False' in out, out
    res = subprocess.run([
        PY, '-c', 'from lqgame_ros.launcher.domain import _terminal_foreground as f; print(f())'],
                         capture_output=True, text=True, start_new_session=True,
                         stdin=subprocess.DEVNULL)
    assert res.stdout.strip() == 'False'       # no terminal at all: every signal is forwarded


@pytest.mark.ros
@pytest.mark.timeout(60)
@pytest.mark.parametrize('json_flag', [False, True])
def test_domain_without_command_holds_until_sigterm(json_flag):
    proc = subprocess.Popen([*LQGAME, 'domain'] + (['--json'] if json_flag else []),
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        if json_flag:
            text = ''
            while not text.rstrip().endswith('}'):
                text += proc.stdout.readline()
            payload = json.loads(text)
            domain = payload['domain_id']
            assert payload['set'] == ros_env(domain).set and payload['unset'] == [
                'ROS_LOCALHOST_ONLY']
        else:
            domain = int(proc.stdout.readline())
        notice = proc.stderr.readline()
        assert notice.startswith(f'lqgame domain: holding ROS_DOMAIN_ID {domain} until Ctrl-C; in '
                                 'other '
                                 f'terminals: export ROS_DOMAIN_ID={domain} '
                                 'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST')
        time.sleep(0.2)
        assert domain_held(domain) and proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert released_by(domain, proc.pid)


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_domain_hold_quiet_json_prints_only_the_json():
    """``lqgame domain --json -q``: the JSON on stdout and nothing else, on either stream."""
    proc = subprocess.Popen([*LQGAME, 'domain', '--json', '-q'], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        text = ''
        while not text.rstrip().endswith('}'):
            line = proc.stdout.readline()
            assert line, 'lqgame domain ended before printing its JSON'
            text += line
        domain = json.loads(text)['domain_id']
        assert domain_held(domain) and proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        rest, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and rest == '' and err == ''
    assert released_by(domain, proc.pid)


@pytest.mark.ros
def test_domain_refusals_are_one_line(tmp_path):
    lease = allocate_domain()
    try:
        res = domain_cmd('--domain-id', str(lease.domain_id), '--', 'true')
    finally:
        lease.release()
    assert res.returncode == 2 and res.stdout == ''
    assert res.stderr == (f'lqgame domain: error: --domain-id: ROS_DOMAIN_ID {lease.domain_id} is '
                          'in use by '
                          'another lqgame run; pick another domain id, or leave it out to get a '
                          'free one\n')
    res = domain_cmd('--domain-id', '300', '--', 'true')
    assert res.returncode == 2 and res.stderr.count(
        '\n') == 1 and 'must be an integer in 0..232' in res.stderr
    res = domain_cmd('--', 'no-such-command-xyz', 'arg')
    assert res.returncode == 127 and res.stderr == (
        'lqgame domain: error: no-such-command-xyz: command not found; check its name and PATH '
        '(the command '
        'goes after --, e.g. lqgame domain -- bash examples/players_by_hand.sh runs/x)\n')
    script = tmp_path / 'script.sh'
    script.write_text('echo hi\n')  # not executable
    res = domain_cmd('--', str(script))
    assert res.returncode == 126 and res.stderr.count(
        '\n') == 1 and 'permission denied; make it executable' \
        in res.stderr
    res = domain_cmd('--domian-id', '3')
    assert (
        res.returncode == 2
        and 'did you mean --domain-id?' in res.stderr
        and 'Traceback' not in res.stderr
    )


# --------------------------------------------------------------------------- lookups by name

@pytest.fixture(scope='module')
def paper():
    return load_game(PAPER)


def test_game_R_by_name_or_index(paper):
    p1, p2 = paper.players
    assert paper.R('p1', 'p2') is p1.R[1] and paper.R('p2', 'p1') is p2.R[0]
    # the file's R: {p1: [[0.7]], p2: [[0.1]]}
    np.testing.assert_array_equal(paper.R('p1', 'p2'), [[0.1]])
    np.testing.assert_array_equal(paper.R(0, 'p1'), [[0.7]])
    for i in range(paper.N):
        for j in range(paper.N):
            np.testing.assert_array_equal(paper.R(i, j),
                                          paper.Rblk[i][paper.slices[j], paper.slices[j]])


def test_game_R_shapes_and_missing_pairs_are_zero():
    game = load_game(THREE)  # p1 has two inputs
    for name in game.names:
        assert game.R(name, 'p1').shape == (2, 2)
        assert game.R('p1', name).shape == (game.player(name).m,) * 2
    raw = {pl['name']: pl['R'] for pl in game.source['players']}
    missing = [(i, j) for i in game.names for j in game.names if j not in raw[i]]
    assert len(missing) == 4  # p1: p3; p2: p1; p3: p1, p2
    for i, j in missing:
        assert not game.R(i, j).any()  # a pair the file leaves out is zero
    np.testing.assert_array_equal(game.R('p1', 'p1'), raw['p1']['p1'])
    np.testing.assert_array_equal(game.R('p2', 'p3'), [[0.1]])


def test_game_R_and_player_errors(paper):
    with pytest.raises(GameError,
                       match=r"^R\['p1', 'P2'\]: unknown player 'P2'; did you mean 'p2'\? "
                             r'\(the game has p1, p2\)$'):
        paper.R('p1', 'P2')
    with pytest.raises(GameError,
                       match=r'^R\[5, 0\]: index 5 out of range 0\.\.1; use 0\.\.1 or a name'):
        paper.R(5, 0)
    assert paper.player('p2') is paper.players[1] and paper.player(0).name == 'p1'
    with pytest.raises(GameError, match="unknown player 'q1'"):
        paper.player('q1')


# --------------------------------------------------------------------------- printing gains

def test_format_strategy_reads_like_lqgame_limit(paper, capsys):
    from lqgame_ros.cli import main
    lim = limit_fne(paper)
    assert main(['limit', str(PAPER)]) == 0
    out = capsys.readouterr().out
    for name in paper.names:
        line = format_strategy(lim.player(name))
        assert line.startswith('K = [') and line.count('[') == 2   # one row: no nested brackets
        assert f'  {name}: {line}  J = ' in out                    # the CLI's own text
    # the paper's
    assert format_strategy(lim.player('p1')) == 'K = [-0.5266 +0.2172 +0.0752]  L = [+1.2355]'
    assert lim.player('p1').K.shape == (1, 3)  # the gain itself stays m_i x n


def test_format_strategy_multi_input_and_no_offset():
    game = load_game(THREE)
    pf = limit_fne(game).player('p1')             # two inputs; time-varying reference: L is None
    assert pf.L is None
    text = format_strategy(pf, digits=2)
    assert text.startswith('K = [') and text.count(';') == 1 and 'L =' not in text
    rows = [[float(v) for v in row.split()] for row in text[5:-1].split(';')]
    np.testing.assert_allclose(rows, pf.K, atol=5e-3)
    fne = solve_fne(game, 4).player('p1')
    assert format_strategy(fne).endswith(f'L = {format_matrix(fne.L)}') and format_strategy(
        fne).count(';') == 1


def test_format_matrix():
    assert format_matrix(2) == '[+2.0000]'
    assert format_matrix([1, -0.5], digits=1) == '[+1.0 -0.5]'
    assert format_matrix([[1, 2], [3, 4]], digits=0) == '[+1 +2; +3 +4]'
    with pytest.raises(ValueError, match='vector or a matrix'):
        format_matrix(np.zeros((2, 2, 2)))


def test_player_strategy_prints_on_one_line():
    from lqgame_ros.core import limit_fne
    from lqgame_ros.gamefile import load_game
    lim = limit_fne(load_game(PAPER))
    assert str(lim.player('p1')) == 'K = [-0.5266 +0.2172 +0.0752]  L = [+1.2355]'


# ------------------------------------------------------------------ domains in use by others

def _free_domain():
    """
    Return a domain no lqgame lease and no socket of this host uses.

    Held by the caller's lease.
    """
    from lqgame_ros.launcher.domain import domain_port_in_use
    for d in range(60, 100):
        if not domain_held(d) and domain_port_in_use(d) is None:
            return allocate_domain(d)
    pytest.skip('no free domain in 60..99')


def test_allocator_refuses_a_domain_whose_rtps_port_is_bound(monkeypatch):
    """A hand-started session on domain d binds 7400 + 250 d: never leased, asked for or not."""
    import socket

    from lqgame_ros.launcher import lease as lease_mod
    lease = _free_domain()
    d = lease.domain_id
    lease.release()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(('0.0.0.0', 7400 + 250 * d))
        with pytest.raises(RunConfigError) as err:
            allocate_domain(d)
        assert str(err.value) == (
            f'domain_id: ROS_DOMAIN_ID {d} is in use by ROS participants on this host that lqgame '
            f'did not start (UDP port {7400 + 250 * d} of its RTPS ports is bound); pick another '
            'domain id, or leave it out to get a free one')
        assert released_by(d, os.getpid())  # the lock taken to look was given back
        monkeypatch.setattr(lease_mod, 'MIN_DOMAIN_ID', d)
        monkeypatch.setattr(lease_mod, 'MAX_DOMAIN_ID', d)
        with pytest.raises(RunConfigError, match='or other ROS participants on this host'):
            allocate_domain()
    finally:
        sock.close()
    allocate_domain(d).release()  # free again once the socket is closed


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_allocator_refuses_the_domain_of_a_hand_started_node():
    """A real rclpy participant on domain d (not leased): its ports are bound, d is refused."""
    from lqgame_ros.launcher.domain import domain_port_in_use
    lease = _free_domain()
    d = lease.domain_id
    lease.release()
    env = dict(os.environ, ROS_DOMAIN_ID=str(d), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.pop(LEASE_ENV, None)
    code = ('import rclpy, sys; rclpy.init(); node = rclpy.create_node("by_hand"); '
            'print("up", flush=True); sys.stdin.read()')
    proc = subprocess.Popen([PY, '-c', code], env=env, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == 'up'
        assert domain_port_in_use(d) is not None
        with pytest.raises(RunConfigError, match='in use by ROS participants on this host'):
            allocate_domain(d)
    finally:
        proc.stdin.close()
        proc.wait(timeout=60)
