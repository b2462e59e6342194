"""
The live view without ROS: addresses, the derived channels, the served messages, bad input.

The ROS runs (a Foxglove client against ``lqgame run --foxglove``, ``lqgame watch``, ``lqgame
replay --foxglove``) are in tests/test_live_ros.py.
"""

import json
import os
import socket
import struct
import subprocess
import sys

import numpy as np
import pytest

from runtime_helpers import PAPER, rel_close, ROOT

from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.core.errors import InputError
from lqgame_ros.gamefile import dumps_game, load_game
from lqgame_ros.live import address
from lqgame_ros.live.channels import COST_TOPIC, EVENTS_TOPIC, CostTracker, StageClock
from lqgame_ros.live.view import RunView
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.auth import new_key
from lqgame_ros.protocol.codec import VectorCodec, labels
from lqgame_ros.protocol.events import event_text, game_digest

LAYOUT = ROOT / 'config' / 'lqgame_live.foxglove.json'
HORIZONS = {'p1': 3, 'p2': 8}


def cli(*args, env=None):
    return subprocess.run(
        [sys.executable, '-m', 'lqgame_ros.cli', *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        cwd=ROOT,
    )


@pytest.fixture
def busy_port():
    """Return a port this host listens on (in use)."""
    sock = socket.socket()
    sock.bind(('127.0.0.1', 0))
    sock.listen()
    yield sock.getsockname()[1]
    sock.close()


# ------------------------------------------------------------------------------- addresses


@pytest.mark.parametrize(
    'text,expected',
    [
        ('8765', ('127.0.0.1', 8765)),
        ('0.0.0.0:9000', ('0.0.0.0', 9000)),
        ('[::1]:8765', ('::1', 8765)),
        ('localhost:1', ('localhost', 1)),
    ],
)
def test_addresses_are_read_with_the_loopback_as_default_host(text, expected):
    assert address.parse_address(text) == expected


@pytest.mark.parametrize(
    'text,fact',
    [
        ('8765x', 'not a number'),
        ('70000', '1..65535'),
        ('0', '1..65535'),
        (':80', 'empty host'),
        ('::1:80', 'brackets'),
        ('[::1]80', '[HOST:]PORT'),
    ],
)
def test_bad_addresses_are_refused_naming_the_option(text, fact):
    with pytest.raises(InputError) as err:
        address.parse_address(text)
    assert fact in str(err.value) and str(err.value).startswith('--foxglove: ')
    assert 'e.g. --foxglove 127.0.0.1:8765' in str(err.value)


def test_a_port_in_use_and_an_address_of_another_host_are_refused(busy_port):
    with pytest.raises(InputError, match=f'port {busy_port} on 127.0.0.1 is in use'):
        address.check_address('127.0.0.1', busy_port)
    with pytest.raises(InputError, match='192.0.2.1 is not an address of this host'):
        address.check_address('192.0.2.1', 8765)  # TEST-NET-1: never this host's
    address.check_address('127.0.0.1', _free_port())  # a free one is taken


def test_only_the_loopback_serves_without_a_warning():
    assert address.is_loopback('127.0.0.1') and address.is_loopback('::1')
    assert address.is_loopback('localhost') and not address.is_loopback('0.0.0.0')
    text = address.exposure_warning('0.0.0.0', 8765)
    assert 'no authentication' in text and 'ssh -L 8765:127.0.0.1:8765' in text


def _free_port():
    sock = socket.socket()
    sock.bind(('127.0.0.1', 0))
    port = sock.getsockname()[1]
    sock.close()
    return port


# ------------------------------------------------------------------------------- bad input, CLI


def _one_line_exit_2(res, *words):
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert 'Traceback' not in res.stderr
    for word in words:
        assert word in lines[0]
    return lines[0]


def test_run_with_a_port_in_use_exits_2_before_anything_starts(busy_port):
    line = _one_line_exit_2(
        cli('run', PAPER, '--stages', 5, '--foxglove', f'127.0.0.1:{busy_port}'),
        '--foxglove',
        'in use',
        'choose another port',
    )
    assert line.startswith('lqgame run: error: --foxglove:')


def test_run_with_an_address_of_another_host_exits_2():
    _one_line_exit_2(
        cli('run', PAPER, '--stages', 5, '--foxglove', '192.0.2.1:8765'),
        '--foxglove',
        'not an address of this host',
    )


def test_watch_with_a_port_in_use_or_a_bad_address_exits_2(busy_port):
    _one_line_exit_2(cli('watch', '--foxglove', busy_port), '--foxglove', 'in use')
    _one_line_exit_2(cli('watch', '--foxglove', 'no-such-host.invalid:8765'), 'not a host name')


@pytest.fixture
def no_sdk(tmp_path):
    """Return an environment whose ``import foxglove`` fails, as where the SDK is not installed."""
    fake = tmp_path / 'hide' / 'foxglove'
    fake.mkdir(parents=True)
    (fake / '__init__.py').write_text("raise ImportError(\"No module named 'foxglove'\")\n")
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(fake.parent), str(ROOT), env.get('PYTHONPATH', '')])
    return env


