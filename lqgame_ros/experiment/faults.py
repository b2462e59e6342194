"""
Faults injected into an experiment's runs: a player killed or paused at a stage.

A fault is part of a cell (:class:`Fault`); :func:`parse_fault` reads one
from a spec and :func:`inject` lands it on a run in progress (a
:class:`lqgame_ros.launcher.Launch`) once the plant has reported its stage.
"""

import math
import os
import signal
import time
from dataclasses import dataclass

from ..core.errors import InputError, choice_hint

__all__ = ['Fault', 'FAULT_ACTIONS', 'FAULT_KEYS', 'parse_fault', 'inject']

FAULT_ACTIONS = {'kill': signal.SIGKILL, 'pause': signal.SIGSTOP}
FAULT_KEYS = ('player', 'stage', 'action', 'seconds')


@dataclass(frozen=True)
class Fault:
    """
    A fault of one run: ``player`` gets SIGKILL (``kill``) or SIGSTOP (``pause``).

    The signal goes once the plant has reported ``stage``; a paused player
    gets SIGCONT ``seconds`` later.
    """

    player: str
    stage: int
    action: str = 'kill'
    seconds: float = 1.0

    def label(self):
        """Return the fault's name in a cell's slug (``kill-p2-at-10``)."""
        what = self.action if self.action == 'kill' else f'pause{self.seconds:g}s'
        return f'{what}-{self.player}-at-{self.stage}'

    def as_dict(self):
        """Return the fault as a spec gives it (``seconds`` only for a pause)."""
        out = {'player': self.player, 'stage': self.stage, 'action': self.action}
        if self.action == 'pause':
            out['seconds'] = self.seconds
        return out


def parse_fault(key, value, game, stages, error=InputError):
    """
    Read one entry of a spec's ``faults``: ``None`` or a :class:`Fault`.

    Parameters
    ----------
    key : str
        The entry's name in errors (``faults[1]``).
    value : object
        The spec's value: ``null`` or ``{player, stage, action, seconds}``.
    game : Game
        The experiment's game (its players).
    stages : int
        Stages per run.
    error : type
        The :class:`~lqgame_ros.core.errors.InputError` subclass to raise.

    Returns
    -------
    Fault or None

    """
    if value is None or value in ('none', 'null'):
        return None
    if not isinstance(value, dict):
        raise error(key, f'must be null or a mapping {{player, stage, action}}, got {value!r}',
                    'e.g. faults: [null, {player: p2, stage: 10, action: kill}]')
    for k in value:
        if k not in FAULT_KEYS:
            raise error(f'{key}.{k}', 'is no fault key',
                        choice_hint(k, FAULT_KEYS, f'the keys are {", ".join(FAULT_KEYS)}'))
    player = value.get('player')
    if player not in game.names:
        raise error(f'{key}.player', f'must name a player, got {player!r}',
                    choice_hint(str(player), game.names, f'the game has {", ".join(game.names)}'))
    stage = value.get('stage')
    if isinstance(stage, bool) or not isinstance(stage, int) or not 1 <= stage <= stages:
        raise error(f'{key}.stage',
                    f'must be an integer in 1..{stages} (the stages), got {stage!r}',
                    f'e.g. stage: {max(1, stages // 2)}')
    action = value.get('action', 'kill')
    if action not in FAULT_ACTIONS:
        listing = 'kill (SIGKILL) or pause (SIGSTOP for `seconds`, then SIGCONT)'
        raise error(f'{key}.action', f'must be kill or pause, got {action!r}',
                    choice_hint(str(action), FAULT_ACTIONS, listing))
    seconds = value.get('seconds', 1.0)
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) \
            or not 0 < seconds < math.inf:
        raise error(f'{key}.seconds', f'must be a positive number of seconds, got {seconds!r}',
                    'how long a paused player stays stopped, e.g. seconds: 2')
    if 'seconds' in value and action != 'pause':
        raise error(f'{key}.seconds', 'is only for action: pause', 'leave it out for a kill')
    return Fault(player, stage, action, float(seconds))


def inject(launch, fault, stop_event, pool=None):
    """
    Wait for the fault's stage, then signal the player.

    Parameters
    ----------
    launch : lqgame_ros.launcher.Launch
        The run, started.
    fault : Fault
        What to inject, and when.
    stop_event : threading.Event
        Set when the run is being stopped (ends a pause early).
    pool : mapping, optional
        Player name -> ``Popen`` of players started outside the launcher.

    Returns
    -------
    int or None
        The stage reached at the injection; ``None``: not injected (the
        run ended, or was over, first).

    """
    from ..protocol import wire
    cfg = launch.config
    deadline = time.monotonic() + cfg.startup_timeout_s + cfg.timeout_s * fault.stage + 60.0
    reached = 0
    while reached < fault.stage and not stop_event.is_set() and time.monotonic() < deadline:
        reached = launch.wait_for_stage(fault.stage, timeout=1.0)
        if launch.procs[wire.PLANT_NODE].poll() is not None:
            break
    if reached < fault.stage or launch.plant_done:
        return None  # the plant ended first (or the run is over: progress comes every 0.2 s)
    proc = (pool or {}).get(fault.player) or launch.procs.get(wire.player_node(fault.player))
    if proc is None or proc.poll() is not None:
        return None
    os.kill(proc.pid, FAULT_ACTIONS[fault.action])
    if fault.action == 'pause':
        stop_event.wait(fault.seconds)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
    return reached
