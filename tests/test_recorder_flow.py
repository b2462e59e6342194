"""
Recorder flow control (wire.py, "Recorder flow control").

The plant never runs more than ``recorder_window`` stages ahead of what the recorder has written.

Without it the lockstep does not wait for the recorder at all: a recorder that falls more than its
reader's history depth (1000 samples) behind (a busy machine; here: SIGSTOP) loses stages for good.
"""

import json
import os
import re
import signal
import time

import pytest

from runtime_helpers import (
    assert_gone, check_recorded_run, load, PAPER, read_rosbags, rel_close, undocumented_keys)

from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.protocol import wire
from lqgame_ros.launcher import Launch

pytestmark = [pytest.mark.ros, pytest.mark.slow]

H = {'p1': 3, 'p2': 8}


@pytest.mark.timeout(120)
def test_plant_waits_for_a_stopped_recorder_and_the_recording_loses_nothing(tmp_path):
    S = 3000  # the plant stops within 300 + 256 + 16 stages of the recorder
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    launch = Launch(PAPER, S, horizons=H, record=bag, log_dir=logs)
    with launch:
        assert launch.wait_for_stage(300, timeout=60) >= 300
        pid = launch.nodes['lqgame_recorder']
        stopped_at = launch.stage
        os.kill(pid, signal.SIGSTOP)
        try:
            # the plant runs ahead of the stopped recorder by its window (256 stages past the last
            # progress the recorder reported), then holds: wait until its stage (reported every 0.2
            # s) has not moved for 2 s (well within timeout_s = 10 s, after which it would go on
            # alone)
            deadline = time.monotonic() + 60
            last, since = launch.stage, time.monotonic()
            while True:
                stage = launch.wait_for_stage(last + 1, timeout=0.2)
                if stage != last:
                    last, since = stage, time.monotonic()
                elif stage > stopped_at and time.monotonic() - since > 2.0:
                    break
                assert (
                    time.monotonic() < deadline and stage < S
                ), 'the plant never held for the recorder'
        finally:
            os.kill(pid, signal.SIGCONT)
        res = launch.wait(timeout=90)
    assert_gone(res.nodes.values())
    assert res.ok and res.stages == S, (res.errors, res.faults, res.logs)
    result = json.loads((logs / 'result.json').read_text())
    waits = result['recorder_waits']
    assert waits['count'] >= 1 and waits['seconds'] > 0, waits
    game = load(PAPER).with_horizons(H)
    traj = simulate(game, FiniteHorizonStrategy(game, H), S)
    for i, name in enumerate(game.names):
        assert rel_close(res.costs[name], traj.cost[i])
    # every stage recorded once, each control K x + L of its state
    check_recorded_run(res.record, game, H, S)
    _conns, msgs = read_rosbags(bag)
    events = [json.loads(m.data) for t, _ts, m in msgs if t == wire.STATUS_TOPIC]
    assert not [e for e in events if e.get('event')
                == 'recorder_behind'], 'the plant gave up waiting'


@pytest.mark.timeout(120)
def test_plant_goes_on_alone_when_the_recorder_makes_no_progress(tmp_path):
    """
    A recorder stopped for longer than timeout_s.

    The plant says so (log, result) once, stops waiting for it and plays every stage.
    """
    S = 2000  # the plant waits for the stopped recorder once it is a half window (128) ahead
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    launch = Launch(PAPER, S, horizons=H, record=bag, log_dir=logs, timeout_s=1.0)
    with launch:
        assert launch.wait_for_stage(300, timeout=60) >= 300
        pid = launch.nodes['lqgame_recorder']
        os.kill(pid, signal.SIGSTOP)
        plant_log = logs / f'{wire.PLANT_NODE}.log'
        try:
            # the plant gives up waiting after timeout_s without progress
            deadline = time.monotonic() + 30
            while 'going on without waiting for it' not in plant_log.read_text(errors='replace'):
                assert (
                    time.monotonic() < deadline
                ), 'the plant kept waiting for the stopped recorder'
                time.sleep(0.05)
        finally:
            os.kill(pid, signal.SIGCONT)
        res = launch.wait(timeout=90)
    assert_gone(res.nodes.values())
    assert res.stages == S  # the plant played every stage
    plant_log = plant_log.read_text()
    assert re.search(r'the recorder is \d+ stages behind after 1 s of waiting at stage \d+: going '
                     r'on without '
                     r'waiting for it', plant_log), plant_log[-2000:]
    # and no more waiting in that run
    assert plant_log.count('going on without waiting for it') == 1
    result = json.loads((logs / 'result.json').read_text())
    assert result['recorder_waits']['count'] >= 1
    # the recorder_behind event and the progress messages included
    assert undocumented_keys(bag) == set()
    # whether the recorder then lost stages depends on how far the plant got meanwhile; if it did,
    # the run must not pass for complete
    if res.ok:
        check_recorded_run(res.record, load(PAPER).with_horizons(H), H, S)
