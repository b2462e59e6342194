"""The plant's stage loop, handshake rules and fault summaries, in-process (no ROS)."""

import math

import numpy as np
import pytest

from lqgame_ros.core import FiniteHorizonStrategy
from lqgame_ros.gamefile import load_game
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.faults import fault_lines, fault_ranges
from lqgame_ros.protocol.handshake import (
    read_failed,
    read_hello,
    requested_horizons,
    startup_missing,
    staying_node,
)
from lqgame_ros.protocol.lockstep import Drain, FAULT_WINDOW, Lockstep, Sink
from lqgame_ros.core.errors import InputError

GAME = load_game('config/paper_example.yaml')


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class Trace(Sink):
    def __init__(self):
        self.states, self.outputs, self.events, self.logs, self.outcome = [], [], [], [], None

    def state(self, t, x):
        self.states.append((t, np.array(x)))

    def output(self, t, y):
        self.outputs.append((t, np.array(y)))

    def event(self, kind, **fields):
        self.events.append((kind, fields))

    def log(self, level, text):
        self.logs.append((level, text))

    def ended(self, outcome):
        self.outcome = outcome


def make(stages=5, **kw):
    clock, sink = Clock(), Trace()
    ls = Lockstep(GAME, stages, sink, clock=clock, **kw)
    return ls, sink, clock


def strategy():
    return FiniteHorizonStrategy(GAME, {'p1': 3, 'p2': 8})


def answer(ls, players=(0, 1)):
    """Every player in ``players`` answers the state due with its strategy."""
    strat = strategy()
    t, x = ls.t, ls.x
    for i in players:
        pl = strat.player(i)
        ls.accept(i, t, pl.K @ x + pl.offset(t))


def test_lockstep_plays_the_closed_loop_of_the_players_controls():
    ls, sink, _ = make(stages=6)
    ls.start()
    while ls.running:
        answer(ls)
    assert sink.outcome == 'completed' and ls.completed == 6
    x = np.array(GAME.require_x0(), dtype=float)
    strat = strategy()
    for t in range(1, 7):
        u = np.concatenate([strat.player(i).K @ x + strat.player(i).offset(t) for i in range(2)])
        assert np.allclose(sink.states[t - 1][1], x, rtol=1e-12)
        assert np.allclose(sink.outputs[t - 1][1], GAME.C @ x + GAME.D @ u, rtol=1e-12)
        x = GAME.A @ x + GAME.B @ u
    assert np.allclose(ls.x, x, rtol=1e-12)
    assert [t for t, _ in sink.states] == [1, 2, 3, 4, 5, 6]
    assert ls.expectations() == {
        wire.STATE_TOPIC: 6,
        wire.OUTPUT_TOPIC: 6,
        wire.control_topic('p1'): 6,
        wire.control_topic('p2'): 6,
    }


def test_offer_refuses_another_stage_and_a_second_control():
    ls, _, _ = make()
    assert ls.offer(0, 1, np.zeros(1))[0] == 'early'  # not started
    ls.start()
    assert ls.offer(0, 2, np.zeros(1))[0] == 'early'
    assert ls.offer(0, 1, np.zeros(1)) is None
    assert ls.offer(0, 1, np.zeros(1))[0] == 'duplicate'
    assert not ls.due(0, 1) and ls.due(1, 1)
    answer(ls, (1,))
    assert ls.offer(0, 1, np.zeros(1))[0] == 'stale'  # stage 1 is played
    ls.finish('aborted')
    assert ls.offer(0, 2, np.zeros(1))[0] == 'stale'  # the run is over


def test_abort_policy_ends_the_run_at_the_first_missing_control():
    ls, sink, clock = make(timeout_s=2.0)
    ls.start()
    answer(ls, (0,))
    clock.now += 1.9
    ls.supervise()
    assert ls.running
    clock.now += 0.2
    ls.supervise()
    assert sink.outcome == 'aborted' and ls.completed == 0
    assert ls.faults == [{'player': 'p2', 'stage': 1, 'reason': 'timeout', 'policy': 'abort'}]
    assert [k for k, _ in sink.events] == ['fault']
    assert 'raise timeout_s, or set on_timeout:=hold|zero' in sink.logs[-1][1]


