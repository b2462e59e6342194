"""
Shared constants and helpers of the test suite: ``from runtime_helpers import PAPER, rel_close``.

Paths, closeness, process cleanup and the CLI runner need no ROS; the
helpers that start nodes (:class:`TestNode`) skip their test without rclpy.
Fixtures live in conftest.py.
"""

import json
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lqgame_ros.core import solve_fne
from lqgame_ros.gamefile import load_game

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
PAPER = CONFIG / 'paper_example.yaml'
ZERO = CONFIG / 'paper_example_zero_reference.yaml'
THREE = CONFIG / 'three_players.yaml'
PY = sys.executable

# --------------------------------------------------------------------------- closeness


def rel_close(actual, expected, rtol=1e-9, floor=1.0):
    """
    Return True if ``|a_k - e_k| <= rtol * max(floor, |e_k|)`` for every element.

    The shapes must agree.

    The default ``floor=1`` makes values below 1 compare absolutely;
    :func:`assert_rel` takes the floor from the size of the whole array.
    """
    a, e = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    if a.shape != e.shape:
        return False
    return bool(np.all(np.abs(a - e) <= rtol * np.maximum(floor, np.abs(e))))


def assert_rel(actual, expected, rtol, what=''):
    """
    Assert ``max |a - e| <= rtol * max |e|``.

    The tolerance is relative to the largest expected entry (exact when
    ``e == 0``); the message has the shapes and the relative error.
    """
    a, e = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert a.shape == e.shape, f'{what}: shape {a.shape} != {e.shape}'
    scale = float(np.abs(e).max()) if e.size else 0.0
    err = float(np.abs(a - e).max()) if e.size else 0.0
    assert rel_close(a, e, rtol, floor=scale), \
        f'{what}: relative error {err / max(scale, np.finfo(float).tiny):.3e} > {rtol:g}'


# --------------------------------------------------------------------------- processes

def live_processes():
    """
    ``{pid: pgid}`` of every process that is not a zombie.

    An exited child that a container's pid 1 has not reaped yet is gone, though ``kill(pid, 0)``
    still succeeds on it.
    """
    out = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat', 'rb') as fh:
                fields = fh.read().rsplit(b')', 1)[1].split()
        except OSError:
            continue
        if fields[0] != b'Z':
            out[int(entry)] = int(fields[2])
    return out


def assert_gone(pids, within=0.0):
    """
    Assert that every pid (each a process-group leader we started) has exited.

    No member of their groups may be left, after at most ``within`` seconds
    (for a grandchild still leaving, such as a Dask nanny's worker).
    """
    def left():
        live = live_processes()
        groups = set(live.values())
        return [pid for pid in pids if pid in live or pid in groups]
    if within:
        wait_until(lambda: not left(), within, 0.2)
    remaining = left()
    assert not remaining, f'processes still alive: {remaining}'


def _group_alive(pgid):
    return pgid in set(live_processes().values())


def _signal_group(proc, sig):
    """
    Send ``sig`` to the process group led by ``proc``.

    ``proc`` was started with ``start_new_session=True``; a ``proc`` that
    leads no group gets the signal alone.
    """
    try:
        if os.getpgid(proc.pid) == proc.pid:
            os.killpg(proc.pid, sig)
            return
    except ProcessLookupError:  # the leader is gone (reaped): its group may live on
        pass
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        if proc.poll() is None:
            proc.send_signal(sig)


def stop_processes(procs, wait=0.0, grace=10.0, orphans=False):
    """
    Stop what a test started and reap it: the one cleanup helper of the suite.

    Each process still running gets SIGTERM for its whole process group, then
    SIGKILL after ``grace`` seconds.

    Parameters
    ----------
    procs : iterable of subprocess.Popen
        Processes, each best started with ``start_new_session=True`` (then
        everything in its process group is stopped with it).
    wait : float, optional
        Seconds to let them end by themselves first.
    grace : float, optional
        Seconds between SIGTERM and SIGKILL.
    orphans : bool, optional
        Also stop what is left in the group of a process that has already
        exited. Off by default, so that a cleanup before :func:`assert_gone`
        does not hide what a process left behind.

    """
    procs = list(procs)
    end = time.monotonic() + wait
    for proc in procs:
        try:
            proc.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    running = [p for p in procs if p.poll() is None or (orphans and _group_alive(p.pid))]
    for sig, patience in ((signal.SIGTERM, grace), (signal.SIGKILL, 30.0)):
        if not running:
            return
        for proc in running:
            _signal_group(proc, sig)
        end = time.monotonic() + patience
        for proc in running:
            try:
                proc.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                continue
            while _group_alive(proc.pid) and time.monotonic() < end:
                time.sleep(0.05)
        running = [p for p in running if p.poll() is None or _group_alive(p.pid)]


