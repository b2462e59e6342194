"""
One node process of a run: its command line, its environment, its start, its error line.

The launcher (:mod:`.supervisor`) and the player pool (:mod:`.pool`) start
node processes with these: :func:`node_command` (``python -m <module>
--ros-args ...``, the modules from
:data:`~lqgame_ros.protocol.wire.NODE_MODULES`), :func:`node_env` (the
domain, the Fast DDS profile, the executor), :func:`spawn_node` (its own
process group and session, plain or forked warm, :mod:`.warm`).
:func:`node_error` reads the error a node logged, :func:`signal_group`
signals its group.
"""

import json
import os
import re
import subprocess
import sys

from ..protocol import wire
from ..protocol.wire import NODE_MODULES
from .domain import child_env
from .fastdds import use_fastdds_profile

__all__ = ['node_command', 'node_env', 'spawn_node', 'spawn_nodes', 'node_error',
           'node_error_line',
           'signal_group', 'external_player_command', 'node_specs', 'write_run_files',
           'write_container_spec', 'NODE_MODULES',
           'CONTAINER_MODULE', 'CONTAINER_NAME', 'WATCH_MODULE', 'WARM_MODULES']

CONTAINER_MODULE = 'lqgame_ros.runtime.container'
WATCH_MODULE = 'lqgame_ros.live.watcher'   # the Foxglove watcher of --foxglove (docs/live.md)
CONTAINER_NAME = 'lqgame_container'
WARM_MODULES = (*NODE_MODULES.values(), CONTAINER_MODULE)  # what the fork server imports


def node_command(node, name, params):
    """
    Return the command line of one node process.

    Parameters
    ----------
    node : str
        ``'plant'``, ``'player'``, ``'recorder'``, ``'watch'`` (the Foxglove watcher) or
        ``'container'``.
    name : str
        The node's name (``__node:=``).
    params : mapping or str
        Parameter name -> text (``-p name:=text``); for the container, its spec file.

    Returns
    -------
    list of str
        The arguments for ``subprocess.Popen``.

    """
    if node == 'container':
        return [sys.executable, '-m', CONTAINER_MODULE, params]
    module = WATCH_MODULE if node == 'watch' else NODE_MODULES[node]
    args = [sys.executable, '-m', module, '--ros-args', '-r', f'__node:={name}']
    for key, value in params.items():
        args += ['-p', f'{key}:={value}']
    return args


def node_env(domain_id, config, log_dir):
    """
    Return the environment of a node process of a run.

    Parameters
    ----------
    domain_id : int
        The run's ROS_DOMAIN_ID (the caller holds its lease).
    config : RunConfig
        The run's options (``network``, ``executor``).
    log_dir : str
        The run's log directory (``ROS_LOG_DIR``, the Fast DDS profile).

    Returns
    -------
    dict
        :func:`~.domain.child_env`, ``LQGAME_PARENT_PID`` (this process: the
        node dies with it), the Fast DDS profile and ``LQGAME_EXECUTOR``.

    """
    env = child_env(domain_id, config.network, log_dir)
    env['LQGAME_PARENT_PID'] = str(os.getpid())
    use_fastdds_profile(env, log_dir, config.network)
    if config.executor:
        env['LQGAME_EXECUTOR'] = config.executor
    return env


def spawn_node(args, log, env, fork=False, pipe_stderr=False):
    """
    Start one node process in its own process group and session.

    Parameters
    ----------
    args : list of str
        Its :func:`node_command`.
    log : file
        Its output (and its stderr, unless piped) is appended here.
    env : mapping
        Its environment (:func:`node_env`).
    fork : bool, optional
        Fork it from the warm server (:mod:`.warm`) where it can; else a plain spawn.
    pipe_stderr : bool, optional
        Its stderr as ``proc.stderr`` (the plant's progress lines).

    Returns
    -------
    subprocess.Popen or warm.ForkedProcess
        The process.

    """
    proc = _spawn_warm([(args, log, pipe_stderr)], env)[0] if fork else None
    if proc is None:
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.PIPE if pipe_stderr else subprocess.STDOUT,
                                env=env, start_new_session=True, cwd=os.getcwd())
    return proc


