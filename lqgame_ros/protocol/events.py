"""
The JSON messages of the protocol and run binding.

Status events (``/lqgame/status``), hellos (``/lqgame/hello``) and the
recorder's messages (``/lqgame/recorder/ready``, ``.../progress``) are
``std_msgs/msg/String`` holding one compact JSON object. In an authenticated
run each ends with a ``mac`` entry (:func:`lqgame_ros.protocol.auth.sign_json`).
:func:`read_json` is the one way to take such a text in: it parses, checks
the MAC and says why it refuses.

:class:`RunBinding` is how a player or a recorder chooses its run: the run
id it was given, else the first run whose ``waiting`` (or, for the recorder,
``start``) event it sees; with re-binding allowed, a new run once the bound
one is done.
"""

import hashlib
import json

from ..jsonutil import jsonable
from .auth import sign_json, split_json_mac, verify_json
from .codec import RUN_ID_RE

__all__ = ['Refused', 'json_text', 'event_text', 'read_json', 'game_digest', 'RunBinding']


class Refused(ValueError):
    """A message that is not taken; ``reason`` is ``'malformed'`` or ``'auth'``."""

    def __init__(self, reason, detail):
        self.reason = reason
        super().__init__(detail)


def json_text(obj, topic, key=None):
    """
    Compact JSON of ``obj`` (keys in the given order).

    Signed for ``topic`` when ``key`` is given.
    """
    text = json.dumps(jsonable(obj), separators=(',', ':'), allow_nan=False)
    return sign_json(text, topic, key) if key is not None else text


def event_text(event, run_id, topic, key=None, **fields):
    """
    One status event: ``{"event": ..., "run_id": ..., **fields}``.

    Signed when ``key`` is given.
    """
    return json_text({'event': event, 'run_id': run_id, **fields}, topic, key)


def read_json(text, topic, key=None, require=()):
    """
    Return the JSON object of a protocol message.

    :class:`Refused` if it is not one or its MAC is wrong.

    Parameters
    ----------
    text : str
        The message text.
    topic : str
        The topic it came on (part of the MAC input).
    key : bytes, optional
        The run's key: a missing or wrong ``mac`` is refused (``'auth'``).
    require : sequence of str, optional
        Keys that must be present (``'malformed'`` otherwise).

    Returns
    -------
    dict
        Without the ``mac`` entry.

    """
    try:
        obj = json.loads(text)
    except (ValueError, TypeError):
        raise Refused('malformed', 'not JSON') from None
    if not isinstance(obj, dict):
        raise Refused('malformed', 'not a JSON object')
    if key is not None and not verify_json(text, topic, key):
        raise Refused('auth', 'no MAC' if split_json_mac(text)[1] is None else 'wrong MAC')
    obj.pop('mac', None)
    missing = [k for k in require if k not in obj]
    if missing:
        raise Refused('malformed', f'no {", ".join(missing)}')
    return obj


def game_digest(text):
    """
    SHA-256 (hex) of a ``/lqgame/game`` text.

    As the ``waiting`` event's ``game_sha256`` carries it.
    """
    return hashlib.sha256(text.encode('utf-8')).hexdigest()


class RunBinding:
    """
    The run a player or recorder follows.

    Parameters
    ----------
    wanted : str, optional
        Follow this run id only (the node's ``run_id`` parameter).
    rebind : bool, optional
        Once the bound run is done, follow the next run that announces itself.

    Attributes
    ----------
    run_id : str or None
        The bound run.
    event : dict or None
        Its ``waiting`` event (``game_sha256``, ``stages``, ``players``...), once seen.
    done : bool
        Its ``done`` event arrived.

    """

    def __init__(self, wanted=None, rebind=False):
        self.wanted = wanted
        self.rebind = rebind
        self.run_id = None
        self.event = None
        self.done = False

    def offer(self, event):
        """
        Consider a ``waiting``/``start`` event.

        Returns ``'bound'``, ``'rebound'``, ``'same'`` or ``'ignored: <why>'``.
        """
        run = str(event.get('run_id'))
        if not RUN_ID_RE.fullmatch(run):
            return 'ignored: not a run id'
        if self.wanted is not None and run != self.wanted:
            return f'ignored: not run {self.wanted}'
        if self.run_id == run:
            if self.event is None and event.get('event') == 'waiting':
                self.event = event
            return 'same'
        if self.run_id is not None and not (self.done and self.rebind):
            return f'ignored: bound to run {self.run_id}' + (', still in progress' if not self.done
                                                             else '')
        again = self.run_id is not None
        self.run_id, self.done = run, False
        self.event = event if event.get('event') == 'waiting' else None
        return 'rebound' if again else 'bound'

    def mine(self, event):
        """Return True if ``event`` belongs to the bound run."""
        return self.run_id is not None and event.get('run_id') == self.run_id

    @property
    def stages(self):
        s = (self.event or {}).get('stages')
        return s if isinstance(s, int) and not isinstance(s, bool) and s > 0 else None

    @property
    def game_sha256(self):
        return (self.event or {}).get('game_sha256')
