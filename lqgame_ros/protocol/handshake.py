"""
The plant's side of the handshake without ROS: hellos, failure reports, what is missing.

:func:`read_hello` decides what a parsed hello is to a plant (another run's,
a stranger's, refused with a reason, or a player ready with its horizon);
:func:`read_failed` does the same for a ``failed`` message (a node that
cannot start, ``docs/protocol.md``, "Failures"); :func:`startup_missing`
is the one line of what a handshake still lacks, naming the root cause
first: players wait for the recorder's ``ready`` before their hello, so a
missing recorder is named before them.
"""

from typing import NamedTuple, Optional

from ..core.errors import InputError
from ..core.game import parse_horizon
from ..core.text import horizon_text, parse_horizon_pairs, read_horizon

__all__ = [
    'Hello',
    'read_hello',
    'read_failed',
    'FAILED_REASONS',
    'failure_line',
    'startup_missing',
    'requested_horizons',
    'staying_node',
]

# The reasons a node gives in its 'failed' message (docs/protocol.md).
FAILED_REASONS = ('parameter', 'game', 'unsolvable', 'mismatch', 'belief')


class Hello(NamedTuple):
    """
    A plant's verdict on a hello.

    Attributes
    ----------
    kind : str
        ``'other-run'`` (ignore it), ``'stranger'`` (not a player of the
        game), ``'refused'`` (a player of the game, but not acceptable:
        ``reason``, ``detail``) or ``'ok'``.
    player : str or None
    horizon : int, float('inf') or None
    reason, detail : str

    """

    kind: str
    player: Optional[str] = None
    horizon: object = None
    reason: str = ''
    detail: str = ''


def requested_horizons(value, names):
    """
    Return the plant's ``horizons`` parameter as ``{player: T}``.

    Parameters
    ----------
    value : str or list of str
        ``''``, ``'p2=8'``, ``'p1=5,p2=inf'`` or ``['p1=5', 'p2=inf']``.
    names : sequence of str
        The game's players.

    Raises
    ------
    InputError
        Not ``NAME=T`` items, an unknown player or a bad horizon.

    """
    if isinstance(value, str):
        value = [v for v in value.replace(',', ' ').split() if v]
    out = {}
    hint = 'one NAME=T per player, e.g. -p horizons:="[p2=8]"'
    for name, text in parse_horizon_pairs(value, 'horizons', hint).items():
        if name not in names:
            raise InputError(
                'horizons',
                f'{name!r} is not a player of the game',
                f'the game has {", ".join(names)}',
            )
        out[name] = parse_horizon(text, f'horizons[{name}]')
    return out


def read_hello(hello, run_id, names, requested=None):
    """
    Return what a parsed hello is to the plant of ``run_id``.

    The checks, in order: the run (``other-run``), the player's name
    (``stranger``), the horizon's form (``refused``, reason ``malformed``),
    the horizon requested for that player (``refused``, reason ``horizon``).

    Parameters
    ----------
    hello : dict
        With ``player``, ``run_id`` and ``horizon``.
    run_id : str
        The id of this run.
    names : sequence of str
        The game's player names.
    requested : mapping, optional
        Player -> the horizon its hello must announce.

    Returns
    -------
    Hello

    """
    name, run = hello['player'], hello['run_id']
    if run != run_id:
        return Hello('other-run')
    if name not in names:
        return Hello(
            'stranger',
            detail=f'hello from {str(name)[:40]!r}, not a player of this '
            f'game ({", ".join(names)})',
        )
    T = hello['horizon']
    try:
        T = read_horizon(T if not isinstance(T, str) or T == 'inf' else None)
    except ValueError:
        return Hello(
            'refused', name, reason='malformed', detail=f'hello with horizon {str(T)[:20]!r}'
        )
    want = (requested or {}).get(name)
    if want is not None and want != T:
        return Hello(
            'refused',
            name,
            T,
            'horizon',
            f'{name} announced horizon {horizon_text(T)}, the run asked for '
            f'{horizon_text(want)}; start it with -p horizon:={horizon_text(want)}',
        )
    return Hello('ok', name, T)


