"""
The protocol layer in-process, without ROS.

Keys and MACs, the vector check, rejection counting, JSON messages, run binding, and the stage
selection evaluate and the plots share.

Recordings here are written with the project's BagWriter from CDR bytes made by the codec and read
back through ``lqgame evaluate`` and ``lqgame plot run``.
"""

import json
import math
import os
import stat

import numpy as np
import pytest

from lqgame_ros.bag import BagWriter
from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.gamefile import dumps_game, load_game
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.auth import (KeyFileError, read_key_file, sign_json, split_json_mac,
                                      vector_mac,
                                      verify_json, write_key_file)
from lqgame_ros.protocol.checks import REASONS, Rejections, Stream, StreamBytes, check_vector
from lqgame_ros.protocol.codec import VectorCodec, frame_id, labels, parse_frame
from lqgame_ros.protocol.events import (
    Refused,
    RunBinding,
    event_text,
    game_digest,
    json_text,
    read_json,
)

PAPER = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config',
                     'paper_example.yaml')

KEY = bytes(range(32))


# --------------------------------------------------------------------------- keys and MACs

def test_key_file_round_trip_and_mode(tmp_path):
    path = tmp_path / 'key.hex'
    key = write_key_file(path)
    assert len(key) == 32 and stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert read_key_file(path) == key
    with pytest.raises(FileExistsError):
        write_key_file(path)  # never overwrites a key


@pytest.mark.parametrize('content, mode, fragment', [
    (None, 0o600, 'no such file'),
    ('ab' * 32 + '\n', 0o644, 'chmod 600'),
    ('not a key\n', 0o600, '64 hex digits'),
    ('ab' * 31 + '\n', 0o600, '64 hex digits'),
])
def test_bad_key_files_are_refused_with_the_fix(tmp_path, content, mode, fragment):
    path = tmp_path / 'key.hex'
    if content is not None:
        path.write_text(content)
        os.chmod(path, mode)
    with pytest.raises(KeyFileError) as err:
        read_key_file(path, '--key-file')
    text = str(err.value)
    assert text.startswith('--key-file: ') and fragment in text and '\n' not in text


def test_vector_mac_covers_topic_run_sender_stage_and_values():
    base = ('/lqgame/state', 'r1', 'plant', 3, [1.0, -2.5])
    mac = vector_mac(KEY, *base)
    assert len(mac) == 64 and mac == vector_mac(KEY, *base)
    changes = [('/lqgame/output', 'r1', 'plant', 3, [1.0, -2.5]),
               ('/lqgame/state', 'r2', 'plant', 3, [1.0, -2.5]),
               ('/lqgame/state', 'r1', 'p1', 3, [1.0, -2.5]),
               ('/lqgame/state', 'r1', 'plant', 4, [1.0, -2.5]),
               ('/lqgame/state', 'r1', 'plant', 3, [1.0, -2.5000000000000004]),
               ('/lqgame/state', 'r1', 'plant', 3, [1.0])]
    assert len({vector_mac(KEY, *c) for c in changes} | {mac}) == len(changes) + 1
    assert vector_mac(bytes(32), *base) != mac


def test_signed_json_verifies_only_untouched_for_its_topic():
    text = json_text({'event': 'done', 'run_id': 'r1', 'costs': {'p1': 1.5}}, wire.STATUS_TOPIC,
                     KEY)
    assert json.loads(text)['mac'] and verify_json(text, wire.STATUS_TOPIC, KEY)
    assert not verify_json(text, wire.HELLO_TOPIC,
                           KEY) and not verify_json(text, wire.STATUS_TOPIC, bytes(32))
    assert not verify_json(text.replace('1.5', '2.5'), wire.STATUS_TOPIC, KEY)
    body, mac = split_json_mac(text)
    assert json.loads(body) == {'event': 'done', 'run_id': 'r1',
                                'costs': {'p1': 1.5}} and len(mac) == 64
    assert sign_json(body, wire.STATUS_TOPIC, KEY) == text


# --------------------------------------------------------------------------- the vector check

