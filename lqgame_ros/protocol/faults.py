"""
Group a run's faults into ranges: one per player and run of consecutive stages.

A player that stops answering under ``on_timeout: hold`` (or ``zero``) is a
fault at every stage it misses: the plant reports each of them (the result
file, the recording's ``fault`` events). A person reads them as ranges::

    >>> from lqgame_ros.protocol.faults import group_faults, describe_range
    >>> faults = [{'player': 'p2', 'stage': t, 'reason': 'timeout', 'policy': 'hold',
    ...            'applied': [-1.08]} for t in range(24, 101)]
    >>> [describe_range(r) for r in group_faults(faults)]
    ['p2 missed stages 24-100 (77 stages); hold applied [-1.08]']

ROS-free; ``lqgame run``, ``lqgame evaluate`` and the experiment tables use it.
"""

from dataclasses import dataclass, field

__all__ = ['FaultRange', 'group_faults', 'summarise_faults', 'describe_range', 'RANGES_PER_PLAYER']

RANGES_PER_PLAYER = (
    2  # more ranges of one player and reason are said as one line (summarise_faults)
)

_VERBS = {'timeout': 'missed', 'late': 'was late for'}


@dataclass(frozen=True)
class FaultRange:
    """
    Faults of one player at consecutive stages, with one reason and policy.

    Attributes
    ----------
    player : str or None
        The player (``None`` for a start-up fault).
    reason : str
        The faults' reason (``timeout``, ``late``, ``startup``...).
    policy : str or None
        The ``on_timeout`` policy in force.
    first, last : int
        The first and the last stage of the range.
    count : int
        The number of faults in it (``last - first + 1`` for stage faults).
    applied : list or None
        The control the policy applied at the range's last stage.
    missing : tuple of str
        What a start-up fault was waiting for.
    runs : int
        How many ranges of consecutive stages this one stands for (more than
        1: :func:`summarise_faults` merged scattered ranges; ``first`` and
        ``last`` then span them).
    longest : tuple of int
        The first and last stage of the longest of them.

    """

    player: object
    reason: str
    policy: object
    first: int
    last: int
    count: int
    applied: object = None
    missing: tuple = field(default_factory=tuple)
    runs: int = 1
    longest: tuple = ()

    def payload(self):
        """
        Return the range as a JSON object.

        Returns
        -------
        dict
            ``player``, ``reason``, ``policy``, ``first``, ``last``,
            ``count``, ``applied`` and, for a start-up fault, ``missing``.

        """
        out = {
            'player': self.player,
            'reason': self.reason,
            'policy': self.policy,
            'first': self.first,
            'last': self.last,
            'count': self.count,
            'applied': self.applied,
        }
        if self.missing:
            out['missing'] = list(self.missing)
        if self.runs > 1:
            out.update(runs=self.runs, longest=list(self.longest))
        return out


def _stage(fault):
    stage = fault.get('stage')
    return stage if isinstance(stage, int) and not isinstance(stage, bool) else None


def group_faults(faults):
    """
    Group fault events into ranges of consecutive stages per player.

    Parameters
    ----------
    faults : iterable of dict
        Fault events as the plant reports them (``player``, ``stage``,
        ``reason``, ``policy``, optionally ``applied`` and ``missing``).

    Returns
    -------
    list of FaultRange
        Ordered by first stage (then player); faults without a stage, and
        start-up faults, are ranges of their own.

    """
    ranges = []
    open_ = {}  # (player, reason, policy) -> index in ranges of the range a next stage extends
    for fault in faults:
        if not isinstance(fault, dict):
            continue
        stage = _stage(fault)
        key = (str(fault.get('player')), str(fault.get('reason')), str(fault.get('policy')))
        missing = tuple(str(m) for m in fault.get('missing') or ())
        at = open_.get(key)
        if stage is not None and at is not None and ranges[at].last + 1 == stage and not missing:
            r = ranges[at]
            ranges[at] = FaultRange(
                r.player,
                r.reason,
                r.policy,
                r.first,
                stage,
                r.count + 1,
                fault.get('applied', r.applied),
            )
            continue
        ranges.append(
            FaultRange(
                fault.get('player'),
                fault.get('reason'),
                fault.get('policy'),
                stage if stage is not None else 0,
                stage if stage is not None else 0,
                1,
                fault.get('applied'),
                missing,
            )
        )
        if stage is not None and not missing:
            open_[key] = len(ranges) - 1
        else:
            open_.pop(key, None)
    order = sorted(range(len(ranges)), key=lambda i: (ranges[i].first, str(ranges[i].player), i))
    return [ranges[i] for i in order]