@pytest.mark.parametrize('argv', [('run', PAPER, '--stages', 5, '--foxglove', '8765'), ('watch',)])
def test_without_the_sdk_each_command_says_how_to_install_it(no_sdk, argv):
    _one_line_exit_2(cli(*argv, env=no_sdk), 'Foxglove SDK', 'pip install foxglove-sdk==0.30.3')


def test_the_sdk_version_is_the_pinned_one():
    pins = (ROOT / 'requirements.txt').read_text().splitlines()
    assert f'foxglove-sdk=={address.SDK_VERSION}' in pins


# ------------------------------------------------------------------------------- derived channels


@pytest.fixture(scope='module')
def game():
    return load_game(PAPER).with_horizons(HORIZONS)


def test_the_cost_channel_sums_like_a_simulation(game):
    """Fed a simulated run, the running costs are the simulation's (its own sum) at every stage."""
    S = 60
    tr = simulate(game, FiniteHorizonStrategy(game, HORIZONS), S)
    tracker = CostTracker(game, 'r1', game.x0, HORIZONS)
    out = []
    for t in range(1, S + 1):
        tracker.output(t, tr.y[t - 1])  # the output first: the stage waits for controls
        assert tracker.ready() == []
        tracker.control('p2', t, tr.u[t - 1][1:])
        tracker.control('p1', t, tr.u[t - 1][:1])
        out += tracker.ready()
    assert [m['stage'] for m in out] == list(range(1, S + 1))
    last = out[-1]['players']
    assert rel_close([last['p1']['cost'], last['p2']['cost']], tr.cost, 1e-12)
    # noise-free and played as announced: the reference is the run itself
    for m in out:
        for p in m['players'].values():
            assert p['reference_cost'] == pytest.approx(p['cost'], rel=1e-12)
    assert rel_close(tr.cost, [38.994292, 18.439274], 1e-6)  # README's 60-stage costs


def test_batched_costs_are_the_stage_by_stage_ones_with_a_time_varying_reference():
    """Stages costed together (one call) or one at a time, across the reference's chunks."""
    from runtime_helpers import THREE
    from lqgame_ros.core import output_stage_costs
    g = load_game(THREE)
    tr = simulate(g, FiniteHorizonStrategy(g), 150)
    one, many = CostTracker(g, 'r', g.x0), CostTracker(g, 'r', g.x0)
    by_one = []
    for t in range(1, 151):
        for tracker in (one, many):
            tracker.output(t, tr.y[t - 1] + 0.01)
            for i, name in enumerate(g.names):
                tracker.control(name, t, tr.u[t - 1][g.slices[i]])
        by_one += one.ready()
    by_many = many.ready()
    assert by_one == by_many and len(by_many) == 150
    want = output_stage_costs(g, tr.y + 0.01, tr.u, 1)
    got = np.array([[m['players'][n]['stage_cost'] for n in g.names] for m in by_many])
    ref = np.array([[m['players'][n]['reference_stage_cost'] for n in g.names] for m in by_many])
    assert rel_close(got, want, 1e-12)
    assert rel_close(ref, output_stage_costs(g, tr.y, tr.u, 1), 1e-12)  # the closed loop itself


def test_the_cost_messages_bytes_are_their_json_dumps():
    """ready_json writes the text json.dumps writes of ready's messages: nulls, odd names too."""
    from runtime_helpers import THREE
    g = load_game(THREE)
    tr = simulate(g, FiniteHorizonStrategy(g), 90)
    for reference in (True, False):
        a, b = CostTracker(g, 'run "1"', g.x0), CostTracker(g, 'run "1"', g.x0)
        if not reference:
            a.strategy = b.strategy = None  # no closed loop: its fields are null
        want, got = [], []
        for t in range(1, 91):
            y = tr.y[t - 1] * (1e200 if t == 40 else 1.0)  # stage 40's cost overflows: null
            for tracker in (a, b):
                tracker.output(t, y)
                for i, name in enumerate(g.names):
                    tracker.control(name, t, tr.u[t - 1][g.slices[i]])
            if t % 30 == 0:
                want += [json.dumps(m, separators=(',', ':'), allow_nan=False).encode()
                         for m in a.ready()]
                got += [data for _, data in b.ready_json()]
        assert got == want and len(got) == 90
        assert json.loads(got[39])['players'][g.names[0]]['stage_cost'] is None