STREAM = Stream(wire.STATE_TOPIC, 'plant', 'r1', ('x1', 'x2'), 10)


def _case(**change):
    v = dict(stage=3, nanosec=0, frame='plant@r1', names=['x1', 'x2'], position=[1.0, 2.0])
    v.update(change)
    return v


@pytest.mark.parametrize('change, reason', [
    ({}, None),
    ({'frame': 'plant'}, 'untagged'),
    ({'frame': 'plant@r2'}, 'run'),
    ({'frame': 'mallory@r1'}, 'sender'),
    ({'names': ['x1', 'x2', 'run_id=r1']}, 'names'),
    ({'names': ['a', 'b']}, 'names'),
    ({'nanosec': 1}, 'stage'),
    ({'stage': 0}, 'stage'),
    ({'stage': 11}, 'stage'),
    ({'position': [1.0]}, 'size'),
    ({'position': [1.0, math.nan]}, 'non-finite'),
    ({'position': [math.inf, 1.0]}, 'non-finite'),
])
def test_check_vector_names_the_first_failing_rule(change, reason):
    why = check_vector(STREAM, **_case(**change))
    assert (why and why[0]) == reason
    assert reason is None or reason in REASONS


def test_check_vector_with_a_key_needs_the_right_mac():
    signed = Stream(wire.STATE_TOPIC, 'plant', 'r1', ('x1', 'x2'), 10, KEY)
    good = frame_id('plant', 'r1', vector_mac(KEY, wire.STATE_TOPIC, 'r1', 'plant', 3, [1.0, 2.0]))
    assert check_vector(signed, **_case(frame=good)) is None
    assert check_vector(signed, **_case(frame='plant@r1'))[0] == 'auth'
    assert check_vector(signed, **_case(frame=good, position=[1.0, 2.5]))[0] == 'auth'
    # a replay under another stage
    assert check_vector(signed, **_case(frame=good, stage=4))[0] == 'auth'
    assert check_vector(signed, **_case(frame='plant@r1#' + 'f' * 64))[0] == 'auth'
    assert check_vector(signed, **_case(frame='plant@r1#zz'))[0] == 'auth'


def test_codec_messages_pass_the_check_signed_and_unsigned():
    for key in (None, KEY):
        stream = Stream(wire.STATE_TOPIC, 'plant', 'r1', ('x1', 'x2'), 10, key)
        data = VectorCodec(stream.topic, 'plant', 'r1', stream.labels, key).encode(3, [1.0, 2.0])
        v = wire.decode_vector(data)
        assert check_vector(stream, v.stage, v.nanosec, v.frame, v.names, v.position) is None
        assert parse_frame(v.frame).run_id == 'r1'


@pytest.mark.parametrize('key', [None, KEY])
@pytest.mark.parametrize('encoder', [('plant', 'r1', ('x1', 'x2'), 'same'),
                                     ('plant', 'r2', ('x1', 'x2'), 'same'),
                                     ('mallory', 'r1', ('x1', 'x2'), 'same'),
                                     ('plant', 'r1', ('a', 'b'), 'same'),
                                     ('plant', 'r1', ('x1',), 'same'),
                                     ('plant', 'r1', ('x1', 'x2'), 'none'),
                                     ('plant', 'r1', ('x1', 'x2'), 'other')])