def warm_compiled_kernels():
    """
    Compile numba's kernels into its cache once, one test process at a time.

    Test processes that start together on a cold cache would each compile the
    same kernels (tens of seconds of CPU each); under a file lock the first
    compiles and writes ``NUMBA_CACHE_DIR``, the others wait and load it. Once
    per process; nothing without numba.
    """
    global _KERNELS_WARM
    if _KERNELS_WARM:
        return
    try:
        import numba  # noqa: F401
    except ImportError:
        return
    import fcntl
    import tempfile

    from lqgame_ros.core import _jit

    lock = Path(os.environ.get('NUMBA_CACHE_DIR') or tempfile.gettempdir()) / '.lqgame-warm.lock'
    lock.parent.mkdir(parents=True, exist_ok=True)
    game = load_game(PAPER)
    before = os.environ.get('LQGAME_ROS_JIT')
    with open(lock, 'a') as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            os.environ['LQGAME_ROS_JIT'] = 'always'
            max_size = _jit.MAX_SIZE
            for size in (max_size, 0):  # the loop for small games, then the BLAS one
                _jit.MAX_SIZE = size
                try:
                    solve_fne(game, 3)
                finally:
                    _jit.MAX_SIZE = max_size
        finally:
            if before is None:
                os.environ.pop('LQGAME_ROS_JIT', None)
            else:
                os.environ['LQGAME_ROS_JIT'] = before
            fcntl.flock(fh, fcntl.LOCK_UN)
    _KERNELS_WARM = True


_KERNELS_WARM = False


def wait_until(predicate, timeout, period=0.05):
    """
    Poll ``predicate()`` until it returns something true, for at most ``timeout`` seconds.

    The one polling helper of the suite (a node's executor is spun by
    :meth:`TestNode.spin_until` instead). Returns the first true value, else
    the last value after the deadline (false), so ``assert wait_until(...)``
    fails on a condition that never came.
    """
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(period)
    return predicate()


