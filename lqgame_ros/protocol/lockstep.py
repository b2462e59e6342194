"""
The plant's stage loop without ROS: stages, missing controls, policies, flow control, draining.

:class:`Lockstep` is the state machine of ``docs/protocol.md`` ("The stage
loop", "Timeouts and policies", "Flow control"): it publishes ``x_t``
through its sink, takes the players' controls, substitutes the missing ones
under ``hold`` or ``zero`` (or aborts), steps the state, holds ``x_t`` back
while the recorder is more than ``window`` stages behind, and ends the run.
:class:`Drain` is the plant's leaving order after ``done``. The plant node
only decodes, checks and calls them; the tests drive them in-process with a
fake clock.

The sink is any object with the methods of :class:`Sink`.
"""

import time

import numpy as np

from ..core.closedloop import output_stage_costs
from . import wire
from .faults import FaultRange, fault_range_text

__all__ = ['Lockstep', 'Sink', 'Drain', 'MIN_WINDOW', 'FAULT_WINDOW']

# The smallest recorder window that can work: the recorder reports every PROGRESS_EVERY outputs and
# the plant goes on once it is within window // 2, so window // 2 >= PROGRESS_EVERY.
MIN_WINDOW = 32
# Fault events (status, keep_last STATUS_DEPTH) the plant may publish ahead of the recorder's
# count of those it has written: well inside the history, so a lagging recorder loses none.
FAULT_WINDOW = wire.STATUS_DEPTH // 2


class Sink:
    """
    What a :class:`Lockstep` sends out (the plant node publishes and logs).

    Every method is a no-op here; a sink overrides those it needs.
    """

    def state(self, t, x):
        """Publish ``x_t``."""

    def output(self, t, y):
        """Publish ``y_t``."""

    def disturbance(self, t, w):
        """Publish ``w_t`` (runs with noise)."""

    def event(self, kind, **fields):
        """Publish a status event."""

    def log(self, level, text):
        """Log one line; ``level`` is ``'info'``, ``'warn'`` or ``'error'``."""

    def ended(self, outcome):
        """Record that the run ended: ``completed``, ``completed_with_faults`` or ``aborted``."""