def test_stream_bytes_accept_exactly_what_the_check_passes(key, encoder):
    """
    The recorder's, plant's and players' shortcut.

    a hit is a message check_vector passes, with its stage and values; and every good message in
    the encoding of the run's sender is a hit (a MAC in an unauthenticated run, which the check
    ignores, is not that encoding: it takes the full check).
    """
    sender, run, names, which = encoder
    stream = Stream(wire.STATE_TOPIC, 'plant', 'r1', ('x1', 'x2'), 10, key)
    fast = StreamBytes(stream)
    signing = {'same': key, 'none': None, 'other': bytes(32)}[which]
    codec = VectorCodec(wire.STATE_TOPIC, sender, run, names, signing)
    for t in (-1, 0, 1, 7, 10, 11):
        for values in ([1.0, 2.0][:len(names)], [math.nan, 2.0][:len(names)],
                       [1.0, math.inf][:len(names)]):
            data = codec.encode(t, values)
            v = wire.decode_vector(data)
            passes = check_vector(stream, v.stage, v.nanosec, v.frame, v.names, v.position) is None
            hit = fast.accept(data)
            assert passes or hit is None, (t, values)
            # the encoding of the run's own sender
            own = which == 'same' or key is None and which == 'none'
            assert hit is not None or not passes or not own, (t, values)
            if hit is not None:
                assert hit[0] == t and hit[1].tolist() == values
    late = bytearray(VectorCodec(wire.STATE_TOPIC, 'plant', 'r1', ('x1', 'x2'),
                                 key).encode(3, [1.0, 2.0]))
    late[8:12] = (5).to_bytes(4, 'little')  # header.stamp.nanosec
    assert fast.accept(bytes(late)) is None and check_vector(stream,
                                                             **_case(nanosec=5, frame='plant@r1'))


@pytest.mark.parametrize('per_kind', [True, False])
def test_rejections_count_everything_and_report_the_first_of_each_kind_then_once_a_period(
        per_kind):
    now = [0.0]
    rej = Rejections(period_s=5.0, per_kind=per_kind, clock=lambda: now[0])
    assert rej.add('p1', 'stage') == 1
    assert rej.add('p1', 'stage') is None and rej.add('p1', 'size') == 1 and rej.add('p2',
                                                                                     'stage') == 1
    now[0] = 4.9
    assert rej.add('p1', 'stage') is None
    now[0] = 5.0
    assert rej.add('p1', 'stage') == 4
    # one report a period for all kinds together, else each
    assert (rej.add('p1', 'size') == 2) is per_kind
    assert rej.of('p1') == {'stage': 4, 'size': 2} and rej.total == 7
    assert rej.text('p1') == 'size 2, stage 4' and rej.text() == 'size 2, stage 5' and rej.text(
        'p9') == 'none'


# --------------------------------------------------------------------------- JSON messages and
# binding

def test_read_json_refusals():
    text = event_text('waiting', 'r1', wire.STATUS_TOPIC, KEY, stages=5)
    assert read_json(text, wire.STATUS_TOPIC, KEY) == {'event': 'waiting', 'run_id': 'r1',
                                                       'stages': 5}
    for bad, key, reason in [('not json', None, 'malformed'), ('[1, 2]', None, 'malformed'),
                             (event_text('waiting', 'r1', wire.STATUS_TOPIC), KEY, 'auth'),
                             (text, bytes(32), 'auth'), ('{"run_id": "r1"}', None, 'malformed')]:
        with pytest.raises(Refused) as err:
            read_json(bad, wire.STATUS_TOPIC, key, require=('event',))
        assert err.value.reason == reason


def test_json_text_carries_inf_as_a_string():
    assert json.loads(
        json_text({'horizon': math.inf, 'x': np.array([1.0, 2.0])}, wire.HELLO_TOPIC)
    ) == {'horizon': 'inf', 'x': [1.0, 2.0]}


def test_run_binding():
    b = RunBinding()
    assert b.offer({'event': 'waiting', 'run_id': 'rA', 'stages': 5,
                    'game_sha256': 'abc'}) == 'bound'
    assert b.run_id == 'rA' and b.stages == 5 and b.game_sha256 == 'abc'
    assert b.offer({'event': 'waiting', 'run_id': 'rB'}).startswith('ignored')
    b.done = True
    # no re-binding asked for
    assert b.offer({'event': 'waiting', 'run_id': 'rB'}).startswith('ignored')
    b = RunBinding(rebind=True)
    b.offer({'event': 'waiting', 'run_id': 'rA'})
    assert b.offer({'event': 'waiting', 'run_id': 'rB'}).startswith('ignored: bound to run rA')
    b.done = True
    assert b.offer({'event': 'waiting',
                    'run_id': 'rB'}) == 'rebound' and b.run_id == 'rB' and not b.done
    w = RunBinding(wanted='rC')
    assert w.offer({'event': 'waiting', 'run_id': 'rB'}) == 'ignored: not run rC'
    assert w.offer({'event': 'start', 'run_id': 'rC'}) == 'bound' and w.event is None
    assert w.offer({'event': 'waiting', 'run_id': 'rC', 'stages': 3}) == 'same' and w.stages == 3
    assert RunBinding().offer({'event': 'waiting', 'run_id': 'r 1'}) == 'ignored: not a run id'