def takes_ctrl_c():
    """
    ``preexec_fn`` of a child that a test interrupts with SIGINT.

    SIGINT back to its default disposition.

    A test runner started in the background (``cmd &`` in a non-interactive shell, some CI runners)
    ignores SIGINT, every child inherits that, and Python then installs no KeyboardInterrupt
    handler; a terminal's Ctrl-C reaches a program whose SIGINT is at its default.
    """
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def read_rosbags(path):
    """
    Read a recording with the independent ``rosbags`` library.

    Returns ``(connections, messages)``: ``connections`` maps topic ->
    (msgtype, offered_qos_profiles); ``messages`` is a list of ``(topic,
    log_time_ns, decoded_message)`` in file order.
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(path) as reader:
        conns = {c.topic: (c.msgtype, list(getattr(c.ext, 'offered_qos_profiles', None) or []))
                 for c in reader.connections}
        for conn, ts, raw in reader.messages():
            out.append((conn.topic, ts, store.deserialize_cdr(raw, conn.msgtype)))
    return conns, out


def by_stage(messages, topic):
    """``{stage: [position arrays]}`` of one JointState topic (a list so repeats show)."""
    table = {}
    for t, _ts, msg in messages:
        if t == topic:
            table.setdefault(msg.header.stamp.sec,
                             []).append((msg.header.frame_id, np.array(msg.position)))
    return table


class ExpectedControls:
    """
    ``u^i_t = K^i_1(T^i) x_t + L^i_1(T^i; t)`` straight from the backward recursion.

    Independent of the nodes and of FiniteHorizonStrategy: solves the
    T^i-stage game started at stage t (references l_t, l_{t+1}, ...) with
    :func:`solve_fne` and takes player i's first-stage row.
    """

    def __init__(self, game, horizons):
        self.game = game
        self.horizons = dict(horizons)
        self._cache = {}

    def __call__(self, player, x, t):
        i = self.game.index(player)
        T = self.horizons[player]
        key = (player, min(t, self.game.reference_settles_at))
        if key not in self._cache:
            fne = solve_fne(self.game, T, t0=key[1])
            sl = self.game.slices[i]
            self._cache[key] = (fne.K[sl], fne.L[sl])
        K, L = self._cache[key]
        return K @ np.asarray(x, dtype=float) + L


class AsPlayed:
    """
    A strategy with the plant's applied controls at its faulted stages (``hold`` or ``zero``).

    ``controls(x, t)`` is ``strategy.controls(x, t)`` except the rows of each
    player with a fault at stage t, which are that fault's ``applied``
    controls: simulated, the run a plant played when a player was late or
    missing (a late player on a loaded machine, held), stage for stage.
    """

    def __init__(self, game, strategy, faults):
        self.strategy = strategy
        self.applied = {}
        for fault in faults:
            self.applied.setdefault(fault['stage'], []).append(
                (game.slices[game.index(fault['player'])], fault['applied']))

    def controls(self, x, t):
        u = np.array(self.strategy.controls(x, t), dtype=float)
        for rows, value in self.applied.get(t, ()):
            u[rows] = value
        return u


def played_costs(game, horizons, stages, faults=(), disturbances=None):
    """
    Return ``{player: discounted cost}`` of the horizons' profile played with ``faults``.

    ``disturbances`` (shape (stages, n)): the process noise w_1..w_S of a noisy run.
    """
    from lqgame_ros.core import FiniteHorizonStrategy, simulate
    game = game.with_horizons(horizons)
    played = AsPlayed(game, FiniteHorizonStrategy(game, horizons), faults)
    cost = simulate(game, played, stages, disturbances=disturbances).cost
    return dict(zip(game.names, map(float, cost)))


def check_recorded_run(bag, game, horizons, stages):
    """
    Return the assertions every recorded run must pass.

    Returns (states, outputs, controls) by stage.

    Read with the independent ``rosbags``: every JointState is a valid one (``name`` and
    ``position`` of one length, ``velocity`` and ``effort`` empty), the data topics hold exactly
    stages 1..S, the hellos (on /lqgame/hello) say each player's horizon, and every control is the
    player's finite-horizon strategy at the recorded state.
    """
    conns, msgs = read_rosbags(bag)
    names = game.names
    assert set(conns) >= {'/lqgame/game', '/lqgame/state', '/lqgame/output', '/lqgame/status',
                          '/lqgame/hello'} | {f'/lqgame/control/{n}' for n in names}
    for topic, _ts, msg in msgs:
        if conns[topic][0] == 'sensor_msgs/msg/JointState':
            assert len(msg.name) == len(msg.position) and len(msg.velocity) == 0 and len(
                msg.effort) == 0, topic
    states = by_stage(msgs, '/lqgame/state')
    outputs = by_stage(msgs, '/lqgame/output')
    assert sorted(states) == list(range(1, stages + 1)), 'each state stage exactly once'
    assert sorted(outputs) == list(range(1, stages + 1))
    assert all(len(v) == 1 for v in states.values()) and all(len(v) == 1 for v in outputs.values())
    hellos = {}
    for topic, _ts, msg in msgs:
        if topic == '/lqgame/hello':
            hello = json.loads(msg.data)
            hellos.setdefault(hello['player'], []).append({k: v for k, v in hello.items()
                                                           if k not in ('control_subscribers',
                                                                        'mac')})
    expected = ExpectedControls(game, horizons)
    controls = {}
    for name in names:
        table = by_stage(msgs, f'/lqgame/control/{name}')
        assert sorted(table) == list(range(1, stages + 1)), f'{name}: stages 1..S once each'
        assert all(len(v) == 1 for v in table.values()), f'{name}: a repeated stage'
        # the contract lets a player say hello again when more subscribers match before stage 1
        # (a second plant's subscription can make up the count first): copies, all alike
        T = horizons[name]
        assert hellos.get(name) and all(h == hellos[name][0]
                                        for h in hellos[name]), f'{name}: hellos {hellos}'
        assert hellos[name][0]['horizon'] == ('inf' if T == math.inf else T)
        for t in range(1, stages + 1):
            frame, u = table[t][0]
            assert frame.split('@')[0] == name
            x = states[t][0][1]
            want = expected(name, x, t)
            assert rel_close(u, want), f'{name} stage {t}: {u} != K x + L = {want}'
        controls[name] = {t: table[t][0][1] for t in range(1, stages + 1)}
    from lqgame_ros.protocol.evaluate import evaluate
    # the project's players play the strategy they declared, to rounding
    ev = evaluate(bag, analytic=False)
    assert all(ev.strategy_deviation[n] is not None and not ev.deviates(n)
               for n in names), ev.strategy_deviation
    return states, outputs, controls


def copy_bag(src, dst):
    shutil.copytree(src, dst)
    return dst


def spawn_node(node, params, env, log, name=None):
    """
    Start a node in its own process group, its output appended to the file ``log``.

    Parameters
    ----------
    node : str
        A node kind (``plant``, ``player``, ``recorder``: ``lqgame node KIND``) or
        a module (``lqgame_ros.runtime.plant``: ``python -m MODULE``).
    params : list of str or dict
        ``--ros-args`` arguments, or parameters (``-p key:=value`` each).
    env : dict
        Its environment (its domain: :func:`lqgame_ros.launcher.child_env`).
    log : path
        Where its stdout and stderr go.
    name : str, optional
        Its node name (``-r __node:=NAME``).

    Returns
    -------
    subprocess.Popen

    """
    args = [PY, '-m', node] if '.' in node else [PY, '-m', 'lqgame_ros.cli', 'node', node]
    args.append('--ros-args')
    if name is not None:
        args += ['-r', f'__node:={name}']
    if isinstance(params, dict):
        for key, value in params.items():
            args += ['-p', f'{key}:={value}']
    else:
        args += list(params)
    with open(log, 'ab') as fh:
        return subprocess.Popen(args, env=env, stdin=subprocess.DEVNULL, stdout=fh,
                                stderr=subprocess.STDOUT, start_new_session=True)


def cli_main(capsys, *argv):
    """Run ``lqgame ARGV`` in this process: ``(exit code, stdout, stderr)`` from ``capsys``."""
    from lqgame_ros.cli import main
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def cli_json(capsys, *argv):
    """
    Run ``lqgame ARGV --json`` in this process; the JSON it printed.

    It must exit 0 and print on stderr only the one warning line its ``warnings`` say.
    """
    code, out, err = cli_main(capsys, *argv, '--json')
    assert code == 0, err
    data = json.loads(out)
    warned = data.get('warnings') if isinstance(data, dict) else None  # T = 1 is unstable: said
    assert err == (f'lqgame {argv[0]}: warning: ' + '; '.join(warned) + '\n' if warned else '')
    return data


def run_cli(*args, env=None, cwd=None, timeout=120):
    """``python -m lqgame_ros.cli ARGS`` -> CompletedProcess (text)."""
    return subprocess.run([PY, '-m', 'lqgame_ros.cli', *map(str, args)], capture_output=True,
                          text=True,
                          env=env, cwd=cwd, timeout=timeout)


def load(path):
    return load_game(path)


__all__ = ['ROOT', 'CONFIG', 'PAPER', 'ZERO', 'THREE', 'PY', 'assert_rel', 'live_processes',
           'takes_ctrl_c', 'wait_until', 'assert_gone', 'read_rosbags', 'by_stage',
           'ExpectedControls', 'rel_close', 'check_recorded_run', 'copy_bag', 'run_cli', 'load',
           'stop_processes',
           'domain_held']


def domain_held(domain_id):
    """
    Return True if some process holds the lease on ``domain_id``.

    This process cannot take it.
    """
    from lqgame_ros.launcher import DomainLease
    lease = DomainLease.try_acquire(domain_id)
    if lease is None:
        return True
    lease.release()
    return False


def lease_holder(domain_id):
    """
    Return ``(pid, command line)`` of the process holding the lease on ``domain_id``, or None.

    With tests in several processes, a domain released by one is soon leased by another:
    whether a released lease is free says little; who holds it says whether it leaked.
    ``(None, '')`` for a holder between its lock and its pid, or gone since.
    """
    from lqgame_ros.launcher import DomainLease
    if not domain_held(domain_id):
        return None
    try:
        pid = int(Path(DomainLease.lock_path(domain_id)).read_text().split()[0])
        return pid, Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode()
    except (OSError, ValueError, IndexError):
        return None, ''


def lease_holder_command(domain_id):
    """Return the command line of the process holding ``domain_id``'s lease ('' if none)."""
    return (lease_holder(domain_id) or (None, ''))[1]


