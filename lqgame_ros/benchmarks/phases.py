"""
Where a recorded run's start-up goes: its phases, from process start times and its recording.

Linux only (``/proc``). While ``lqgame run`` plays, a thread lists the launcher's descendants
(``/proc/PID/task/PID/children``) and reads each one's start time (``/proc/PID/stat``, in the
kernel's clock ticks since boot); the recording gives the times its recorder received the
plant's status events, the players' hellos and the stages. Every time is put on the clock of
``time.clock_gettime(CLOCK_BOOTTIME)``, the kernel's clock of process start times (10 ms
resolution there), the recording's wall-clock times shifted by one offset. The phases, in
seconds from the launcher's start:

* ``launcher``: the launcher's interpreter, its imports and the game's checks, until it
  starts the fork server;
* ``server``: the fork server's imports (rclpy, numpy, scipy, the node modules), until the
  first node is forked;
* ``forks``: from the first node forked to the last;
* ``discovery``: from the last fork until the recorder has the plant's first status event
  (``rclpy.init``, the nodes, DDS discovery of the plant and the recorder);
* ``hellos``: until the recorder has every player's hello;
* ``start``: until the first stage's state;
* ``stages``: the stages;
* ``end``: from the last stage to the launcher's exit (the recorder's close, the
  acknowledgements, the nodes' exits, the result, the server's end).
"""

import os
import re
import subprocess
import threading
import time

from .floor import boot_clock as _now

__all__ = ['PHASES', 'run_phases']

PHASES = ('launcher', 'server', 'forks', 'discovery', 'hellos', 'start', 'stages', 'end')
_TICK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
_NODE_PID = re.compile(r'(lqgame_\w+) pid (\d+)')


def _start_time(pid):
    """Return the start time of ``pid`` on the boot clock (seconds), or ``None`` if it is gone."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as fh:
            stat = fh.read()
    except OSError:
        return None
    return int(stat.rsplit(')', 1)[1].split()[19]) / _TICK   # field 22, starttime


def _children(pid):
    try:
        with open(f'/proc/{pid}/task/{pid}/children', encoding='ascii') as fh:
            return [int(p) for p in fh.read().split()]
    except OSError:
        return []


class _Watch(threading.Thread):
    """List the descendants of ``root`` and their start times until told to stop."""

    def __init__(self, root, period=0.005):
        super().__init__(daemon=True)
        self.root, self.period = root, period
        self.parent, self.started = {}, {}   # pid -> parent pid, start time
        self.done = threading.Event()

    def run(self):
        while not self.done.is_set():
            todo = [self.root]
            while todo:
                pid = todo.pop()
                for child in _children(pid):
                    if child not in self.started:
                        start = _start_time(child)
                        if start is not None:
                            self.started[child], self.parent[child] = start, pid
                    todo.append(child)
            self.done.wait(self.period)


def _recorded_times(path, offset):
    """Return the recording's event times on the boot clock: name -> seconds."""
    import json

    from ..bag.reader import open_bag
    events = {'hellos': []}
    for m in open_bag(path).messages(['/lqgame/status', '/lqgame/hello', '/lqgame/state']):
        t = m.log_time_ns * 1e-9 - offset
        if m.topic == '/lqgame/status':
            event = json.loads(m.message.data).get('event')
            events.setdefault(f'status {event}', t)
        elif m.topic == '/lqgame/hello':
            events['hellos'].append(t)
        else:
            events.setdefault('first stage', t)
            events['last stage'] = t
    return events


def run_phases(cmd, record, timeout=120.0):
    """
    Run ``cmd`` (an ``lqgame run ... --record record`` command line) and time its phases.

    Returns ``{'wall_s', 'phases': {name: seconds}, 'events': {...}}``; the
    phases sum to ``wall_s``. Raises if the run fails or a time is missing.
    """
    offset = time.time() - _now()
    start = _now()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    watch = _Watch(proc.pid)
    watch.start()
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        end = _now()
        watch.done.set()
        watch.join()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f'{" ".join(map(str, cmd))} exited {proc.returncode}: {err[-500:]}')
    nodes = {int(pid) for _, pid in _NODE_PID.findall(out)}
    forks = sorted(watch.started[p] for p in nodes if p in watch.started)
    servers = {watch.parent[p] for p in nodes if p in watch.parent}
    if not forks or len(forks) != len(nodes) or len(servers) != 1:
        raise RuntimeError(f'the nodes {sorted(nodes)} were not all seen forked by one server '
                           f'({sorted(watch.started)})')
    server = watch.started.get(servers.pop())
    ev = _recorded_times(record, offset)
    marks = [start, server, forks[0], forks[-1], ev.get('status waiting'),
             max(ev['hellos'], default=None), ev.get('first stage'), ev.get('last stage'), end]
    if any(m is None for m in marks):
        raise RuntimeError(f'a time is missing: {marks}')
    phases = {name: b - a for name, a, b in zip(PHASES, marks, marks[1:])}
    return {'wall_s': end - start, 'phases': phases,
            'events': {k: (v - start if not isinstance(v, list) else [x - start for x in v])
                       for k, v in ev.items()}}