def test_the_reference_opens_a_gap_when_a_player_deviates(game):
    S = 20
    tr = simulate(game, FiniteHorizonStrategy(game, HORIZONS), S)
    tracker = CostTracker(game, 'r1', game.x0, HORIZONS)
    tracker.output(1, tr.y[0] + 0.5)  # a plant hit by a disturbance at stage 1
    tracker.control('p1', 1, tr.u[0][:1])
    tracker.applied('p2', 1, [0.0])  # a fault: the plant applied zero for p2
    tracker.control('p2', 1, [9.0])  # p2's late control is not the one applied
    (m,) = tracker.ready()
    y, u = tr.y[0] + 0.5, np.array([tr.u[0][0], 0.0])
    e = y - game.references(1, 1)[0]
    want = 0.5 * (
        np.einsum('ip,ipq,iq->i', e, game.Q, e) + np.einsum('j,ijk,k->i', u, game.Rblk, u)
    )
    assert rel_close(
        [m['players']['p1']['stage_cost'], m['players']['p2']['stage_cost']], want, 1e-12
    )
    assert m['players']['p1']['reference_stage_cost'] != pytest.approx(
        m['players']['p1']['stage_cost']
    )


def test_an_incomplete_stage_is_given_up_after_the_window(game):
    tracker = CostTracker(game, 'r1', game.x0, HORIZONS, window=4)
    for t in range(2, 8):  # stage 1 never completes (p2's control lost)
        tracker.output(t, np.zeros(game.p))
        tracker.control('p1', t, [0.0])
        tracker.control('p2', t, [0.0])
    tracker.output(1, np.zeros(game.p))
    tracker.control('p1', 1, [0.0])
    stages = [m['stage'] for m in tracker.ready()]
    assert tracker.skipped == [1] and stages == list(range(2, 8))


def test_stage_times_follow_the_rate_and_lockstep_the_receive_time():
    clock = StageClock()
    clock.start(20.0)
    t0 = 1_000_000_000_000
    assert clock.time(1, t0) == t0
    assert clock.time(5, t0 + 123) == t0 + 4 * 50_000_000  # (5 - 1) / 20 s after stage 1
    clock.start(0.0)
    assert clock.time(7, 42) == 42


# ------------------------------------------------------------------------------- the view


class FakeServer:
    """What a RunView logs: (topic, payload, log time)."""

    def __init__(self):
        self.logged, self.channels = [], {}

    def ros_channel(self, topic, msgtype):
        self.channels[topic] = msgtype

    def log(self, topic, data, log_time_ns=None):
        assert topic in self.channels
        self.logged.append((topic, bytes(data), log_time_ns))

    def log_json(self, topic, obj, log_time_ns=None):
        text = obj if isinstance(obj, bytes) else json.dumps(obj)  # the cost: its JSON bytes
        self.logged.append((topic, json.loads(text), log_time_ns))

    def of(self, topic):
        return [payload for t, payload, _ in self.logged if t == topic]


def string_cdr(text):
    raw = text.encode('utf-8') + b'\0'
    return b'\x00\x01\x00\x00' + struct.pack('<I', len(raw)) + raw


