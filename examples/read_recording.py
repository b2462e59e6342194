"""
Read an lqgame recording with the independent ``rosbags`` library and recompute its costs.

A recording (``lqgame run --record DIR``, ``launch.run(..., record=DIR)``, the
recorder node) is a plain rosbag2 directory: ``metadata.yaml`` plus one
``.mcap`` file (profile ros2, CDR messages). Nothing of lqgame_ros is needed to
read it; this script uses ``rosbags`` for the messages and ``mcap`` for the
MCAP metadata record, and lqgame_ros only to parse the game YAML.

What it shows:

* the topics: /lqgame/game (std_msgs/String, the game YAML), /lqgame/status
  and /lqgame/hello (std_msgs/String, JSON events and the players' horizons),
  /lqgame/state, /lqgame/output and /lqgame/control/<player>
  (sensor_msgs/JointState with header.stamp.sec = stage t, header.frame_id =
  ``<sender>@<run id>``, one label in ``name`` per value in ``position``);
  docs/protocol.md describes every field;
* the game travels inside the bag twice: the /lqgame/game message and the
  MCAP metadata record ``lqgame`` (key ``game``; also ``horizons``, ``x0``);
* states X (S+1 x n), outputs Y (S x p) and stacked controls U (S x M) as
  numpy arrays, and the discounted costs recomputed from them:
  ``J^i = 1/2 sum_t [(y_t - l^i_t)' Q^i (y_t - l^i_t) + sum_j u^j_t' R^{ij} u^j_t]
  (delta^i)^(t-1)``;
* the same numbers from ``lqgame evaluate --json`` (they must agree to 1e-9).

Run it::

    .venv/bin/python examples/read_recording.py runs/demo [--save arrays.npz]

Foxglove: open the ``.mcap`` file inside the recording directory (File >
Open local file, or drag it onto the window); the JointState topics plot
directly (e.g. ``/lqgame/state.position[0]`` in a Plot panel; the x axis is
log time, ``header.stamp.sec`` is the stage).
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from lqgame_ros.gamefile import loads_game

STATE, OUTPUT, GAME, STATUS, CONTROL = ('/lqgame/state', '/lqgame/output', '/lqgame/game',
                                        '/lqgame/status',
                                        '/lqgame/control/')


def read_messages(bag):
    """All messages, decoded by rosbags: a list of (topic, log_time_ns, message)."""
    store = get_typestore(Stores.ROS2_JAZZY)   # std_msgs / sensor_msgs definitions built in
    with Reader(bag) as reader:
        print(f'{bag}: {reader.message_count} messages, topics:')
        for c in reader.connections:
            print(f'  {c.topic:28} {c.msgtype:26} {c.msgcount:6d}')
        return [(c.topic, ts, store.deserialize_cdr(raw, c.msgtype)) for c, ts,
                raw in reader.messages()]


def mcap_metadata(bag):
    """Return the MCAP metadata records (name -> dict), read with the mcap library."""
    out = {}
    for path in sorted(Path(bag).glob('*.mcap')):
        with open(path, 'rb') as fh:
            for rec in make_reader(fh).iter_metadata():
                out[rec.name] = dict(rec.metadata)
    return out


def to_arrays(game, messages, run):
    """
    States, outputs and controls by stage, with the rules of ``lqgame evaluate``.

    Player j's control at stage t is the first message on /lqgame/control/j
    tagged t, sent by j for this run (frame_id ``j@<run>``), of the right size
    and finite, unless a fault event says the plant applied something else
    (on_timeout hold/zero). S is the longest run of stages 1..S with an
    output and every control.
    """
    states, outputs, controls = {}, {}, {name: {} for name in game.names}
    applied = {}
    for topic, _ts, msg in messages:
        if topic in (STATE, OUTPUT):
            t = msg.header.stamp.sec
            (states if topic == STATE else outputs).setdefault(t, np.array(msg.position))
        elif topic.startswith(CONTROL):
            name, t, u = topic[len(CONTROL):], msg.header.stamp.sec, np.array(msg.position)
            i = game.index(name)
            if (t >= 1 and msg.header.frame_id.split('#')[0] == f'{name}@{run}' and u.size
                == game.m[i]
                    and np.isfinite(u).all()):
                controls[name].setdefault(t, u)
        elif topic == STATUS:
            event = json.loads(msg.data)
            if event.get('event') == 'fault' and 'applied' in event:
                applied[event['player'], int(event['stage'])] = np.array(event['applied'],
                                                                         dtype=float)
    for (name, t), u in applied.items():
        controls[name][t] = u
    S = 0
    while S + 1 in outputs and all(S + 1 in controls[n] for n in game.names):
        S += 1
    X = []                                                              # x_1, x_2, ... as recorded
    while len(X) + 1 in states and len(X) < S + 1:
        X.append(states[len(X) + 1])
    X = np.array(X).reshape(-1, game.n)
    Y = np.array([outputs[t] for t in range(1, S + 1)])                 # y_1 .. y_S
    U = np.array([np.concatenate([controls[n][t] for n in game.names]) for t in range(1, S + 1)])
    return X, Y.reshape(S, game.p), U.reshape(S, game.M)


def discounted_costs(game, Y, U):
    """Return the cost formula written out, one player and one stage at a time."""
    cost = np.zeros(game.N)
    for t in range(1, len(Y) + 1):
        y, u = Y[t - 1], U[t - 1]
        for i, pl in enumerate(game.players):
            # l^i_t (a time-varying reference is held at its last value)
            e = y - pl.reference.at(t)
            stage = e @ pl.Q @ e
            # pl.R[j] = R^{ij} = game.R(i, j), 0 if omitted
            for j, sl in enumerate(game.slices):
                stage += u[sl] @ pl.R[j] @ u[sl]
            cost[i] += 0.5 * stage * pl.discount ** (t - 1)
    return cost


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path, help='recording directory (or the .mcap inside it)')
    parser.add_argument('--save', type=Path, metavar='FILE.npz', help='save X, Y, U and the costs')
    args = parser.parse_args(argv)
    bag = args.bag.parent if args.bag.suffix == '.mcap' else args.bag

    messages = read_messages(bag)
    meta = mcap_metadata(bag).get('lqgame', {})
    topic_yaml = next((m.data for topic, _ts, m in messages if topic == GAME), None)
    game_yaml = meta.get('game') or topic_yaml
    if not game_yaml:
        sys.exit(f'{bag}: no game in the recording')
    print(f'game YAML: MCAP metadata {"yes" if meta.get("game") else "no"}, /lqgame/game message '
          f'{"yes" if topic_yaml else "no"}, identical: {meta.get("game") == topic_yaml}')
    game = loads_game(game_yaml, where=f'{bag}: recorded game')
    horizons = json.loads(meta['horizons']) if meta.get('horizons') else {}
    print(f'game {game.name}: n={game.n}, p={game.p}, players '
          + ', '.join(f'{n} (m={m}, T={horizons.get(n, "?")})' for n,
                      m in zip(game.names, game.m)))

    X, Y, U = to_arrays(game, messages, meta.get('run_id'))
    print(f'arrays: X {X.shape} (x_1..x_{len(X)}), Y {Y.shape}, U {U.shape} (stacked u^1..u^N)')
    # the recorded dynamics are the game's: x_{t+1} = A x_t + B u_t and y_t = C x_t + D u_t
    k = min(len(X) - 1, len(Y))      # transitions with both ends recorded
    res_x = np.abs(X[1:k + 1] - X[:k] @ game.A.T - U[:k] @ game.B.T).max(initial=0.0)
    k = min(len(X), len(Y))
    res_y = np.abs(Y[:k] - X[:k] @ game.C.T - U[:k] @ game.D.T).max(initial=0.0)
    print(f'consistency: max |x+ - (Ax + Bu)| = {res_x:.1e}, max |y - (Cx + Du)| = {res_y:.1e}')
    cost = discounted_costs(game, Y, U)

    proc = subprocess.run([sys.executable, '-m', 'lqgame_ros.cli', 'evaluate', str(bag), '--json'],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f'lqgame evaluate failed: {proc.stderr.strip()}')
    ev = json.loads(proc.stdout)
    print(f'\ncosts over {len(Y)} stages (lqgame evaluate: {ev["stages"]} stages)')
    print(f'  {"player":6}  {"recomputed here":>18}  {"lqgame evaluate":>18}  {"rel. diff":>9}')
    worst = 0.0 if ev['stages'] == len(Y) else np.inf
    for i, name in enumerate(game.names):
        theirs = float(ev['players'][name]['cost'])
        rel = abs(cost[i] - theirs) / max(abs(theirs), 1e-300)
        worst = max(worst, rel)
        print(f'  {name:6}  {cost[i]:18.12f}  {theirs:18.12f}  {rel:9.1e}')
    print(f'max relative difference: {worst:.1e}')
    if args.save:
        np.savez(args.save, X=X, Y=Y, U=U, cost=cost, players=np.array(game.names))
        print(f'saved {args.save}')
    return 0 if worst <= 1e-9 else 1


if __name__ == '__main__':
    sys.exit(main())
