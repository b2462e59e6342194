"""
Warm node processes: a fork server that imports the node modules once (:func:`spawn`).

A node process started by ``python -m lqgame_ros.runtime.player`` spends
most of its start-up importing rclpy, numpy and scipy. The fork server is
one process (``python -m lqgame_ros.launcher.warm``) that imports every node
module, and the message type support, once; each node is then a ``fork`` of
it, before any ``rclpy.init``: still one OS process and one DDS participant
per node, with its own session and process group, its log as its stdout and
stderr (the plant's stderr a pipe to the launcher, as with a plain spawn),
the run's environment, working directory and command line.

The server is shared by every run of the launcher's process (``lqgame
experiment``, the Python API): it starts on the first warm spawn and ends
when the launcher closes its socket (at exit) or dies. It ignores SIGINT and
SIGTERM (the launcher stops the nodes itself and needs their exit codes);
it reaps each node and reports its exit code to the launcher (a
:class:`ForkedProcess` stands in for the ``subprocess.Popen``). A node's
``PR_SET_PDEATHSIG`` is set against the server, whose end follows the
launcher's, so a launcher killed outright still takes its nodes with it.

Fork is used where it is safe: Linux (``pidfd_open``, ``PR_SET_PDEATHSIG``)
and a server with no Python thread after its imports; elsewhere, or if the
server cannot start, :func:`spawn` returns ``None`` and the launcher starts
the node as a plain process (``lqgame run --spawn plain`` always does).
"""

import atexit
import importlib
import inspect
import json
import os
import select
import selectors
import signal
import socket
import subprocess
import sys
import threading
import traceback

__all__ = ['ForkedProcess', 'spawn', 'spawn_many', 'prestart', 'available', 'shutdown',
           'SERVER_MODULE']

SERVER_MODULE = 'lqgame_ros.launcher.warm'
PARENT_ENV = 'LQGAME_PARENT_PID'  # the node's PR_SET_PDEATHSIG parent (runtime.common)
READY_TIMEOUT_S = 120.0           # the server's imports, on a loaded machine
_MAX_MESSAGE = 1 << 20


class ForkedProcess:
    """
    A node forked by the server: the part of ``subprocess.Popen`` the launcher uses.

    ``pid`` leads its own session and process group; ``returncode`` is set
    when the server reports the exit (negative: the signal that ended it).
    """

    def __init__(self, server, pid, args, stderr=None):
        self._server = server
        self.pid = pid
        self.args = args
        self.stderr = stderr
        self.returncode = None

    def poll(self):
        """Return the exit code, or ``None`` while the node runs."""
        return self.returncode

    def wait(self, timeout=None):
        """
        Wait for the exit code.

        Raises
        ------
        subprocess.TimeoutExpired
            Still running after ``timeout`` seconds.

        """
        with self._server.cond:
            if not self._server.cond.wait_for(lambda: self.returncode is not None, timeout):
                raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode

    def send_signal(self, sig):
        """Signal the node (not its group), if it has not exited."""
        if self.returncode is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self):
        """Send SIGTERM."""
        self.send_signal(signal.SIGTERM)

    def kill(self):
        """Send SIGKILL."""
        self.send_signal(signal.SIGKILL)