def summarise_faults(faults, per_player=RANGES_PER_PLAYER):
    """
    Group faults into ranges, and the ranges of a player scattered over a run into one.

    A player late at scattered stages (a loaded machine) would still be one
    line per range; past ``per_player`` ranges of one player, reason and
    policy, they are one :class:`FaultRange` with ``runs`` > 1.

    Parameters
    ----------
    faults : iterable of dict
        Fault events (see :func:`group_faults`).
    per_player : int, optional
        The most ranges of one player, reason and policy said one by one.

    Returns
    -------
    list of FaultRange
        Ordered by first stage.

    """
    ranges = group_faults(faults)
    by_key = {}
    for r in ranges:
        if r.reason != 'startup':
            by_key.setdefault((str(r.player), str(r.reason), str(r.policy)), []).append(r)
    out = [r for r in ranges if r.reason == 'startup']
    for group in by_key.values():
        if len(group) <= per_player:
            out += group
            continue
        longest = max(group, key=lambda r: (r.count, -r.first))
        out.append(
            FaultRange(
                group[0].player,
                group[0].reason,
                group[0].policy,
                group[0].first,
                max(r.last for r in group),
                sum(r.count for r in group),
                group[-1].applied,
                runs=len(group),
                longest=(longest.first, longest.last),
            )
        )
    return sorted(out, key=lambda r: (r.first, str(r.player)))


def _applied_text(applied):
    try:
        return '[' + ', '.join(f'{float(v):.3g}' for v in applied) + ']'
    except (TypeError, ValueError):
        return str(applied)[:60]


def describe_range(r, exit_code=None):
    """
    Say a fault range in one line.

    Parameters
    ----------
    r : FaultRange
        The range.
    exit_code : int, optional
        The exit code of the player's process, when it is known and not 0
        (said as ``its process exited with -9``).

    Returns
    -------
    str
        For example ``p2 missed stages 24-100 (77 stages; its process
        exited with -9); hold applied [-1.08]``.

    """
    if r.reason == 'startup':
        return 'start-up handshake incomplete: missing ' + (', '.join(r.missing) or '?')
    verb = 'missed' if exit_code not in (None, 0) else _VERBS.get(r.reason, f'{r.reason} at')
    if r.runs > 1:
        a, b = r.longest
        stages = f'{r.count} stages in {r.runs} runs from stage {r.first} to {r.last}'
        notes = [f'the longest {a}-{b}, {b - a + 1} stages' if b > a else 'one stage each']
    elif r.count == 1:
        stages, notes = f'stage {r.first}', []
    else:
        stages, notes = f'stages {r.first}-{r.last}', [f'{r.count} stages']
    if exit_code not in (None, 0):
        notes.append(f'its process exited with {exit_code}')
    text = f'{r.player} {verb} {stages}' + (f' ({"; ".join(notes)})' if notes else '')
    if r.policy == 'abort':
        return text + '; the run was aborted (on_timeout=abort)'
    if r.applied is not None:
        return text + f'; {r.policy} applied {_applied_text(r.applied)}'
    return text + (f' (on_timeout={r.policy})' if r.policy else '')