@pytest.mark.parametrize('policy', ['hold', 'zero'])
def test_hold_and_zero_substitute_and_summarise_the_range_in_one_line(policy):
    ls, sink, clock = make(stages=8, timeout_s=1.0, on_timeout=policy)
    ls.start()
    answer(ls)  # stage 1: both answer
    last_p2 = ls.last_u[1].copy()
    for _ in range(5):  # stages 2..6: p2 silent
        answer(ls, (0,))
        clock.now += 1.5
        ls.supervise()
    answer(ls)  # stage 7: p2 is back
    answer(ls)
    assert sink.outcome == 'completed_with_faults' and ls.completed == 8
    faults = [f for f in ls.faults]
    assert [f['stage'] for f in faults] == [2, 3, 4, 5, 6]
    want = last_p2 if policy == 'hold' else np.zeros(1)
    assert all(np.allclose(f['applied'], want) for f in faults)
    assert np.allclose(ls.U[1:6, 1], want[0])
    lines = [text for level, text in sink.logs if 'missed' in text]
    assert len(lines) == 2  # the first miss at once, the range when it answered again
    assert lines[1].startswith(f'p2 missed stages 2-6 (5 stages, timeout); {policy} applied [')
    assert "p2's own log says why" in lines[1] and 'on_timeout' not in lines[1]


def test_hold_without_any_control_yet_applies_zero():
    ls, sink, clock = make(stages=2, timeout_s=1.0, on_timeout='hold')
    ls.start()
    answer(ls, (0,))
    clock.now += 2
    ls.supervise()
    assert ls.faults[0]['applied'] == [0.0] and ls.completed == 1


def test_a_range_still_open_at_the_end_is_logged_once():
    ls, sink, clock = make(stages=40, timeout_s=1.0, on_timeout='zero')
    ls.start()
    answer(ls)
    while ls.running:
        answer(ls, (0,))
        clock.now += 2
        ls.supervise()
    lines = [text for _, text in sink.logs if 'missed' in text]
    assert len(lines) == 2 and lines[1].startswith('p2 missed stages 2-40 (39 stages')
    assert len(ls.faults) == 39


def test_paced_tick_and_grace():
    ls, sink, _ = make(stages=3, rate_hz=10.0, on_timeout='zero')
    ls.start()
    answer(ls)  # complete before the tick: the next state waits for the tick
    assert ls.t == 1 and ls.completed == 1
    assert ls.tick() is False and ls.t == 2
    answer(ls, (0,))
    assert ls.tick() is True and ls.tick_due  # incomplete at its tick: half a period more
    answer(ls, (1,))  # in time within the grace: the next stage at once
    assert ls.t == 3 and not ls.tick_due
    assert ls.tick() is False or ls.t == 3
    ls.tick_due = True
    ls.grace()  # nobody answered stage 3 by the grace: late, zero applied
    assert ls.faults[-1]['reason'] == 'late' and sink.outcome == 'completed_with_faults'


def test_recorder_window_holds_the_state_and_releases_it_at_half_the_window():
    ls, sink, clock = make(stages=200, window=32, timeout_s=5.0)
    ls.start()
    for _ in range(32):
        answer(ls)
    assert ls.completed == 32 and ls.held == 33 and ls.t == 32  # x_33 waits: 33 - 0 > 32
    assert len(sink.states) == 32
    ls.recorder_progress(16)  # 33 - 16 = 17 > 16: still held
    assert ls.held == 33
    clock.now += 1.0
    ls.recorder_progress(32)  # within window // 2
    assert ls.held is None and ls.t == 33 and ls.holds == 1 and ls.held_s == pytest.approx(1.0)