def spawn_nodes(nodes, env, fork=False, started=None):
    """
    Start node processes in order, as :func:`spawn_node` does; forked ones all at once.

    Parameters
    ----------
    nodes : sequence of (list of str, file, bool)
        ``(args, log, pipe_stderr)`` of each node.
    env : mapping
        Their environment.
    fork : bool, optional
        Fork them from the warm server, whose replies then overlap (:func:`.warm.spawn_many`);
        a node it cannot fork starts as a plain process.
    started : callable, optional
        ``started(processes)`` once they are started; also when a signal interrupts
        their start (those started so far, ``None`` for the others) before the
        interruption goes on, so that the caller stops every process it started.

    Returns
    -------
    list
        The processes, in the order of ``nodes``.

    """
    procs = _spawn_warm(nodes, env, started) if fork else [None] * len(nodes)
    out = []
    try:
        for proc, (args, log, pipe) in zip(procs, nodes):
            out.append(proc if proc is not None else spawn_node(args, log, env, pipe_stderr=pipe))
    except BaseException:
        if started is not None:
            started(out + procs[len(out):])
        raise
    if started is not None:
        started(out)
    return out


def _spawn_warm(nodes, env, started=None):
    """
    Start the nodes ``(args, log, pipe_stderr)`` (:func:`node_command`) as forks of the server.

    ``None`` for each node :mod:`.warm` cannot fork: then a plain spawn.
    """
    from . import warm
    pipes = [os.pipe() if pipe else (None, None) for _args, _log, pipe in nodes]

    def attach(procs):   # each read end to its process, or closed
        for proc, (read, _write) in zip(procs, pipes):
            if read is not None:
                if proc is None:
                    os.close(read)
                else:
                    proc.stderr = os.fdopen(read, 'rb')

    def interrupted(procs):
        attach(procs)
        started(procs)

    try:
        procs = warm.spawn_many([(args[2], args[2:], env, os.getcwd(), log.fileno(), write)
                                 for (args, log, _pipe), (_read, write) in zip(nodes, pipes)],
                                modules=WARM_MODULES,
                                started=None if started is None else interrupted)
    finally:
        for _read, write in pipes:
            if write is not None:
                os.close(write)
    attach(procs)
    return procs


def external_player_command(config, domain_id, run_id, player):
    """
    Return the command that starts external player ``player`` on a run's domain.

    Parameters
    ----------
    config : RunConfig
        The run's options.
    domain_id : int
        The run's ROS_DOMAIN_ID.
    run_id : str
        The run's id.
    player : str
        The player's name.

    Returns
    -------
    str
        A shell command line (``lqgame node player --ros-args ...``).

    """
    from ..core.text import horizon_text
    scope = 'SUBNET' if config.network else 'LOCALHOST'
    # a copy of it, on another host
    key = f' -p key_file:={config.key_file}' if config.key_file else ''
    return (f'ROS_DOMAIN_ID={domain_id} ROS_AUTOMATIC_DISCOVERY_RANGE={scope} lqgame '
            'node player '
            f'--ros-args -p player:={player} -p '
            f'horizon:={horizon_text(config.horizon_of(player))} '
            f'-p run_id:={run_id}{key}')


def node_specs(config, run_id, result_file):
    """
    Return the nodes of a run in start order: the recorder, the players, the plant.

    Parameters
    ----------
    config : RunConfig
        The run's options.
    run_id : str
        The run's id.
    result_file : str
        The plant's JSON summary.

    Returns
    -------
    list of (str, str, dict)
        ``(kind, node name, parameters)``: the kinds of
        :data:`~lqgame_ros.protocol.wire.NODE_KINDS`, the parameters as
        ``-p name:=text`` takes them.

    """
    nodes = []
    recorder = config.recorder_params(run_id)
    if recorder is not None:
        nodes.append(('recorder', wire.RECORDER_NODE, recorder))
    for name in config.started_players:
        nodes.append(('player', wire.player_node(name), config.player_params(name, run_id)))
    nodes.append(('plant', wire.PLANT_NODE, config.plant_params(result_file, run_id)))
    return nodes