def staying_node(hello):
    """
    Return the node a hello says stays up after its run (``stays: true``, ``node``), or ``None``.

    A player started with ``exit_on_done:=false`` plays the next run on its
    domain: the plant and the recorder do not wait for it to leave at the
    end of a run (it does not), and the plant waits instead until that player
    has acknowledged every sample of its status events and states.

    Parameters
    ----------
    hello : dict
        A parsed hello.

    Returns
    -------
    str or None
        The node's name (as the ROS graph names it).

    """
    node = hello.get('node')
    if hello.get('stays') is True and isinstance(node, str) and 0 < len(node) <= 256:
        return node
    return None


def read_failed(msg, run_id, names, wait_for_recorder):
    """
    Return a ``failed`` message if it concerns the run of ``run_id``, else ``None``.

    It does if it carries this ``run_id``, or carries none (a node that
    failed before it knew its run) and comes from a node this run waits
    for: one of its players, or the recorder when the plant waits for one.

    Parameters
    ----------
    msg : dict
        With ``node``, ``role``, ``reason`` and ``detail``.
    run_id : str
        The id of this run.
    names : sequence of str
        The game's player names.
    wait_for_recorder : bool
        The run waits for a recorder.

    Returns
    -------
    dict or None

    """
    run = msg.get('run_id')
    if run is not None:
        return msg if run == run_id else None
    role = msg.get('role')
    if role == 'player' and msg.get('player') in names:
        return msg
    if role == 'recorder' and wait_for_recorder:
        return msg
    return None


def failure_line(msg):
    """Return the one line of a failure: ``<node> (<who>) cannot start: <detail>``."""
    who = msg.get('player') or msg.get('role') or 'node'
    node, detail = str(msg.get('node'))[:60], str(msg.get('detail'))[:300]
    return f'{node} ({str(who)[:40]}) cannot start: {detail}'


def startup_missing(names, hellos, *, recorder_ready, wait_for_recorder, players_up=(),
                    counts=None, readers=(), readers_there=()):
    """
    Return what the handshake still lacks, the root cause first.

    Parameters
    ----------
    names : sequence of str
        The game's player names.
    hellos : mapping
        The players that said hello.
    recorder_ready : bool
        The recorder said it is ready.
    wait_for_recorder : bool
        The run waits for a recorder.
    players_up : iterable of str, optional
        Players whose control publisher the plant sees (they run, but
        have not said hello).
    counts : mapping, optional
        ``state``, ``output``, ``status``, ``disturbance`` -> subscriber
        count (``disturbance``: ``None`` without noise).
    readers, readers_there : iterable of str, optional
        Nodes that must subscribe the state before the start (a watcher),
        and the nodes that do.

    Returns
    -------
    list of str
        Empty once the handshake is complete.

    """
    counts = counts or {}
    up = set(players_up)
    out = []
    rec = 1 if wait_for_recorder else 0
    absent = [n for n in names if n not in hellos]
    if not recorder_ready:
        waiting = [n for n in absent if n in up]
        out.append(
            'recorder ready'
            + (
                f' ({", ".join(waiting)} up and waiting for it before ' 'their hello)'
                if waiting
                else ''
            )
        )
    out += [f'hello from {name}' for name in absent if recorder_ready or name not in up]
    n, need = counts.get('state', 0), len(names) + rec + len(readers)
    if n < need:
        out.append(f'state subscribers ({n} of {need})')
    out += [f'state subscriber {name}' for name in readers if name not in readers_there]
    if rec and counts.get('output', 0) < 1:
        out.append('output subscriber (recorder)')
    if rec and counts.get('status', 0) < 1:
        out.append('status subscriber (recorder)')
    if rec and counts.get('disturbance') is not None and counts['disturbance'] < 1:
        out.append('disturbance subscriber (recorder)')
    return out
