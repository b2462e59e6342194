"""
A player that hangs and resumes, the zero policy and the abort latency.

Bad input on the wire and bad bags.
"""

import io
import json
import math
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from runtime_helpers import (PAPER, PY, ExpectedControls, TestNode, assert_gone, by_stage, load,
                             read_rosbags, rel_close,
                             run_cli)

from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.bag import open_bag
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.events import event_text, game_digest
from lqgame_ros.protocol.evaluate import evaluate
from lqgame_ros.launcher import Launch, allocate_domain, child_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

H = {'p1': 3, 'p2': 8}


@pytest.mark.timeout(90)
def test_stopped_player_resumes_no_stage_twice_or_out_of_order(tmp_path):
    """
    p2 SIGSTOPped for a few 2 s timeouts (on_timeout=zero), then SIGCONT.

    It answers every state it missed, all of them late; the plant rejects those ('stale'), applied
    zero once per missed stage, and the recording replays exactly (each stage once, in order,
    x_{t+1} = A x_t + B u_t).
    """
    S = 2000  # lockstep: ~500 stages/s while all answer, one per timeout while p2 is stopped
    bag = tmp_path / 'bag'
    launch = Launch(PAPER, S, horizons=H, record=bag, timeout_s=2.0, on_timeout='zero')
    with launch:
        assert launch.wait_for_stage(100, timeout=60) >= 100
        pid = launch.nodes['lqgame_player_p2']
        os.kill(pid, signal.SIGSTOP)
        try:
            # progress lines lag the plant by up to a period (~100 stages at full speed): take two
            # fresh reports, after which the plant advances one stage per timeout only
            k = launch.wait_for_stage(launch.stage + 1, timeout=30)
            k = launch.wait_for_stage(k + 1, timeout=30)
            assert launch.wait_for_stage(k + 2, timeout=30) >= k + 2
        finally:
            os.kill(pid, signal.SIGCONT)
        res = launch.wait(timeout=60)
    assert_gone(res.nodes.values())
    assert (
        res.outcome == 'completed_with_faults'
        and res.stages == S
        and res.returncode == wire.EXIT_FAULTS
    )
    assert all(code == 0 for name, code in res.exit_codes.items() if name
               != 'lqgame_plant'), res.exit_codes
    assert all(f['policy'] == 'zero' and f['applied'] == [0.0] and f['reason'] == 'timeout'
               for f in res.faults)
    zeroed = {name: [f['stage'] for f in res.faults if f['player'] == name] for name in H}
    assert set(f['player'] for f in res.faults) <= set(H), res.faults
    z = zeroed['p2']
    assert len(z) >= 2 and z == list(range(z[0], z[-1] + 1)), z  # once each, in order
    late = res.rejected['p2']
    assert late.get('stale', 0) >= len(z) - 1 and set(late) == {'stale'}, late  # its late answers
    # p1 may miss a stage of the stop too: a process stopped inside Fast DDS's shared-memory
    # transport can hold the lock of the plant's port (docs/reliability.md); then p1 is late on a
    # stage p2 missed, gets zero once, and its late answer is refused like p2's
    assert set(zeroed['p1']) <= set(z) and zeroed['p1'] == sorted(set(zeroed['p1'])), zeroed
    p1_late = res.rejected['p1']
    assert set(p1_late) <= {'stale'} and p1_late.get('stale', 0) <= len(zeroed['p1']), p1_late
    ev = evaluate(bag)
    assert ev.stages == S and not ev.truncated
    assert ev.max_state_residual < 1e-12 and ev.max_output_residual < 1e-12
    for name in H:
        assert rel_close(ev.costs[name], res.plant_costs[name])
    _conns, msgs = read_rosbags(bag)
    states = by_stage(msgs, '/lqgame/state')
    assert sorted(states) == list(range(1, S + 1)) and all(len(v) == 1 for v in states.values())
    stamps = [m.header.stamp.sec for t, _ts, m in msgs if t == '/lqgame/state']
    assert stamps == sorted(stamps)  # published in stage order
    # p2 answered every state once, with K x + L, also the ones it answered too late
    game = load(PAPER).with_horizons(H)
    expected = ExpectedControls(game, H)
    p2 = by_stage(msgs, '/lqgame/control/p2')
    assert sorted(p2) == list(range(1, S + 1)) and all(len(v) == 1 for v in p2.values())
    for t in range(1, S + 1):
        assert rel_close(p2[t][0][1], expected('p2', states[t][0][1], t))