def _run_messages(game, run, key, S=5):
    """
    Return the messages of an S-stage run of ``game``.

    The plant's and the players' encodings.
    """
    text = dumps_game(game)

    def status(kind, **fields):
        return string_cdr(event_text(kind, run, wire.STATUS_TOPIC, key, **fields))

    msgs = [
        (
            wire.STATUS_TOPIC,
            status('waiting', players=list(game.names), stages=S, game_sha256=game_digest(text)),
        ),
        (wire.GAME_TOPIC, string_cdr(text)),
        (
            wire.STATUS_TOPIC,
            status('start', stages=S, horizons=HORIZONS, x0=list(game.x0), rate_hz=0.0),
        ),
    ]
    tr = simulate(game, FiniteHorizonStrategy(game, HORIZONS), S)
    st = VectorCodec(wire.STATE_TOPIC, 'plant', run, labels('state', game.n), key)
    out = VectorCodec(wire.OUTPUT_TOPIC, 'plant', run, labels('output', game.p), key)
    ctl = [
        (
            wire.control_topic(n),
            VectorCodec(wire.control_topic(n), n, run, labels('control', 1, n), key),
        )
        for n in game.names
    ]
    for t in range(1, S + 1):
        msgs.append((wire.STATE_TOPIC, bytes(st.encode(t, tr.x[t - 1]))))
        msgs += [
            (topic, bytes(c.encode(t, tr.u[t - 1][i:i + 1]))) for i, (topic, c) in enumerate(ctl)
        ]
        msgs.append((wire.OUTPUT_TOPIC, bytes(out.encode(t, tr.y[t - 1]))))
    msgs.append(
        (
            wire.STATUS_TOPIC,
            status(
                'done',
                outcome='completed',
                stages=S,
                expect={wire.STATE_TOPIC: S, wire.OUTPUT_TOPIC: S},
            ),
        )
    )
    return msgs, tr


def test_the_view_serves_the_bytes_as_they_came_and_one_cost_per_stage(game):
    server = FakeServer()
    view = RunView(server)
    msgs, tr = _run_messages(game, 'r1', None)
    for topic, data in msgs:
        view.take(topic, data, 0)
    view.flush()
    for topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC, '/lqgame/control/p1', '/lqgame/control/p2'):
        assert server.of(topic) == [d for t, d in msgs if t == topic]  # unchanged, in order, once
    costs = server.of(COST_TOPIC)
    assert [c['stage'] for c in costs] == [1, 2, 3, 4, 5]
    assert rel_close([costs[-1]['players'][n]['cost'] for n in game.names], tr.cost, 1e-12)
    events = [e['event'] for e in server.of(EVENTS_TOPIC)]
    assert events == ['waiting', 'start', 'done'] and view.everything_seen()


def test_an_authenticated_view_serves_only_what_the_key_signs(game):
    key, other = new_key(), new_key()
    server = FakeServer()
    view = RunView(server, key=key)
    good, _ = _run_messages(game, 'r1', key)
    forged, _ = _run_messages(game, 'r1', other)  # the same run, signed with another key
    for (topic, data), (_, bad) in zip(good, forged):
        view.take(topic, bad, 0)
        view.take(topic, data, 0)
    served = {d for _, d, _ in server.logged if isinstance(d, bytes)}
    # (the game itself is not signed: the signed 'waiting' event names its digest)
    assert served and not served & {d for t, d in forged if t != wire.GAME_TOPIC}
    assert server.of(wire.STATE_TOPIC) == [d for t, d in good if t == wire.STATE_TOPIC]
    assert view.rejections.of(wire.STATE_TOPIC) == {'auth': 5}
    assert view.rejections.of(wire.STATUS_TOPIC) == {'auth': 3}
    refused = [e for e in server.of(EVENTS_TOPIC) if e['event'] == 'refused']
    assert refused and 'auth' in refused[0]['message']


def test_another_runs_messages_are_not_served(game):
    server = FakeServer()
    view = RunView(server, run_id='r1')
    mine, _ = _run_messages(game, 'r1', None)
    theirs, _ = _run_messages(game, 'r2', None)
    for topic, data in theirs + mine:
        view.take(topic, data, 0)
    assert server.of(wire.STATE_TOPIC) == [d for t, d in mine if t == wire.STATE_TOPIC]
    assert view.run_id == 'r1' and view.rejections.of(wire.STATUS_TOPIC) == {'run': 3}


# ------------------------------------------------------------------------------- the layout


def test_the_layout_is_shipped_and_printed(capsys):
    from lqgame_ros.cli import main

    assert main(['watch', '--print-layout']) == 0
    assert capsys.readouterr().out.strip() == str(LAYOUT)
    setup = (ROOT / 'setup.py').read_text()
    assert "glob('config/*.json')" in setup  # installed to share/lqgame_ros/config


def layout_references(layout):
    """``{(panel, topic or message path)}`` of every panel of the layout that names a topic."""
    refs = set()
    for panel, cfg in layout['configById'].items():
        for p in cfg.get('paths', ()):
            refs.add((panel, p['value']))
        for key in ('topicPath', 'topicToRender'):
            if cfg.get(key):
                refs.add((panel, cfg[key]))
    return refs