def write_run_files(config, log_dir):
    """
    Write the files of a run its nodes read (a game's text, a new key); return the config.

    Parameters
    ----------
    config : RunConfig
        The run's options.
    log_dir : str
        The run's log directory: ``game.yaml`` (a ``Game`` object's text) and
        ``key.hex`` (a new key for an authenticated run, never on the wire) go there.

    Returns
    -------
    RunConfig
        ``config``, or a copy with ``game_file`` / ``key_file`` set to the files written.

    """
    if not isinstance(config.game_file, str):  # a Game object: the nodes read its text
        from ..gamefile import dumps_game
        game_file = os.path.join(log_dir, 'game.yaml')
        with open(game_file, 'w', encoding='utf-8') as fh:
            fh.write(dumps_game(config.base_game))
        config = config.replace(game_file=game_file)
    if config.authenticate and config.key_file is None:
        from ..protocol.auth import write_key_file
        key_file = os.path.join(log_dir, 'key.hex')
        if os.path.exists(key_file):
            os.unlink(key_file)
        write_key_file(key_file)
        config = config.replace(key_file=key_file)
    return config


def write_container_spec(path, nodes):
    """
    Write a container's spec: every node and its parameters (:mod:`lqgame_ros.runtime.container`).

    Parameters
    ----------
    path : str
        The spec file to write.
    nodes : sequence of (str, str, dict)
        ``(kind, node name, parameters)``, in start order.

    Returns
    -------
    str
        ``path``.

    """
    spec = {'nodes': [{'node': kind, 'name': name, 'parameters': params} for kind, name,
                      params in nodes]}
    with open(path, 'w', encoding='utf-8') as fh:
        json.dump(spec, fh, indent=2)
        fh.write('\n')
    return path


def node_error_line(path):
    """
    Return the last error a node logged.

    ``[ERROR] [..] [node]: <text>`` -> ``<text>``; or ``None``.

    Without one, the last line of an uncaught exception (``OSError: ...``). A stall watch's
    stacks written after the last error (:mod:`lqgame_ros.runtime.stall`) are said as the stall.
    """
    return node_error(path)[1]


# faulthandler's first line when a stall watch fires, then each thread's frames, innermost first
_STALL_RE = re.compile(r'^Timeout \((\d+:\d\d:\d\d)(?:\.\d+)?\)!$')
_FRAME_RE = re.compile(r'^\s+File "([^"]*)", line (\d+) in (\S+)')


def _stall_text(lines):
    """Say the stall whose stacks start ``lines``: how long, and where the first thread was."""
    waited = _STALL_RE.match(lines[0]).group(1)
    frame = next((m for m in map(_FRAME_RE.match, lines[1:]) if m), None)
    where = (f' (in {frame.group(3)}, {os.path.basename(frame.group(1))} line {frame.group(2)})'
             if frame else '')
    return (f'stalled: no callback ran for {waited}{where}; every thread\'s Python stack is in '
            'its log')


def node_error(path):
    """
    ``(logger, text)`` of the last error in a log (see :func:`node_error_line`).

    ``logger`` is the node that logged it (``None`` for an exception's line or none at all).
    """
    try:
        with open(path, 'rb') as fh:
            lines = fh.read().decode('utf-8', 'replace').splitlines()
    except OSError:
        return None, None
    for k in range(len(lines) - 1, -1, -1):
        line = lines[k]
        if _STALL_RE.match(line):
            return None, _stall_text(lines[k:])
        if line.startswith(('[ERROR]', '[FATAL]')):
            head, _, text = line.partition(']: ')
            found = re.search(r'\[([^\[\]]*)$', head)
            return (found.group(1) if found else None), (text.strip() or None)
    for line in reversed(lines):
        if re.match(r'^[A-Za-z_][\w.]*(Error|Exception)\b', line):
            return None, line.strip()
    return None, None


def signal_group(proc, sig):
    """Signal ``proc``'s process group (it is the group leader), if it is still ours."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