def test_fault_events_wait_for_the_recorder_that_counts_them():
    """
    p2 dead at every stage of a paced run, the recorder keeping up with outputs only.

    Once the recorder says how many fault events it has written, x_t waits while more
    than FAULT_WINDOW are not, and goes on within FAULT_WINDOW / 2: never more unwritten
    fault events than the status history keeps.
    """
    stages = 4 * FAULT_WINDOW
    ls, sink, clock = make(stages=stages, window=10 * stages, timeout_s=5.0, rate_hz=100.0,
                           on_timeout='hold')
    ls.start()
    ls.recorder_progress(0, faults=0)
    ahead = []
    while ls.running:
        if ls.held is not None:  # the recorder writes what it was sent, then reports
            assert len(ls.faults) - ls.recorded_faults == FAULT_WINDOW + 1
            ls.recorder_progress(ls.completed, faults=len(ls.faults) - FAULT_WINDOW // 2)
            assert ls.held is None
            continue
        answer(ls, (0,))
        ls.tick()
        ls.grace()  # p2 never answers: a fault every stage
        ls.recorder_progress(ls.completed)  # outputs keep up, the fault count does not move
        ahead.append(len(ls.faults) - ls.recorded_faults)
        if ls.held is None and ls.running:
            ls.tick()
    assert ls.completed == stages and ls.holds >= 3 and max(ahead) <= FAULT_WINDOW + 1
    assert max(ahead) < wire.STATUS_DEPTH


def test_a_recorder_that_does_not_count_faults_holds_by_stage_only():
    ls, sink, clock = make(stages=300, window=32, timeout_s=5.0, rate_hz=100.0,
                           on_timeout='hold')
    ls.start()
    while ls.running:
        answer(ls, (0,))
        ls.tick()
        ls.grace()
        ls.recorder_progress(ls.completed)  # no 'faults' in its progress
        if ls.running and ls.t == ls.completed:
            ls.tick()
    assert ls.completed == 300 and ls.holds == 0 and len(ls.faults) == 300


def test_recorder_behind_for_timeout_s_stops_the_flow_control():
    ls, sink, clock = make(stages=100, window=32, timeout_s=5.0)
    ls.start()
    for _ in range(32):
        answer(ls)
    clock.now += 5.5
    ls.supervise()
    assert ('recorder_behind', {'stage': 33, 'recorded': 0, 'waited_s': 5.0}) in sink.events
    assert not ls.flow and ls.t == 33
    while ls.running:
        answer(ls)
    assert ls.completed == 100 and sink.outcome == 'completed'


def test_drain_waits_for_the_recorder_then_for_the_readers():
    clock = Clock()
    drain = Drain(True, 10.0, clock)
    assert not drain.done(False, lambda: 2)
    assert not drain.done(True, lambda: 2)  # closed, but players still read the state
    assert drain.done(True, lambda: 0)
    drain = Drain(True, 10.0, clock)
    clock.now += 10.5  # no 'closed' in time: then at most 1 s for the readers
    assert not drain.done(False, lambda: 1)
    clock.now += 1.1
    assert drain.done(False, lambda: 1)
    assert Drain(False, 10.0, clock).done(False, lambda: 0)


def test_interrupt_keeps_the_outcome_and_tells_no_sink():
    ls, sink, _ = make()
    ls.start()
    ls.interrupt()
    assert ls.outcome == 'interrupted' and sink.outcome is None


# --------------------------------------------------------------------------- handshake rules


def test_read_hello_checks_run_name_form_and_requested_horizon():
    names = ('p1', 'p2')
    assert (
        read_hello({'player': 'p1', 'run_id': 'rb', 'horizon': 3}, 'ra', names).kind == 'other-run'
    )
    assert (
        read_hello({'player': 'p9', 'run_id': 'ra', 'horizon': 3}, 'ra', names).kind == 'stranger'
    )
    bad = read_hello({'player': 'p1', 'run_id': 'ra', 'horizon': 0}, 'ra', names)
    assert (bad.kind, bad.reason) == ('refused', 'malformed')
    ok = read_hello({'player': 'p2', 'run_id': 'ra', 'horizon': 'inf'}, 'ra', names, {'p1': 3})
    assert ok == ('ok', 'p2', math.inf, '', '')
    other = read_hello({'player': 'p2', 'run_id': 'ra', 'horizon': 7}, 'ra', names, {'p2': 8})
    assert (other.kind, other.reason) == ('refused', 'horizon')
    assert (
        other.detail == 'p2 announced horizon 7, the run asked for 8; start it with -p horizon:=8'
    )


def test_a_hello_names_a_staying_node_only_with_stays_true_and_a_node_name():
    hello = {'player': 'p1', 'run_id': 'ra', 'horizon': 3, 'node': 'lqgame_player_p1'}
    assert staying_node(hello) is None  # a player that leaves on 'done': waited for
    assert staying_node({**hello, 'stays': True}) == 'lqgame_player_p1'
    for bad in ({'stays': 'true'}, {'stays': 1}, {'stays': True, 'node': 7},
                {'stays': True, 'node': ''}, {'stays': True, 'node': 'x' * 300}):
        assert staying_node({**hello, **bad}) is None, bad
    assert staying_node({'player': 'p1', 'stays': True}) is None


def test_requested_horizons_parameter():
    assert requested_horizons('', ('p1', 'p2')) == {}
    assert requested_horizons('p2=8', ('p1', 'p2')) == {'p2': 8}
    assert requested_horizons(['p1=inf', 'p2=3'], ('p1', 'p2')) == {'p1': math.inf, 'p2': 3}
    with pytest.raises(InputError, match="^horizons: 'p3' is not a player of the game; the game"):
        requested_horizons('p3=2', ('p1', 'p2'))
    with pytest.raises(InputError, match=r'^horizons\[p2\]: '):
        requested_horizons('p2=0', ('p1', 'p2'))


def test_read_failed_takes_this_run_or_a_node_it_waits_for():
    names = ('p1', 'p2')
    rec = {'node': 'lqgame_recorder', 'role': 'recorder', 'reason': 'parameter', 'detail': 'x'}
    assert read_failed(rec, 'ra', names, True) == rec
    assert read_failed(rec, 'ra', names, False) is None
    assert read_failed(dict(rec, run_id='rb'), 'ra', names, True) is None
    assert read_failed(dict(rec, run_id='ra'), 'ra', names, False) is not None
    pl = {'node': 'x', 'role': 'player', 'player': 'p3', 'reason': 'mismatch', 'detail': 'd'}
    assert read_failed(pl, 'ra', names, False) is None
    assert read_failed(dict(pl, player='p2'), 'ra', names, False) is not None


def test_startup_missing_names_the_recorder_before_the_players_waiting_for_it():
    counts = {'state': 2, 'output': 0, 'status': 0, 'disturbance': None}
    out = startup_missing(
        ('p1', 'p2'),
        {},
        recorder_ready=False,
        wait_for_recorder=True,
        players_up=('p1', 'p2'),
        counts=counts,
    )
    assert out[0] == 'recorder ready (p1, p2 up and waiting for it before their hello)'
    assert not any(m.startswith('hello from') for m in out)
    out = startup_missing(
        ('p1', 'p2'), {'p1': 3}, recorder_ready=True, wait_for_recorder=False, counts={'state': 2}
    )
    assert out == ['hello from p2']
    assert (
        startup_missing(
            ('p1',), {'p1': 3}, recorder_ready=True, wait_for_recorder=False, counts={'state': 1}
        )
        == []
    )


# --------------------------------------------------------------------------- fault summaries


def test_fault_ranges_group_consecutive_stages_per_player():
    faults = [{'player': None, 'stage': 0, 'reason': 'startup'}]
    faults += [
        {'player': 'p2', 'stage': t, 'reason': 'timeout', 'policy': 'hold', 'applied': [-1.08]}
        for t in range(24, 101)
    ]
    faults += [
        {'player': 'p1', 'stage': 30, 'reason': 'timeout', 'policy': 'hold', 'applied': [0.5]},
        {'player': 'p1', 'stage': 32, 'reason': 'timeout', 'policy': 'hold', 'applied': [0.5]},
    ]
    ranges = fault_ranges(faults)
    assert [(r.player, r.first, r.last) for r in ranges] == [
        ('p2', 24, 100),
        ('p1', 30, 30),
        ('p1', 32, 32),
    ]
    lines = fault_lines(faults, causes={'p2': 'its process exited with -9'})
    assert lines[0].startswith(
        'p2 missed stages 24-100 (77 stages, timeout; its process exited '
        'with -9); hold applied [-1.08]; '
    )
    assert lines[1].startswith('p1 missed stage 30 (timeout); hold applied [0.5]')
    abort = fault_lines([{'player': 'p1', 'stage': 3, 'reason': 'late', 'policy': 'abort'}])
    assert abort == [
        'p1 missed stage 3 (late); aborted; raise timeout_s, or set '
        'on_timeout:=hold|zero to play on without it'
    ]


# --------------------------------------------------------------------------- velocity and effort

def _with_velocity(data, values):
    """
    Return the CDR of a codec's JointState.

    Empty velocity and effort; with ``velocity`` values.
    """
    import struct
    head, body = bytes(data[:4]), bytes(data[4:])
    off = len(body) - 8  # the velocity and effort counts, both 0
    out = bytearray(body[:off]) + struct.pack('<I', len(values))
    if values:
        out += b'\0' * ((-len(out)) % 8) + struct.pack(f'<{len(values)}d', *values)
    out += b'\0' * ((-len(out)) % 4) + struct.pack('<I', 0)
    return head + bytes(out)


def test_a_vector_with_velocity_or_effort_values_is_refused_as_size():
    from lqgame_ros.protocol.checks import Stream, check_vector
    from lqgame_ros.protocol.codec import VectorCodec
    stream = Stream(wire.STATE_TOPIC, 'plant', 'r1', ('x1', 'x2'), 10)
    data = VectorCodec(stream.topic, 'plant', 'r1', stream.labels).encode(3, [1.0, 2.0])
    assert wire.decode_vector(data).extra == (0, 0)
    assert wire.decode_vector(_with_velocity(data, [])).extra == (0, 0)
    v = wire.decode_vector(_with_velocity(data, [0.5, 0.25]))
    assert v.extra == (2, 0) and v.position == (1.0, 2.0) and v.stage == 3
    why = check_vector(stream, v.stage, v.nanosec, v.frame, v.names, v.position, v.extra)
    assert why == ('size', '2 velocity and 0 effort values, expected none (velocity and effort '
                           'are empty)')
    with pytest.raises(ValueError):
        wire.decode_vector(data[:-4])  # no effort count: truncated