def test_the_layout_names_plots_of_state_controls_costs_an_events_log_and_raw_messages():
    layout = json.loads(LAYOUT.read_text())
    kinds = {panel.split('!')[0] for panel in layout['configById']}
    assert kinds == {'Plot', 'RosOut', 'RawMessages'}
    paths = {path for _, path in layout_references(layout)}
    assert {
        '/lqgame/state.position[0]',
        '/lqgame/control/p1.position[0]',
        '/lqgame/live/cost.players.p2.reference_cost',
        EVENTS_TOPIC,
    } <= paths

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node['first']) + leaves(node['second'])

    assert sorted(leaves(layout['layout'])) == sorted(layout['configById'])


def _after_a_first_run(game):
    """Return ``(server, view, first, second, its trajectory)``: a following view, r1 played."""
    server = FakeServer()
    view = RunView(server, follow=True)
    first, _ = _run_messages(game, 'r1', None)
    second, tr = _run_messages(game, 'r2', None)
    for topic, data in first:
        view.take(topic, data, 0)
    return server, view, first, second, tr


def test_a_following_view_serves_the_next_run_after_the_first(game):
    server, view, first, second, tr = _after_a_first_run(game)
    assert view.everything_seen()
    view.flush()
    view.next_run()
    for topic, data in second:
        view.take(topic, data, 0)
    view.flush()
    states = [d for t, d in first + second if t == wire.STATE_TOPIC]
    assert server.of(wire.STATE_TOPIC) == states and view.run_id == 'r2'
    costs = server.of(COST_TOPIC)
    assert [c['run_id'] for c in costs] == ['r1'] * 5 + ['r2'] * 5
    assert rel_close([costs[-1]['players'][n]['cost'] for n in game.names], tr.cost, 1e-12)


def test_a_following_view_keeps_the_next_runs_hellos_sent_before_its_plant_waits(game):
    """
    A next run's players say hello before its plant's ``waiting``: served, and counted, once bound.

    (The watcher reads a player's hello to know that its control reaches the watcher.)
    """
    server, view, _, second, _ = _after_a_first_run(game)
    view.next_run()
    hellos = [string_cdr(event_text('hello', 'r2', wire.HELLO_TOPIC, None, player=n,
                                    control_subscribers=3)) for n in game.names]
    for data in hellos:
        view.take(wire.HELLO_TOPIC, data, 0)
    assert view.rejections.total == 0 and view.run_id == 'r1'
    for topic, data in second:
        view.take(topic, data, 0)
    assert view.run_id == 'r2' and view.rejections.total == 0
    assert {n: h['control_subscribers'] for n, h in view.hellos.items()} == {
        n: 3 for n in game.names}
    assert server.of(wire.HELLO_TOPIC) == hellos


def test_a_game_that_comes_after_the_start_still_gives_the_cost_channel(game):
    """The game topic may match after the status topic: the cost channel starts with the game."""
    server = FakeServer()
    view = RunView(server)
    msgs, tr = _run_messages(game, 'r1', None)
    assert [t for t, _ in msgs[:3]] == [wire.STATUS_TOPIC, wire.GAME_TOPIC, wire.STATUS_TOPIC]
    for topic, data in [msgs[0], msgs[2], msgs[1]] + msgs[3:]:   # waiting, start, game
        view.take(topic, data, 0)
    view.flush()
    costs = server.of(COST_TOPIC)
    assert [c['stage'] for c in costs] == [1, 2, 3, 4, 5]
    assert rel_close([costs[-1]['players'][n]['cost'] for n in game.names], tr.cost, 1e-12)


@pytest.mark.parametrize('asked,counts,uncounted', [
    (2, {'p1': 3, 'p2': 3}, []),            # both hellos count one reader more: the watcher
    (2, {'p1': 2, 'p2': 3}, ['p1']),
    (2, {'p2': 3}, ['p1']),                 # no hello yet
    (1, {'p1': 2, 'p2': 2}, []),            # no recorder: the plant and the watcher
    (None, {'p1': 1}, []),                  # a plant that does not say: nothing to wait for
])
def test_the_players_whose_hello_does_not_count_the_watcher(game, asked, counts, uncounted):
    view = RunView(FakeServer())
    _, gmsg = _run_messages(game, 'r1', None)[0][:2]
    event = {'players': list(game.names), 'stages': 5, 'game_sha256': game_digest(
        dumps_game(game))}
    if asked is not None:
        event['control_subscribers'] = asked
    view.take(wire.STATUS_TOPIC, string_cdr(event_text('waiting', 'r1', wire.STATUS_TOPIC,
                                                       None, **event)), 0)
    view.take(*gmsg, 0)
    for name, k in counts.items():
        view.take(wire.HELLO_TOPIC, string_cdr(event_text(
            'hello', 'r1', wire.HELLO_TOPIC, None, player=name, control_subscribers=k)), 0)
    assert view.players == list(game.names) and view.uncounted() == uncounted


