"""
Faults summarised: consecutive faults of one player as one range and one line.

A run's ``fault`` events (``docs/protocol.md``) are one per player and stage.
:func:`fault_ranges` groups them into runs of consecutive stages of one
player (same reason and policy); :func:`fault_range_text` is the one line
of a range, with a hint that fits the policy in force. The plant's log, the
launcher and ``lqgame evaluate`` print these lines; every fault stays in the
events, the JSON and the recording. :func:`summarise_faults` also merges a
player's ranges scattered over a run (late now and then on a loaded
machine) into one, so a report stays a few lines whatever the run.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

__all__ = ['FaultRange', 'fault_ranges', 'fault_range_text', 'fault_lines', 'policy_hint',
           'summarise_faults', 'RANGES_PER_PLAYER']

RANGES_PER_PLAYER = 2  # more ranges of one player, reason and policy: one line (summarise_faults)


@dataclass
class FaultRange:
    """
    Consecutive stages ``first..last`` in which one player's control was missing.

    Attributes
    ----------
    player : str
    first, last : int
        The first and last stage of the range (``last >= first``).
    reason : str
        ``timeout`` (lockstep) or ``late`` (paced).
    policy : str
        The ``on_timeout`` policy applied: ``abort``, ``hold`` or ``zero``.
    applied : tuple of float or None
        The control applied at the first stage of the range (``None`` under abort).
    runs : int
        How many ranges of consecutive stages this one stands for (more than
        1: :func:`summarise_faults` merged scattered ranges; ``first`` and
        ``last`` then span them).
    missed : int or None
        With ``runs`` > 1: the stages missed in all of them.
    longest : tuple of int
        With ``runs`` > 1: the first and last stage of the longest of them.

    """

    player: str
    first: int
    last: int
    reason: str
    policy: str
    applied: Optional[Tuple[float, ...]] = None
    runs: int = 1
    missed: Optional[int] = None
    longest: Tuple[int, ...] = ()

    @property
    def count(self):
        """Return the number of stages missed in the range."""
        return self.missed if self.missed is not None else self.last - self.first + 1

    def payload(self):
        """
        Return the range as a JSON object.

        Returns
        -------
        dict
            ``player``, ``reason``, ``policy``, ``first``, ``last``, ``count``,
            ``applied``; ``runs`` and ``longest`` for merged ranges.

        """
        out = {'player': self.player, 'reason': self.reason, 'policy': self.policy,
               'first': self.first, 'last': self.last, 'count': self.count,
               'applied': None if self.applied is None else list(self.applied)}
        if self.runs > 1:
            out.update(runs=self.runs, longest=list(self.longest))
        return out


def fault_ranges(faults):
    """
    Group fault events into ranges of consecutive stages per player.

    Parameters
    ----------
    faults : iterable of dict
        Fault events (``player``, ``stage``, ``reason``, ``policy``,
        ``applied``) in the order they happened; start-up faults (no
        player) are skipped.

    Returns
    -------
    list of FaultRange
        In the order of their first stage (then of the players).

    """
    open_ranges, out = {}, []
    for fault in faults:
        name = fault.get('player')
        if name is None or not isinstance(fault.get('stage'), int) or \
                fault.get('reason') == 'startup':
            continue  # a start-up fault (the handshake's, or a node that cannot start): no stage
        t, reason, policy = fault['stage'], fault.get('reason', ''), fault.get('policy', '')
        cur = open_ranges.get(name)
        if cur is not None and cur.last + 1 == t and cur.reason == reason and cur.policy == policy:
            cur.last = t
            continue
        applied = fault.get('applied')
        cur = FaultRange(
            name, t, t, reason, policy, tuple(applied) if applied is not None else None
        )
        open_ranges[name] = cur
        out.append(cur)
    out.sort(key=lambda r: (r.first, r.player))
    return out


def summarise_faults(faults, per_player=RANGES_PER_PLAYER):
    """
    Return :func:`fault_ranges`, with a player's scattered ranges merged past ``per_player``.

    Parameters
    ----------
    faults : iterable of dict
        Fault events (see :func:`fault_ranges`).
    per_player : int, optional
        The most ranges of one player, reason and policy said one by one.

    Returns
    -------
    list of FaultRange
        Ordered by first stage; a merged range has ``runs`` > 1.

    """
    by_key = {}
    for r in fault_ranges(faults):
        by_key.setdefault((r.player, r.reason, r.policy), []).append(r)
    out = []
    for group in by_key.values():
        if len(group) <= per_player:
            out += group
            continue
        longest = max(group, key=lambda r: (r.count, -r.first))
        out.append(FaultRange(group[0].player, group[0].first, max(r.last for r in group),
                              group[0].reason, group[0].policy, group[-1].applied, runs=len(group),
                              missed=sum(r.count for r in group),
                              longest=(longest.first, longest.last)))
    out.sort(key=lambda r: (r.first, r.player))
    return out


def policy_hint(policy, player):
    """
    Return what to do about a missing player under ``policy``.

    Parameters
    ----------
    policy : str
        The ``on_timeout`` policy in force.
    player : str
        The player at fault.

    Returns
    -------
    str

    """
    if policy == 'abort':
        return 'raise timeout_s, or set on_timeout:=hold|zero to play on without it'
    return f"{player}'s own log says why it stopped answering"


def _vector_text(values):
    return '[' + ', '.join(f'{v:.3g}' for v in values) + ']'


def fault_range_text(rng, cause=None, hint=True):
    """
    Return the one line of a fault range.

    ``p2 missed stages 24-100 (77 stages); hold applied [-1.08]``, with the
    player's known cause (``its process exited with -9``) inside the
    parentheses and the policy's hint after a semicolon.

    Parameters
    ----------
    rng : FaultRange
        One player's consecutive faults.
    cause : str, optional
        Why the player stopped, where the caller knows it.
    hint : bool, optional
        Append :func:`policy_hint`.

    Returns
    -------
    str

    """
    if rng.runs > 1:
        a, b = rng.longest
        what = (f'{rng.player} missed {rng.count} stages in {rng.runs} runs from stage '
                f'{rng.first} '
                f'to {rng.last} (the longest {a}-{b}, {b - a + 1} stages, {rng.reason}')
    elif rng.count == 1:
        what = f'{rng.player} missed stage {rng.first} ({rng.reason}'
    else:
        what = (
            f'{rng.player} missed stages {rng.first}-{rng.last} ({rng.count} stages, '
            f'{rng.reason}'
        )
    what += f'; {cause})' if cause else ')'
    if rng.policy == 'abort':
        what += '; aborted'
    else:
        what += f'; {rng.policy} applied'
        if rng.applied is not None:
            what += ' ' + _vector_text(rng.applied)
    if hint:
        what += '; ' + policy_hint(rng.policy, rng.player)
    return what


def fault_lines(faults, causes=None, hint=True):
    """
    Return one line per fault range of ``faults`` (see :func:`fault_range_text`).

    Parameters
    ----------
    faults : iterable of dict
        The run's faults (the plant's fault events).
    causes : mapping, optional
        Player -> why it stopped (for example its exit status).
    hint : bool, optional
        Append :func:`policy_hint`.

    Returns
    -------
    list of str

    """
    causes = causes or {}
    return [fault_range_text(r, causes.get(r.player), hint) for r in fault_ranges(faults)]