def released_by(domain_id, pid):
    """Return True unless process ``pid`` still holds the lease on ``domain_id``."""
    return (lease_holder(domain_id) or (None, ''))[0] != pid


PROTOCOL_DOC = ROOT / 'docs' / 'protocol.md'
# JSON values that are tables keyed by data (player names, topics), not keys of the protocol
_TABLES = {'horizons', 'costs', 'rejected', 'expect'}


def undocumented_keys(bag):
    """
    Return the JSON keys, event kinds and MCAP metadata keys of a recording protocol.md lacks.

    docs/protocol.md names them as `key` or **kind**; an empty set when the
    document covers the recording.
    """
    from lqgame_ros.bag import open_bag
    from lqgame_ros.protocol import wire
    doc = PROTOCOL_DOC.read_text(encoding='utf-8')
    seen = set()
    _conns, msgs = read_rosbags(bag)
    for topic, _ts, m in msgs:
        if topic in (wire.STATUS_TOPIC, wire.HELLO_TOPIC, wire.RECORDER_READY_TOPIC,
                     wire.RECORDER_PROGRESS_TOPIC):
            obj = json.loads(m.data)
            seen |= {f'`{k}`' for k in obj}
            if 'event' in obj:
                seen.add(f'**`{obj["event"]}`**')
    meta = open_bag(bag).metadata
    for record in ('lqgame', 'lqgame_result'):
        seen |= {f'`{k}`' for k in meta.get(record, {})}
    seen |= {f'`{record}`' for record in meta}
    return {k for k in seen if k not in doc and k.strip('`*') not in _TABLES | {''}}