class _Server:
    """The launcher's end of one fork server: its process, socket and reader thread."""

    def __init__(self, modules):
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        # what is read once per process (BLAS threads at numpy's import, Python's output
        # buffering) as a node started by the launcher has it; the rest is each node's own
        # (the launcher's pid in PARENT_ENV marks the server and its nodes as its own in
        # /proc/PID/environ, as with a plain spawn; each node's PDEATHSIG parent is the server)
        env = dict(os.environ, PYTHONUNBUFFERED='1')
        env[PARENT_ENV] = str(os.getpid())
        try:
            self.proc = subprocess.Popen(
                [sys.executable, '-m', SERVER_MODULE, str(theirs.fileno()), *modules],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                pass_fds=(theirs.fileno(),), env=env)
        finally:
            theirs.close()
        self.sock = ours
        self.owner = os.getpid()
        self.cond = threading.Condition()
        self.children = {}     # pid -> ForkedProcess
        self.exits = {}        # pid -> exit code reported before its ForkedProcess existed
        self.replies = {}      # request id -> reply
        self.next_id = 0
        self.alive = True
        self.send_lock = threading.Lock()
        hello = self._recv(READY_TIMEOUT_S)
        if not hello or not hello.get('ready'):
            err = self.proc.stderr.read().decode('utf-8', 'replace').strip().splitlines()
            self.close()
            raise OSError('fork server did not start: ' + (err[-1] if err else str(hello)))
        self.proc.stderr.close()
        self.forkable = bool(hello.get('forkable'))
        self.reader = threading.Thread(target=self._read, name='lqgame-warm-reader', daemon=True)
        self.reader.start()

    def _recv(self, timeout=None):
        """Return the next message (``None``: end of the socket, or nothing within ``timeout``)."""
        try:
            if timeout is not None:
                ready, _, _ = select.select([self.sock], [], [], timeout)
                if not ready:
                    return None
            data = self.sock.recv(_MAX_MESSAGE)
        except OSError:
            return None
        return json.loads(data) if data else None

    def _read(self):
        """Route the server's messages: spawn replies by request id, exits by pid."""
        while True:
            msg = self._recv()
            with self.cond:
                if msg is None:
                    self.alive = False
                    for child in self.children.values():  # nodes die with the server (PDEATHSIG)
                        if child.returncode is None:
                            child.returncode = -signal.SIGTERM
                    self.cond.notify_all()
                    return
                if 'exit' in msg:
                    child = self.children.get(msg['exit'])
                    if child is None:
                        self.exits[msg['exit']] = msg['code']
                    else:
                        child.returncode = msg['code']
                else:
                    self.replies[msg['id']] = msg
                self.cond.notify_all()

    def spawn(self, module, argv, env, cwd, stdout, stderr):
        """Fork ``module``'s ``main(argv)``; return its :class:`ForkedProcess`."""
        return self.collect(self.request(module, argv, env, cwd, stdout, stderr), argv)

    def request(self, module, argv, env, cwd, stdout, stderr):
        """Ask for a fork of ``module``'s ``main(argv)``; return the id :meth:`collect` takes."""
        with self.cond:
            rid = self.next_id = self.next_id + 1
        req = {'id': rid, 'module': module, 'argv': argv, 'env': env, 'cwd': cwd}
        fds = [stdout] + ([] if stderr is None else [stderr])
        with self.send_lock:
            socket.send_fds(self.sock, [json.dumps(req).encode()], fds)
        return rid

    def collect(self, rid, argv, timeout=None):
        """
        Wait for the reply to request ``rid`` (at most ``timeout`` s); return its process.

        Raises
        ------
        OSError
            The server could not fork it, is gone, or gave no reply within ``timeout``.

        """
        with self.cond:
            self.cond.wait_for(lambda: rid in self.replies or not self.alive, timeout)
            reply = self.replies.pop(rid, None)
            if reply is None or 'pid' not in reply:
                raise OSError('fork server: ' + (reply or {}).get('error', 'gone'))
            child = ForkedProcess(self, reply['pid'], argv)
            self.children[child.pid] = child
            if child.pid in self.exits:
                child.returncode = self.exits.pop(child.pid)
        return child

    def close(self, timeout=5.0):
        """Close the socket (the server exits at once) and reap it."""
        try:
            # shutdown first: close alone leaves the socket open while the reader thread is
            # blocked in recv on it, and the server would not see the end for ``timeout`` s
            try:
                self.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.sock.close()
        finally:
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


_lock = threading.Lock()
_server = None
_broken = None  # why the server cannot be used in this process (then every spawn is plain)


def available():
    """Whether warm spawns can work on this platform (Linux with ``os.pidfd_open``)."""
    return (sys.platform.startswith('linux') and hasattr(os, 'pidfd_open')
            and hasattr(socket, 'send_fds'))


def _get_server(modules):
    global _server, _broken
    with _lock:
        if _server is not None and (not _server.alive or _server.owner != os.getpid()):
            _server.close()
            _server = None
        if _server is None and _broken is None:
            try:
                _server = _Server(modules)
            except OSError as err:
                _broken = str(err)
            else:
                if not _server.forkable:
                    _broken = 'a thread was running in the fork server after its imports'
                    _server.close()
                    _server = None
                else:
                    atexit.register(shutdown)
        return _server