@pytest.mark.timeout(90)
def test_abort_latency_after_a_player_is_killed(tmp_path, record_property, capsys):
    """
    on_timeout=abort, timeout_s=1: a SIGKILLed player ends the run.

    The latency is reported (no bound).
    """
    launch = Launch(PAPER, 10 ** 6, horizons=H, record=tmp_path / 'bag', timeout_s=1.0)
    with launch:
        assert launch.wait_for_stage(20, timeout=60) >= 20
        plant = launch.procs['lqgame_plant']
        killed = time.monotonic()
        os.kill(launch.nodes['lqgame_player_p1'], signal.SIGKILL)
        plant.wait(timeout=30)
        latency = time.monotonic() - killed
        res = launch.wait(timeout=60)
    assert_gone(res.nodes.values())
    assert res.outcome == 'aborted' and res.returncode == wire.EXIT_ABORTED
    assert res.faults == [{'player': 'p1', 'stage': res.stages + 1, 'reason': 'timeout',
                           'policy': 'abort'}]
    record_property('abort_latency_s', latency)
    with capsys.disabled():
        print(
            f'\n[figure] kill -> plant exit with timeout_s=1.0: {latency:.2f} s (timeout_s + 2 s '
            '= 3.0 s)')


# --------------------------------------------------------------------------- bad input on the wire