def test_a_view_that_does_not_follow_keeps_to_its_run(game):
    server = FakeServer()
    view = RunView(server)
    first, _ = _run_messages(game, 'r1', None)
    second, _ = _run_messages(game, 'r2', None)
    for topic, data in first + second:
        view.take(topic, data, 0)
    assert server.of(wire.STATE_TOPIC) == [d for t, d in first if t == wire.STATE_TOPIC]


def test_held_messages_reach_the_sdk_in_order_and_in_bursts_of_the_limit():
    """hold() keeps what is logged; release(limit) hands the oldest to the SDK, then all."""
    from lqgame_ros.live.server import LiveServer

    class Base:
        def __init__(self):
            self.logged = []

        def log(self, data, log_time):
            self.logged.append((data, log_time))

    class Channel:
        base = Base()

    server = LiveServer('127.0.0.1', 0)
    server.channels[wire.STATE_TOPIC] = Channel()
    sent = Channel.base.logged
    server.log(wire.STATE_TOPIC, b'a', 1)  # not held: at once
    assert sent == [(b'a', 1)]
    server.hold()
    for k in range(5):
        server.log(wire.STATE_TOPIC, bytes([k]), 10 + k)
    server.log_json(wire.STATE_TOPIC, {'k': 1}, 20)
    assert len(sent) == 1 and server.held == 6
    assert server.release(4) == 2 and [t for _, t in sent] == [1, 10, 11, 12, 13]
    server.hold()  # the next tick: still holding what is left, and more
    server.log(wire.STATE_TOPIC, b'z', 30)
    assert server.release() == 0 and server.held == 0
    assert [t for _, t in sent] == [1, 10, 11, 12, 13, 14, 20, 30]
    assert sent[-2][0] == b'{"k":1}'
    server.log(wire.STATE_TOPIC, b'b', 40)  # released: at once again
    assert sent[-1] == (b'b', 40)


def test_a_topics_messages_served_together_are_served_as_one_by_one(game):
    """take_many (the watcher's tick) logs what take logs: bytes, times, costs, refusals."""
    msgs, _ = _run_messages(game, 'r1', None, S=12)
    bad = VectorCodec(wire.STATE_TOPIC, 'plant', 'r1', labels('state', game.n + 1))
    other = VectorCodec(wire.OUTPUT_TOPIC, 'plant', 'r0', labels('output', game.p))
    msgs.insert(-4, (wire.STATE_TOPIC, bad.encode(13, np.zeros(game.n + 1))))  # refused
    msgs.insert(-4, (wire.OUTPUT_TOPIC, other.encode(3, np.zeros(game.p))))  # another run's
    msgs.insert(-4, (wire.STATE_TOPIC, b'\x00\x01\x00\x00'))  # malformed
    one, many = FakeServer(), FakeServer()
    views = RunView(one), RunView(many)
    now = 1_000_000
    for k in range(0, len(msgs), 7):  # the watcher's ticks: JSON topics first, then streams
        if k == 7:
            for view in views:
                view.clock.start(10.0)  # from stage 2 on paced: each stage's time from its rate
        tick = msgs[k:k + 7]
        topics = sorted({t for t, _ in tick},
                        key=lambda t: (wire.is_vector_topic(t), t != wire.GAME_TOPIC))
        for topic in topics:
            items = [(d, now + j) for j, (t, d) in enumerate(tick) if t == topic]
            for data, when in items:
                views[0].take(topic, data, when)
            views[1].take_many(topic, items)
        for view in views:
            view.flush()
        now += 10_000
    assert one.logged == many.logged and len(one.of(COST_TOPIC)) == 12
    assert views[0].seen == views[1].seen == {t: 12 for t in views[0].streams}
    assert views[0].rejections.total == 3
    assert views[0].rejections.counts == views[1].rejections.counts
    times = [when for t, _, when in one.logged if t == wire.STATE_TOPIC]
    assert times[2] - times[1] == 100_000_000  # paced: 0.1 s a stage