def override_node_parameter(monkeypatch, node, param, value):
    """
    Give the launcher's ``node`` one more parameter ``param:=value``.

    ``node`` is ``'plant'``, ``'recorder'`` or ``'player'`` (then p2's); the
    parameter goes through :class:`~lqgame_ros.launcher.RunConfig`'s
    parameter builders.
    """
    from lqgame_ros.launcher import RunConfig
    build = getattr(RunConfig, f'{node}_params')

    def params(self, *args, **kwargs):
        out = build(self, *args, **kwargs)
        if node != 'player' or args[0] == 'p2':
            out[param] = value
        return out
    monkeypatch.setattr(RunConfig, f'{node}_params', params)


class TestNode:
    """
    An rclpy node in the test process (a rogue, a fake plant, a listener) on a run's domain.

    Its own context and single-threaded executor, spun only by the test;
    on exit the node is destroyed, the context shut down and every process
    started with :meth:`popen` stopped (after ``wait`` seconds to end by
    itself) and reaped.

    Parameters
    ----------
    name : str
        The node name.
    domain_id : int
        The run's ``ROS_DOMAIN_ID`` (leased by the caller).
    monkeypatch : pytest.MonkeyPatch
        Sets this process's discovery range to the run's (rclpy reads it from the environment).
    wait : float, optional
        Seconds the started processes get to end by themselves on exit.

    """

    __test__ = False  # a helper, not a test class

    def __init__(self, name, domain_id, monkeypatch, wait=30.0):
        pytest.importorskip('rclpy')
        from lqgame_ros.launcher import child_env
        self.name, self.domain_id, self.wait = name, domain_id, wait
        self.env = child_env(domain_id)
        for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
            monkeypatch.setenv(key, self.env[key])
        self.procs = []
        self.node = self.ctx = self.executor = None

    def __enter__(self):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=self.domain_id)
        try:
            self.node = Node(self.name, context=self.ctx)
            self.executor = SingleThreadedExecutor(context=self.ctx)
            self.executor.add_node(self.node)
        except BaseException:
            self.ctx.try_shutdown()
            raise
        return self

    def __exit__(self, *exc):
        try:
            if self.node is not None:
                self.node.destroy_node()
            self.ctx.try_shutdown()
        finally:
            stop_processes(self.procs, wait=self.wait)

    def popen(self, args, **kwargs):
        """Start ``args`` in a session of its own; stopped on exit if still running."""
        proc = subprocess.Popen(args, start_new_session=True, stdin=subprocess.DEVNULL, **kwargs)
        self.procs.append(proc)
        return proc

    def spin_until(self, done, timeout, what, alive=None):
        """
        Spin until ``done()`` is true.

        Fail with ``what`` after ``timeout`` s or when ``alive`` has ended.
        """
        deadline = time.monotonic() + timeout
        while not done():
            assert (alive is None or alive.poll() is None) and time.monotonic() < deadline, what
            self.executor.spin_once(timeout_sec=0.05)

    def spin_while_running(self, proc, timeout=None):
        """Spin while ``proc`` runs (at most ``timeout`` s)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while proc.poll() is None and (deadline is None or time.monotonic() < deadline):
            self.executor.spin_once(timeout_sec=0.05)


# --------------------------------------------------------------------------- network namespaces

def ip(*args, check=True):
    """Run ``ip ARGS`` (iproute2); its completed process."""
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check, timeout=20)


def netns_available():
    """``None`` where this test process can create network namespaces, else why not."""
    if shutil.which('ip') is None:
        return 'no ip(8) command'
    name = f'lqprobe{os.getpid()}'
    try:
        proc = ip('netns', 'add', name, check=False)
        if proc.returncode != 0:
            return f'cannot create a network namespace: {proc.stderr.strip()}'
        ip('netns', 'del', name, check=False)
    except (OSError, subprocess.SubprocessError) as err:
        return f'cannot create a network namespace: {err}'
    return None


class Namespaces:
    """
    Hosts on one machine: a network namespace per name, veth-linked to a bridge namespace.

    Each host namespace has only ``lo`` and ``eth0`` with its address of
    ``addresses`` (name -> IPv4 in a /24 that exists only inside these
    namespaces): nothing is added to the test's own namespace. ``close``
    deletes them all.
    """

    def __init__(self, addresses):
        import uuid
        tag = uuid.uuid4().hex[:6]
        self.addresses = dict(addresses)
        self.bridge = f'lq{tag}br'
        self.ns = {name: f'lq{tag}{name}' for name in self.addresses}
        self.created = []

    def setup(self):
        """Create the namespaces and links; return self."""
        ip('netns', 'add', self.bridge)
        self.created.append(self.bridge)
        self.exec_ip(self.bridge, 'link', 'add', 'br0', 'type', 'bridge')
        subprocess.run(['ip', 'netns', 'exec', self.bridge, 'sh', '-c',
                        'echo 0 > /sys/class/net/br0/bridge/multicast_snooping'], check=False,
                       timeout=20)
        self.exec_ip(self.bridge, 'link', 'set', 'br0', 'up')
        self.exec_ip(self.bridge, 'link', 'set', 'lo', 'up')
        for k, (name, address) in enumerate(self.addresses.items()):
            ns = self.ns[name]
            ip('netns', 'add', ns)
            self.created.append(ns)
            # the pair is made inside the bridge namespace, then one end moves: nothing in the
            # test's namespace
            self.exec_ip(self.bridge, 'link', 'add', f'b{k}', 'type', 'veth', 'peer', 'name',
                         'eth0')
            self.exec_ip(self.bridge, 'link', 'set', 'eth0', 'netns', ns)
            self.exec_ip(self.bridge, 'link', 'set', f'b{k}', 'master', 'br0')
            self.exec_ip(self.bridge, 'link', 'set', f'b{k}', 'up')
            self.exec_ip(ns, 'addr', 'add', f'{address}/24', 'dev', 'eth0')
            self.exec_ip(ns, 'link', 'set', 'eth0', 'up')
            self.exec_ip(ns, 'link', 'set', 'lo', 'up')
        return self

    def exec_ip(self, ns, *args):
        """Run ``ip ARGS`` inside the namespace ``ns``."""
        return ip('netns', 'exec', ns, 'ip', *args)

    def command(self, name, args):
        """``args`` run inside host ``name``'s namespace."""
        return ['ip', 'netns', 'exec', self.ns[name], *map(str, args)]

    def close(self):
        """Delete every namespace created."""
        for ns in reversed(self.created):
            ip('netns', 'del', ns, check=False)
        self.created = []