@pytest.mark.timeout(90)
def test_bad_controls_are_named_never_applied(tmp_path, monkeypatch):
    """
    A rogue answers each output with controls for p1.

    Another run's, a future stage, a past stage, an unknown sender, a wrong size, NaN, inf. All
    rejected by reason and counted in the run's result and the recording; the costs stay exact.

    The "future" stage lies beyond the run: a correctly tagged control for a stage the plant has
    not reached yet is rejected on arrival, but a rogue that lags behind could hit that stage
    exactly and would then be indistinguishable from p1 in a run without --authenticate.
    """
    from sensor_msgs.msg import JointState

    from lqgame_ros.runtime.common import STREAM_QOS

    stages = 300
    bag = tmp_path / 'bag'
    launch = Launch(PAPER, stages, horizons=H, record=bag, log_dir=tmp_path / 'logs',
                    external_players=['p2'])
    with launch:
        run = launch.run_id
        with TestNode('rogue', launch.domain_id, monkeypatch) as rogue:
            pub = rogue.node.create_publisher(JointState, wire.control_topic('p1'), STREAM_QOS)

            def attack(y):
                t = y.header.stamp.sec
                for stage, frame, values in ((t + 1, 'p1@rother', [0.5]),
                                             (stages + 1 + t, f'p1@{run}', [0.5]),
                                             (t, f'p1@{run}', [0.5]),
                                             (t + 1, f'mallory@{run}', [0.5]),
                                             (t + 1, f'p1@{run}', [1.0, 2.0]),
                                             (t + 1, f'p1@{run}', [math.nan]),
                                             (t + 1, f'p1@{run}', [math.inf])):
                    msg = JointState()
                    msg.header.stamp.sec = stage
                    msg.header.frame_id = frame
                    msg.name = [f'p1.u{k + 1}' for k in range(len(values))]
                    msg.position = values
                    pub.publish(msg)
                pub.publish(b'\x00\x01\x00\x00' + b'\xff' * 16)  # raw bytes that are no JointState
            sub = rogue.node.create_subscription(JointState, wire.OUTPUT_TOPIC, attack, STREAM_QOS)
            plant = launch.procs['lqgame_plant']
            rogue.spin_until(lambda: pub.get_subscription_count() >= 2
                             and sub.get_publisher_count() >= 1,
                             # plant + recorder; plant
                             60, 'rogue never matched the plant', alive=plant)
            remote = rogue.popen([PY, '-m', 'lqgame_ros.runtime.player', '--ros-args', '-p',
                                  'player:=p2',
                                  '-p', f'horizon:={H["p2"]}', '-p', f'game_file:={PAPER}'],
                                 env=child_env(launch.domain_id), stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
            rogue.spin_while_running(plant)
        res = launch.wait(timeout=60)
    assert_gone(list(res.nodes.values()) + [remote.pid])
    assert res.ok, (res.errors, res.faults)
    rejected = res.rejected['p1']
    # which of the bad-size/NaN ones count as 'duplicate' depends on whether p1's own control came
    # first
    assert {'run', 'stage', 'sender', 'malformed'} <= set(rejected) <= {
        'run', 'stage', 'stale', 'early', 'sender', 'size', 'non-finite', 'duplicate',
        'malformed'}, rejected
    assert rejected['run'] == rejected['sender'] == stages - 1 or rejected['run'] >= 1, rejected
    game = load(PAPER).with_horizons(H)
    traj = simulate(game, FiniteHorizonStrategy(game, H), stages)
    for i, name in enumerate(game.names):
        assert rel_close(res.plant_costs[name], traj.cost[i])
    np.testing.assert_allclose(res.final_state, traj.x[-1], rtol=1e-9, atol=1e-12)
    # the recording says the same, and the bad controls never entered it as applied
    ev = evaluate(bag)
    assert ev.stages == stages and ev.rejected['p1'] == rejected and ev.events.get('rejected',
                                                                                   0) >= 1
    # the recorder wrote none of the bad controls: it counted them by reason
    not_written = json.loads(open_bag(bag).metadata['lqgame_rejected'][wire.control_topic('p1')])
    assert {'run', 'stage', 'sender', 'size', 'non-finite',
            'malformed'} <= set(not_written), not_written
    for i, name in enumerate(game.names):
        assert rel_close(ev.costs[name], traj.cost[i])


@pytest.mark.timeout(60)
def test_malformed_game_message_is_named(tmp_path, monkeypatch):
    """
    A player without game_file, fed a malformed /lqgame/game by a fake plant.

    Exit 2, one error line.
    """
    from std_msgs.msg import String

    from lqgame_ros.runtime.common import LATCHED_QOS, STATUS_QOS

    bad = 'name: broken\nplayers: [p1\n'
    with allocate_domain() as lease, TestNode('fake_plant', lease.domain_id, monkeypatch,
                                              wait=0) as fake:
        fake.node.create_publisher(String, wire.GAME_TOPIC, LATCHED_QOS).publish(String(data=bad))
        fake.node.create_publisher(String, wire.STATUS_TOPIC, STATUS_QOS).publish(
            String(
                data=event_text(
                    'waiting',
                    'rfake',
                    wire.STATUS_TOPIC,
                    players=['p1'],
                    stages=5,
                    control_subscribers=1,
                    recorder=False,
                    game_sha256=game_digest(bad),
                )
            )
        )
        proc = fake.popen([PY, '-m', 'lqgame_ros.runtime.player', '--ros-args', '-p',
                           'player:=p1'],
                          env=child_env(lease.domain_id, log_dir=tmp_path), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
        fake.spin_while_running(proc, timeout=40)
        out = proc.communicate(timeout=10)[0]
    assert_gone([proc.pid])
    assert proc.returncode == wire.EXIT_BAD_INPUT, out
    assert '/lqgame/game' in out and 'Traceback' not in out, out


def _record_spans(data):
    """``[(record type, (start, end))]`` of an MCAP file's records, read by the mcap library."""
    from mcap.stream_reader import StreamReader
    f = io.BytesIO(data)
    start, out = 8, []  # after the magic
    for record in StreamReader(f, emit_chunks=True).records:
        out.append((type(record).__name__, (start, f.tell())))
        start = f.tell()
    return out


@pytest.mark.timeout(60)
def test_cut_and_damaged_bags(tmp_path):
    """
    A recording cut at several points, or with a flipped byte in a chunk.

    Evaluates what it holds or is named; a flipped byte in a message index (which evaluate does not
    read) changes nothing.
    """
    from lqgame_ros.launcher import run
    res = run(PAPER, 40, horizons=H, record=tmp_path / 'bag', timeout=60)
    assert_gone(res.nodes.values())
    assert res.ok, res.errors
    mcap = next((tmp_path / 'bag').glob('*.mcap'))
    data = mcap.read_bytes()
    spans = _record_spans(data)
    chunk = [span for kind, span in spans if kind == 'Chunk'][-1]
    index = next(span for kind, span in spans if kind == 'MessageIndex')

    def flipped(at):
        return data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1:]

    cases = {'half': data[:len(data) // 2], 'no-footer': data[:-30], 'magic-only': data[:8],
             'partial-magic': data[:5],
             'flipped-chunk': flipped(sum(chunk) // 2), 'flipped-index': flipped(index[1] - 1)}
    whole = dict(json.loads(run_cli('evaluate', mcap, '--json').stdout), record=None)
    for name, blob in cases.items():
        path = tmp_path / f'{name}.mcap'
        path.write_bytes(blob)
        proc = run_cli('evaluate', path, '--json')
        assert 'Traceback' not in proc.stderr, (name, proc.stderr)
        if name == 'flipped-index':
            assert proc.returncode == 0 and dict(json.loads(proc.stdout),
                                                 record=None) == whole, proc.stderr
        elif proc.returncode == 0:
            out = json.loads(proc.stdout)
            assert out['truncated'] is True and 0 <= out['stages'] <= 40, name
        else:  # nothing usable left: one line that says why
            assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, (
                name, proc.stderr)
            assert 'no game' in proc.stderr or 'MCAP' in proc.stderr, (name, proc.stderr)