# --------------------------------------------------------------------------- recordings

def _write_run(path, game, stages, key=None, extra=(), strategy=None):
    """
    Return a recording of ``strategy``.

    default: the finite-horizon strategy at the game's horizons; as the nodes write it, plus
    ``extra`` (topic, bytes) messages after each stage's own.
    """
    run = 'rtest'
    strat = FiniteHorizonStrategy(game) if strategy is None else strategy
    tr = simulate(game, strat, stages)
    hz = dict(zip(game.names, game.horizons))
    text = dumps_game(game)
    codecs = {wire.STATE_TOPIC: VectorCodec(wire.STATE_TOPIC, 'plant', run,
                                            labels('state', game.n), key),
              wire.OUTPUT_TOPIC: VectorCodec(wire.OUTPUT_TOPIC, 'plant', run,
                                             labels('output', game.p), key)}
    for name, m in zip(game.names, game.m):
        codecs[wire.control_topic(name)] = VectorCodec(wire.control_topic(name), name, run,
                                                       labels('control', m, name),
                                                       key)
    clock = iter(range(1, 10 ** 9))
    with BagWriter(path) as w:
        for topic in (wire.GAME_TOPIC, wire.STATUS_TOPIC, wire.HELLO_TOPIC):
            w.add_topic(topic, wire.STRING, qos=wire.qos_for_topic(topic))
        for topic in codecs:
            w.add_topic(topic, wire.JOINT_STATE, qos=wire.qos_for_topic(topic))

        def string(topic, s):
            raw = s.encode() + b'\0'
            w.write(topic, b'\x00\x01\x00\x00' + len(raw).to_bytes(4, 'little') + raw, next(clock))

        string(wire.GAME_TOPIC, text)
        string(wire.STATUS_TOPIC, event_text('waiting', run, wire.STATUS_TOPIC, key,
                                             players=list(game.names),
                                             stages=stages, game_sha256=game_digest(text),
                                             authenticated=key is not None))
        for name in game.names:
            string(wire.HELLO_TOPIC, json_text({'player': name, 'run_id': run,
                                                'horizon': hz[name]},
                                               wire.HELLO_TOPIC, key))
        string(wire.STATUS_TOPIC,
               event_text('start', run, wire.STATUS_TOPIC, key, stages=stages, horizons=hz))
        for t in range(1, stages + 1):
            w.write(wire.STATE_TOPIC, codecs[wire.STATE_TOPIC].encode(t, tr.x[t - 1]), next(clock))
            for i, name in enumerate(game.names):
                topic = wire.control_topic(name)
                w.write(topic, codecs[topic].encode(t, tr.u[t - 1][game.slices[i]]), next(clock))
            w.write(wire.OUTPUT_TOPIC, codecs[wire.OUTPUT_TOPIC].encode(t, tr.y[t - 1]),
                    next(clock))
            for topic, make in extra:
                data = make(t, tr)
                if data is not None:
                    w.write(topic, data, next(clock))
        string(wire.STATUS_TOPIC, event_text('done', run, wire.STATUS_TOPIC, key,
                                             outcome='completed',
                                             stages=stages))
    return tr


