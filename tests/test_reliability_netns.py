"""
Across hosts: plant, players and recorder each in its own network namespace.

The test creates one namespace per node plus one holding a bridge; each node
namespace has only ``lo`` and a veth to that bridge, with an address in
10.77.0.0/24 that exists only inside the namespaces created here, so all
traffic stays between them. Discovery is network-wide (SUBNET) with static
unicast peers. Mid-run, p2's link is set down: the plant's timeout policy
(hold) fills in p2's control for every later stage. Everything is removed in
a ``finally``. Skipped where network namespaces cannot be created.
"""

import json
import subprocess
import uuid

import pytest

from runtime_helpers import assert_gone, ip, Namespaces, netns_available, PAPER, PY, stop_processes

from lqgame_ros.protocol import wire
from lqgame_ros.protocol.evaluate import evaluate
from lqgame_ros.launcher import allocate_domain, child_env

H = {'p1': 3, 'p2': 8}
NODES = ('plant', 'p1', 'p2', 'rec')
ADDR = {name: f'10.77.0.{k + 1}' for k, name in enumerate(NODES)}


_why = netns_available()
pytestmark = [pytest.mark.ros, pytest.mark.slow,
              pytest.mark.skipif(_why is not None, reason=str(_why))]


@pytest.mark.timeout(90)
def test_run_across_network_namespaces_and_a_cut_link(tmp_path):
    S, cut_at = 80, 15
    logs = tmp_path / 'logs'
    logs.mkdir()
    bag, result = tmp_path / 'bag', tmp_path / 'result.json'
    nets = Namespaces(ADDR)
    procs = {}
    try:
        nets.setup()
        with allocate_domain() as lease:
            env = child_env(lease.domain_id, network=True, log_dir=logs)
            env['ROS_STATIC_PEERS'] = ';'.join(ADDR.values())
            run_id = 'rnetns' + uuid.uuid4().hex[:6]
            common = {'run_id': run_id}
            commands = {
                'rec': ('lqgame_ros.runtime.recorder', {'output': bag}),
                # game from the topic
                'p1': ('lqgame_ros.runtime.player', {'player': 'p1', 'horizon': H['p1']}),
                'p2': ('lqgame_ros.runtime.player', {'player': 'p2', 'horizon': H['p2']}),
                'plant': ('lqgame_ros.runtime.plant', {
                    'game_file': PAPER, 'stages': S, 'rate_hz': '20.0', 'timeout_s': '1.0',
                    'on_timeout': 'hold',
                    'wait_for_recorder': 'true', 'result_file': result, 'progress_period_s': '0.1',
                    'startup_timeout_s': '40.0'}),
            }
            for name, (module, params) in commands.items():
                args = ['ip', 'netns', 'exec', nets.ns[name], PY, '-m', module, '--ros-args']
                for key, value in {**params, **common}.items():
                    args += ['-p', f'{key}:={value}']
                log = open(logs / f'{name}.out', 'wb')
                procs[name] = subprocess.Popen(args, env=env, stdin=subprocess.DEVNULL, stdout=log,
                                               stderr=subprocess.PIPE if name == 'plant'
                                               else subprocess.STDOUT,
                                               start_new_session=True)
                log.close()
            # follow the plant's progress lines; cut p2's link at stage cut_at
            plant = procs['plant']
            cut = False
            with open(logs / 'plant.out', 'ab') as plant_log:
                for line in plant.stderr:
                    if not line.startswith(wire.PROGRESS_PREFIX.encode()):
                        plant_log.write(line)
                        continue
                    stage = int(line.split()[1])
                    if not cut and stage >= cut_at:
                        nets.exec_ip(nets.ns['p2'], 'link', 'set', 'eth0', 'down')
                        cut = True
            assert plant.wait(timeout=60) == wire.EXIT_FAULTS, (logs
                                                                / 'plant.out').read_text()[-3000:]
            assert cut, 'the run never reached the stage of the cut'
            procs['rec'].wait(timeout=30)
            procs['p1'].wait(timeout=30)
    finally:
        stop_processes(procs.values())
        for proc in procs.values():
            if proc.stderr is not None:
                proc.stderr.close()
        nets.close()
    assert_gone([p.pid for p in procs.values()])
    assert not any(ns in ip('netns', 'list').stdout for ns in nets.ns.values())
    assert procs['rec'].returncode == 0 and procs['p1'].returncode == 0
    out = json.loads(result.read_text())
    assert out['outcome'] == 'completed_with_faults' and out['stages'] == S and out[
        'run_id'] == run_id
    assert out['faults'] and all(f['policy'] == 'hold' and f['reason'] == 'late'
                                 for f in out['faults'])
    # p2 is held from the cut to the end
    held = {f['stage'] for f in out['faults'] if f['player'] == 'p2'}
    first = S
    while first - 1 in held:
        first -= 1
    assert S in held and first >= cut_at - 1, sorted(held)
    # anything else is a player late by more than half a period on a loaded machine, now and
    # then: neither player stopped playing before the cut, and p1 did not stop after it
    others = [f for f in out['faults'] if f['player'] == 'p1' or f['stage'] < first]
    assert len(others) <= (S - cut_at) // 4, others
    ev = evaluate(bag)
    assert ev.stages == S and not ev.truncated and ev.run_id == run_id
    assert ev.max_state_residual < 1e-12
    for name in H:
        assert abs(ev.costs[name]
                   - out['players'][name]['cost']) <= 1e-9 * max(1.0, abs(ev.costs[name]))
    assert 'from /lqgame/game' in (logs / 'p1.out').read_text()