def prestart(modules):
    """
    Start the server in the background (its imports overlap the caller's work); idempotent.

    Returns
    -------
    bool
        True if a server is starting now (False: it is up already, or cannot be used).

    """
    if available() and _server is None and _broken is None:
        threading.Thread(target=_get_server, args=(modules,), name='lqgame-warm-start',
                         daemon=True).start()
        return True
    return False


def spawn_many(requests, modules=(), started=None):
    """
    Start several nodes as forks of the warm server, their requests sent at once.

    The server forks each as its request arrives and answers once that node leads its own
    session, so the nodes' starts overlap instead of following one another.

    Parameters
    ----------
    requests : sequence of tuple
        ``(module, argv, env, cwd, stdout, stderr)`` each, as :func:`spawn` takes them.
    modules : sequence of str
        What the server imports when it starts.
    started : callable, optional
        Interrupted (a signal: KeyboardInterrupt, or what a handler raises) while the replies
        come, the forks asked for still happen: they are taken (each within a bound) and
        given to ``started(processes)`` (``None`` for one not forked) before the
        interruption goes on, so that the caller stops them.

    Returns
    -------
    list
        A :class:`ForkedProcess` or ``None`` (start that one as a plain process) per request.

    """
    server = _get_server(modules) if available() else None
    if server is None:
        return [None] * len(requests)
    rids, out, taken = [None] * len(requests), [None] * len(requests), 0
    try:
        for k, req in enumerate(requests):
            try:
                rids[k] = server.request(*req)
            except OSError:
                pass
        for rid, req in zip(rids, requests):
            out[taken] = _take(server, rid, req)
            taken += 1
    except BaseException:
        for k in range(taken, len(requests)):
            out[k] = _take(server, rids[k], requests[k], timeout=5.0)
        if started is not None:
            started(out)
        raise
    return out


def _take(server, rid, req, timeout=None):
    """Return the process of request ``rid`` (``None``: not forked, start it plain)."""
    try:
        return None if rid is None else server.collect(rid, req[1], timeout)
    except OSError:
        return None


def spawn(module, argv, env, cwd, stdout, stderr=None, modules=()):
    """
    Start a node as a fork of the warm server.

    Parameters
    ----------
    module : str
        The node's module; its ``main(argv)`` runs in the new process.
    argv : list of str
        Its command line (``argv[0]`` the program, then ``--ros-args ...``).
    env : dict
        Its whole environment.
    cwd : str
        Its working directory.
    stdout : int
        A file descriptor for its stdout (and its stderr, unless ``stderr``).
    stderr : int, optional
        A file descriptor for its stderr.
    modules : sequence of str
        What the server imports when it starts (the node modules).

    Returns
    -------
    ForkedProcess or None
        ``None`` where fork is not available or not safe: start a plain process.

    """
    if not available():
        return None
    server = _get_server(modules)
    if server is None:
        return None
    try:
        return server.spawn(module, argv, env, cwd, stdout, stderr)
    except OSError:
        return None


def _forgotten():
    """In a process forked from the launcher's: the parent's server is not this one's."""
    global _server, _lock
    _lock = threading.Lock()  # another thread of the parent may have held it
    if _server is not None:
        try:
            _server.sock.close()
        except OSError:
            pass
        _server = None


if hasattr(os, 'register_at_fork'):
    os.register_at_fork(after_in_child=_forgotten)


def shutdown():
    """End this process's fork server (if any); the next warm spawn starts a new one."""
    global _server
    with _lock:
        server, _server = _server, None
    if server is not None:
        server.close()


# --------------------------------------------------------------------------- the server process

def _send(sock, msg):
    sock.send(json.dumps(msg).encode())


def _threads():
    try:
        return len(os.listdir('/proc/self/task'))
    except OSError:
        return 0


def _preload(modules):
    """Import the node modules and load the message type support they publish and take."""
    for name in modules:
        importlib.import_module(name)
    try:
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from rclpy.experimental import EventsExecutor  # noqa: F401 (imported for its load)
        from rclpy.type_support import check_is_valid_srv_type
        # every node's ~/get_type_description service (rclpy.Node) loads this type's support
        from type_description_interfaces.srv import GetTypeDescription
        for cls in (JointState, String):
            type(cls).__import_type_support__()
        check_is_valid_srv_type(GetTypeDescription)
    except ImportError:
        pass
    # rclpy's logger finds the caller of every log call with inspect.getframeinfo, and the first
    # such call in a process maps every module of sys.modules to its file (a realpath each):
    # a third of a forked node's CPU (0.26 -> 0.17 s a node, paper example, 60 stages). Done
    # once here, every node inherits the map (later imports are added to it as they come).
    inspect.getframeinfo(sys._getframe())