class Lockstep:
    """
    One run's stages 1..S in lockstep with the players' controls.

    Parameters
    ----------
    game : Game
        The game played (its ``x0`` is x_1).
    stages : int
        S.
    sink : Sink
    timeout_s : float, optional
        Lockstep: seconds to wait for the controls of a stage; also how long
        x_t waits for the recorder at most.
    on_timeout : str, optional
        ``abort``, ``hold`` or ``zero``.
    rate_hz : float, optional
        0: lockstep; > 0: paced (the node's timers call :meth:`tick` and :meth:`grace`).
    window : int, optional
        Flow control: x_t is not published while ``t - recorded > window``
        (0: no flow control), nor, once the recorder reports how many fault
        events it has written, while more than :data:`FAULT_WINDOW` of the
        run's faults are not written yet.
    noise : Disturbance, optional
    clock : callable, optional
        Monotonic seconds.

    """

    def __init__(
        self,
        game,
        stages,
        sink,
        *,
        timeout_s=10.0,
        on_timeout='abort',
        rate_hz=0.0,
        window=0,
        noise=None,
        clock=time.monotonic,
    ):
        self.game, self.stages, self.sink = game, stages, sink
        self.timeout_s, self.on_timeout, self.rate_hz = timeout_s, on_timeout, rate_hz
        self.noise, self.clock = noise, clock
        self.window, self.flow = window, window > 0
        self.N, self.names, self.slices, self.sizes = game.N, game.names, game.slices, game.m
        self.A, self.B, self.C, self.D = game.A, game.B, game.C, game.D
        self.x = np.array(game.require_x0(), dtype=float)
        self.x1 = self.x.copy()
        self.u = np.zeros(game.M)
        self.Y = np.empty((min(stages, 4096), game.p))  # outputs and controls played (the costs)
        self.U = np.empty((min(stages, 4096), game.M))
        self.last_u = [None] * self.N  # last applied control per player (for 'hold')
        self.last_accepted = [0] * self.N  # last stage whose control each player sent
        self.last_state = 0  # last stage whose state was published
        self.have = [False] * self.N
        self.missing = self.N
        self.t = 0  # the stage whose controls are awaited (0: not started)
        self.completed = 0
        self.running = False
        self.outcome = None
        self.faults = []
        self.open_faults = {}  # player index -> its FaultRange still growing
        self.recorded = 0  # last output stage the recorder reported written
        self.recorded_faults = None  # fault events it reported written (None: it does not say)
        self.held = self.held_since = (
            None  # the stage whose x_t waits for the recorder, since when
        )
        self.holds, self.held_s = 0, 0.0
        self.deadline = None
        self.tick_due = False
        self.t_start = self.t_end = None

    # ------------------------------------------------------------------ the loop
    def start(self):
        """Begin stage 1 (the handshake is complete)."""
        self.running = True
        self.t_start = self.clock()
        self.begin(1)

    def begin(self, t):
        """
        Publish x_t and wait for every control of stage t.

        Unless the recorder is too far behind: then x_t waits for its
        progress (:meth:`recorder_progress`) or for ``timeout_s``
        (:meth:`supervise`).
        """
        if self.flow and (t - self.recorded > self.window
                          or self._faults_ahead() > FAULT_WINDOW):
            if self.held is None:
                self.held, self.held_since = t, self.clock()
                self.holds += 1
            return
        self.t = t
        self.have = [False] * self.N
        self.missing = self.N
        self.sink.state(t, self.x)
        self.last_state = t
        self.deadline = self.clock() + self.timeout_s

    def due(self, i, t):
        """Return True if player i's control for stage t is the one awaited now."""
        return self.running and t == self.t and not self.have[i]

    def offer(self, i, t, u):
        """
        Take player i's control ``u`` for stage t if it is due.

        Returns
        -------
        tuple of (str, str) or None
            ``None`` if it was applied, else ``(reason, detail)``: ``early``
            (a stage the plant has not reached, or before the start),
            ``stale`` (a stage already played, or after the end) or
            ``duplicate`` (a second control of the current stage). ``stage``
            is only the vector check's (a stamp outside 1..S), so the plant
            and the recorder count it alike.

        """
        if self.outcome is not None or (self.running and t < self.t):
            return 'stale', f'stage {t}, a stage already played (' + (
                f'at stage {self.t})' if self.running else 'the run is over)')
        if not self.running or t > self.t:
            return 'early', f'stage {t}, a stage not reached yet (' + (
                f'at stage {self.t})' if self.running else 'not started)')
        if self.have[i]:
            return 'duplicate', f'second control for stage {t}'
        self.accept(i, t, u)
        return None

    def accept(self, i, t, u):
        """Apply player i's control ``u`` for stage t (due); the stage ends once all are in."""
        self.u[self.slices[i]] = u
        self.last_u[i] = u
        self.last_accepted[i] = t
        self.have[i] = True
        self.missing -= 1
        if i in self.open_faults:
            self._close_fault(i)
        if self.missing == 0:
            self._complete()
            if self.running and (self.rate_hz == 0 or self.tick_due):
                self.tick_due = False
                self.begin(self.t + 1)

    def _complete(self):
        """Every control of stage t is in (or substituted): y_t, then the state steps."""
        t, x, u = self.t, self.x, self.u
        y = self.C @ x + self.D @ u
        self.sink.output(t, y)
        if t > len(self.Y):
            self.Y = np.concatenate([self.Y, np.empty_like(self.Y)])
            self.U = np.concatenate([self.U, np.empty_like(self.U)])
        self.Y[t - 1], self.U[t - 1] = y, u
        self.x = self.A @ x + self.B @ u
        if self.noise is not None:
            w = self.noise.sample(t)
            self.sink.disturbance(t, w)
            self.x += w
        self.completed = t
        self.deadline = None
        if t >= self.stages:
            self.finish('completed' if not self.faults else 'completed_with_faults')

    # ------------------------------------------------------------------ missing controls
    def handle_missing(self, reason):
        """Stage t's time is up: a fault per missing player, then the ``on_timeout`` policy."""
        t = self.t
        for i, name in enumerate(self.names):
            if self.have[i]:
                continue
            fault = {'player': name, 'stage': t, 'reason': reason, 'policy': self.on_timeout}
            if self.on_timeout == 'abort':
                self.faults.append(fault)
                self.sink.event('fault', **fault)
                rng = FaultRange(name, t, t, reason, 'abort')
                self.sink.log('error', fault_range_text(rng))
                self.finish('aborted')
                return
            if self.on_timeout == 'hold' and self.last_u[i] is not None:
                u = self.last_u[i]
            else:
                u = np.zeros(self.sizes[i])
            fault['applied'] = u.tolist()
            self.u[self.slices[i]] = u
            self.last_u[i] = u
            self.have[i] = True
            self.faults.append(fault)
            self.sink.event('fault', **fault)
            self._open_fault(i, fault)
        self.missing = 0
        self._complete()

    def _open_fault(self, i, fault):
        """Extend player i's fault range, or open one (logged at once, then once it closes)."""
        cur = self.open_faults.get(i)
        if cur is not None and cur.reason == fault['reason']:
            cur.last = fault['stage']
            return
        if cur is not None:
            self._close_fault(i)
        cur = FaultRange(
            fault['player'],
            fault['stage'],
            fault['stage'],
            fault['reason'],
            fault['policy'],
            tuple(fault['applied']),
        )
        self.open_faults[i] = cur
        self.sink.log(
            'warn',
            fault_range_text(cur, hint=False)
            + f'; the stages {cur.player} misses from here are summarised in one line',
        )

    def _close_fault(self, i):
        """Log player i's fault range in one line (it answered again, or the run ended)."""
        rng = self.open_faults.pop(i)
        if rng.count > 1:
            self.sink.log('warn', fault_range_text(rng))

    def supervise(self):
        """Check the deadlines (call it often): the recorder's hold, then the lockstep timeout."""
        now = self.clock()
        if self.held is not None and self.running and now - self.held_since > self.timeout_s:
            lag = self.held - self.recorded
            self.sink.log(
                'warn',
                f'the recorder is {lag} stages behind after {self.timeout_s:g} s '
                f'of waiting at stage {self.held}: going on without waiting for it '
                '(it may miss stages); raise timeout_s, or check the recorder\'s CPU',
            )
            self.sink.event(
                'recorder_behind', stage=self.held, recorded=self.recorded, waited_s=self.timeout_s
            )
            self.flow = False
            self._release_held()
        if (
            self.running
            and self.rate_hz == 0
            and self.deadline is not None
            and now > self.deadline
        ):
            self.handle_missing('timeout')
            if self.running:
                self.begin(self.t + 1)

    def tick(self):
        """
        Paced mode, a tick: publish x_{t+1} now if stage t is complete.

        Returns
        -------
        bool
            True if stage t is still incomplete: the node gives it half a
            period more (then :meth:`grace`).

        """
        if not self.running:
            return False
        if self.completed >= self.t:
            self.begin(self.t + 1)
            return False
        self.tick_due = True
        return True

    def grace(self):
        """Paced mode: stage t is still incomplete half a period after its tick: it is late."""
        if not (self.running and self.tick_due):
            return
        self.tick_due = False
        self.handle_missing('late')
        if self.running:
            self.begin(self.t + 1)

    # ------------------------------------------------------------------ the recorder window
    def recorder_progress(self, stage, faults=None):
        """
        Return the recorder reports y_stage written (and ``faults`` fault events, if it says).

        A held x_t goes out once it is within window/2 stages, and within
        FAULT_WINDOW/2 fault events, of what the recorder has written.
        """
        self.recorded = max(self.recorded, stage)
        if faults is not None:
            self.recorded_faults = max(self.recorded_faults or 0, faults)
        if (
            self.held is not None
            and self.running
            and self.held - self.recorded <= self.window // 2
            and self._faults_ahead() <= FAULT_WINDOW // 2
        ):
            self._release_held()

    def _faults_ahead(self):
        """Fault events published that the recorder has not reported written (0: not known)."""
        return 0 if self.recorded_faults is None else len(self.faults) - self.recorded_faults

    def _release_held(self):
        t, self.held = self.held, None
        self.held_s += self.clock() - self.held_since
        self.begin(t)

    # ------------------------------------------------------------------ the end
    def finish(self, outcome):
        """End the run with ``outcome`` (once); open fault ranges are logged."""
        if self.outcome is not None:
            return
        self.outcome = outcome
        self.running = False
        self.t_end = self.clock()
        for i in list(self.open_faults):
            self._close_fault(i)
        self.sink.ended(outcome)

    def interrupt(self):
        """End the run as ``interrupted`` (a signal came first); the sink is not told."""
        if self.outcome is None:
            self.outcome = 'interrupted'
            self.t_end = self.clock()

    def expectations(self):
        """Return the last stage each topic carries, for the recorder to know it has everything."""
        out = {}
        if self.last_state:
            out[wire.STATE_TOPIC] = self.last_state
        if self.completed:
            out[wire.OUTPUT_TOPIC] = self.completed
        for name, k in zip(self.names, self.last_accepted):
            if k:
                out[wire.control_topic(name)] = k
        if self.noise is not None and self.completed:
            out[wire.DISTURBANCE_TOPIC] = self.completed
        return out

    def costs(self):
        """Return every player's discounted cost over the stages played."""
        S = self.completed
        if not S:
            return np.zeros(self.N)
        disc = self.game.delta[None, :] ** np.arange(S)[:, None]
        return (disc * output_stage_costs(self.game, self.Y[:S], self.U[:S], 1)).sum(axis=0)

    @property
    def elapsed_s(self):
        """Return the seconds from stage 1 to the end (or to now)."""
        if not self.t_start:
            return 0.0
        return (self.t_end or self.clock()) - self.t_start

    @property
    def stages_per_second(self):
        """Return the stages played per second."""
        elapsed = self.elapsed_s
        return self.completed / elapsed if elapsed > 0 and self.completed else 0.0


class Drain:
    """
    The plant's leaving order after ``done``.

    A reliable sample dies with its writer, so the plant stays until the
    recorder has closed the bag (at most ``drain_timeout_s``) and then until
    nobody else reads the state (at most ``players_s`` more).

    Parameters
    ----------
    wait_for_recorder : bool
    drain_timeout_s : float
    clock : callable, optional
    players_s : float, optional

    """

    def __init__(self, wait_for_recorder, drain_timeout_s, clock=time.monotonic, players_s=1.0):
        self.wait_for_recorder = wait_for_recorder
        self.clock = clock
        self.players_s = players_s
        self.deadline = clock() + (drain_timeout_s if wait_for_recorder else 0.0)
        self.players_deadline = None

    def done(self, recorder_closed, readers):
        """
        Return True once the plant may leave.

        Parameters
        ----------
        recorder_closed : bool
            The run's recorder said ``closed``.
        readers : callable
            Returns the number of other readers of the state.

        """
        now = self.clock()
        if self.wait_for_recorder and not recorder_closed and now < self.deadline:
            return False
        if self.players_deadline is None:
            self.players_deadline = now + self.players_s
        return not (now < self.players_deadline and readers())