def test_evaluate_and_plot_run_pick_the_same_stages_from_duplicated_copies(tmp_path):
    """
    Well-formed copies of the run's messages.

    a spoofer on the domain; come first at stages 2 and 4; the dynamics tell which copy the plant's
    run used: evaluate and plot run agree, and on the truth.
    """
    from lqgame_ros.plots import load_run
    from lqgame_ros.protocol.evaluate import evaluate
    game = load_game(PAPER)
    run = 'rtest'
    spoof = {wire.STATE_TOPIC: VectorCodec(wire.STATE_TOPIC, 'plant', run,
                                           labels('state', game.n)),
             wire.control_topic('p1'): VectorCodec(wire.control_topic('p1'), 'p1', run,
                                                   labels('control', 1, 'p1'))}

    def fake_state(t, tr):
        return spoof[wire.STATE_TOPIC].encode(t + 1, tr.x[t] + 0.5) if t in (1, 3) else None

    def fake_control(t, tr):
        return spoof[wire.control_topic('p1')].encode(t + 1, [9.0]) if t in (1, 3) else None

    tr = _write_run(tmp_path / 'bag', game, 6, extra=[(wire.STATE_TOPIC, fake_state),
                                                      (wire.control_topic('p1'), fake_control)])
    ev = evaluate(tmp_path / 'bag')
    run = load_run(tmp_path / 'bag')
    assert ev.stages == run.stages == 6
    np.testing.assert_allclose(run.u, tr.u, rtol=0, atol=0)
    np.testing.assert_allclose(run.x, tr.x[:6], rtol=0, atol=0)
    assert [ev.costs[n] for n in game.names] == pytest.approx(list(run.cost[-1]), rel=1e-15)
    np.testing.assert_allclose([ev.costs[n] for n in game.names], tr.cost, rtol=1e-12)
    assert ev.duplicates == {wire.STATE_TOPIC: [2, 4], wire.control_topic('p1'): [2, 4]}
    assert max(ev.strategy_deviation.values()) < 1e-12 and not any(ev.deviates(n)
                                                                   for n in game.names)


def test_evaluate_with_the_key_skips_unsigned_copies(tmp_path):
    from lqgame_ros.protocol.evaluate import evaluate
    game = load_game(PAPER)
    # no key
    forged = VectorCodec(wire.control_topic('p1'), 'p1', 'rtest', labels('control', 1, 'p1'))

    tr = _write_run(tmp_path / 'bag', game, 5, key=KEY,
                    extra=[(wire.control_topic('p1'), lambda t, tr: forged.encode(t, [9.0]) if t
                            == 3 else None)])
    signed = evaluate(tmp_path / 'bag', key=KEY)
    assert signed.verified and signed.refused == {wire.control_topic('p1'): {'auth': 1}}
    np.testing.assert_allclose([signed.costs[n] for n in game.names], tr.cost, rtol=1e-12)
    unchecked = evaluate(tmp_path / 'bag')
    assert not unchecked.verified and any('MACs were not checked' in n for n in unchecked.notes)
    wrong = evaluate(tmp_path / 'bag', key=bytes(32))
    assert wrong.stages == 0 and wire.STATE_TOPIC in wrong.refused


def test_evaluate_flags_a_player_that_does_not_play_its_declared_strategy(tmp_path, capsys):
    """
    p2's recorded controls are its strategy's plus 0.01 from stage 4 on.

    The recording's dynamics stay consistent: the states follow the deviating controls; : evaluate
    says p2 deviated by 0.01 and p1 did not; the text output says it plainly.
    """
    from lqgame_ros import cli
    from lqgame_ros.protocol.evaluate import evaluate
    game = load_game(PAPER)
    strat = FiniteHorizonStrategy(game)

    class Deviating:
        def controls(self, x, t):
            u = strat.controls(x, t).copy()
            if t >= 4:
                u[game.slices[1]] += 0.01
            return u

    _write_run(tmp_path / 'bag', game, 10, strategy=Deviating())
    ev = evaluate(tmp_path / 'bag')
    assert ev.stages == 10 and ev.max_state_residual < 1e-12
    assert ev.strategy_deviation['p2'] == pytest.approx(0.01, rel=1e-9) and ev.deviates('p2')
    assert ev.strategy_deviation['p1'] < 1e-13 and not ev.deviates('p1')
    payload = ev.payload()['players']
    assert payload['p2']['plays_strategy'] is False and payload['p1']['plays_strategy'] is True
    assert cli.main(['evaluate', str(tmp_path / 'bag')]) == 0
    out = capsys.readouterr().out
    assert 'p2 did NOT play its declared T = ' in out and 'p1 did NOT' not in out