def _child(req, fds, owned, server_pid, started):
    """Become the node of ``req`` (in the forked process); never returns."""
    code = 1
    try:
        os.setsid()
        os.close(started)  # the server reports the pid once it leads its own process group
        for fd in owned:
            os.close(fd)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(fds[0], 1)
        os.dup2(fds[-1], 2)
        for fd in set(fds) | {devnull}:
            if fd > 2:
                os.close(fd)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.environ.clear()
        os.environ.update(req['env'])
        os.environ[PARENT_ENV] = str(server_pid)
        os.chdir(req['cwd'])
        sys.argv = list(req['argv'])
        module = importlib.import_module(req['module'])  # preloaded: already there
        sys.argv[0] = getattr(module, '__file__', None) or sys.argv[0]
        code = module.main(sys.argv)
    except SystemExit as exc:
        code = exc.code
    except BaseException:  # what an uncaught exception in the node would print
        traceback.print_exc()
        code = 1
    if code is None:
        code = 0
    elif not isinstance(code, int):
        sys.stderr.write(f'{code}\n')
        code = 1
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code & 0xff)


def serve(fd, modules):
    """
    Run the fork server on the socket ``fd`` until the launcher closes it.

    It leaves with ``os._exit(0)`` once the socket ends (no interpreter finalisation).

    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    sock = socket.socket(fileno=fd)
    _preload(modules)
    forkable = threading.active_count() == 1
    _send(sock, {'ready': True, 'pid': os.getpid(), 'forkable': forkable, 'threads': _threads()})
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)  # the launcher read the pipe until 'ready' only
    os.close(devnull)
    me = os.getpid()
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ, None)
    owned = {}  # fd -> ('exit', pid): a node's pidfd, or ('started', id, pid): its setsid pipe
    while True:
        for key, _ in sel.select():
            if key.data is not None:
                sel.unregister(key.fd)
                os.close(key.fd)
                del owned[key.fd]
                if key.data[0] == 'started':  # EOF: the node leads its session (or died)
                    _started(sock, sel, owned, *key.data[1:])
                    continue
                pid = key.data[1]
                _, status = os.waitpid(pid, 0)
                _send(sock, {'exit': pid, 'code': os.waitstatus_to_exitcode(status)})
                continue
            try:
                data, fds, _, _ = socket.recv_fds(sock, _MAX_MESSAGE, 2)
            except OSError:
                data, fds = b'', []
            if not data:  # the launcher closed the socket or died: the nodes follow (PDEATHSIG)
                # at once: nothing of the server's needs finalising, and tearing down the
                # interpreter with rclpy and scipy loaded takes a few hundred ms the launcher
                # would wait for at its exit
                os._exit(0)
            req = json.loads(data)
            try:
                sys.stdout.flush()
                sys.stderr.flush()
                wait_r, wait_w = os.pipe()
                pid = os.fork()
                if pid == 0:
                    os.close(wait_r)
                    _child(req, fds, [sock.fileno(), sel.fileno(), *owned], me, wait_w)
                os.close(wait_w)
            except OSError as err:
                _send(sock, {'id': req['id'], 'error': f'{type(err).__name__}: {err}'})
                continue
            finally:
                for f in fds:
                    os.close(f)
            # answered once the child has called setsid (EOF on wait_r): meanwhile the next
            # request is forked
            owned[wait_r] = ('started', req['id'], pid)
            sel.register(wait_r, selectors.EVENT_READ, owned[wait_r])


def _started(sock, sel, owned, rid, pid):
    """Answer request ``rid``: its node ``pid`` leads its own session; watch for its exit."""
    try:
        pidfd = os.pidfd_open(pid)
    except OSError as err:
        _send(sock, {'id': rid, 'error': f'{type(err).__name__}: {err}'})
        return
    owned[pidfd] = ('exit', pid)
    sel.register(pidfd, selectors.EVENT_READ, owned[pidfd])
    _send(sock, {'id': rid, 'pid': pid})


if __name__ == '__main__':
    sys.exit(serve(int(sys.argv[1]), sys.argv[2:]))
