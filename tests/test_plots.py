"""
Tests of lqgame_ros.plots and the `lqgame plot` CLI.

The figures' contents: axes, labels, line data.
"""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from runtime_helpers import PAPER, THREE, ZERO

from lqgame_ros import plots
from lqgame_ros.cli import main
from lqgame_ros.core import FiniteHorizonStrategy, GameError, closed_loop_costs, simulate, sweep
from lqgame_ros.gamefile import dumps_game, load_game


@pytest.fixture(scope='module')
def paper():
    return load_game(PAPER)


def lines(ax, gid):
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


def check_png(path):
    data = Path(path).read_bytes()
    assert len(data) > 1000
    assert data[:8] == b'\x89PNG\r\n\x1a\n'


def check_svg(path):
    import xml.etree.ElementTree as ET
    root = ET.parse(path).getroot()
    assert root.tag == '{http://www.w3.org/2000/svg}svg'


# --------------------------------------------------------------------------- figures

def test_gains_figure_matches_sweep_and_limit(paper):
    fig = plots.plot_gains(paper, range(1, 21))
    sw = sweep(paper, range(1, 21))
    assert len(fig.axes) == 2
    for i, (ax, name) in enumerate(zip(fig.axes, paper.names)):
        K, L, limit = lines(ax, 'K'), lines(ax, 'L'), lines(ax, 'limit')
        assert (len(K), len(L), len(limit)) == (3, 1, 4)
        for k, ln in enumerate(K):
            np.testing.assert_array_equal(ln.get_xdata(), np.arange(1, 21))
            np.testing.assert_allclose(ln.get_ydata(), sw.K[:, i, k])
            assert ln.get_marker() == 'o'
            assert f'K^{{\\mathrm{{{name}}}}}_1(T)[{k + 1}]' in ln.get_label()
        np.testing.assert_allclose(L[0].get_ydata(), sw.L[:, i])
        assert 'L^' in L[0].get_label()
        want = list(sw.limit.K[i]) + [sw.limit.L[i]]
        for ln, v in zip(limit, want):
            assert ln.get_linestyle() == '--'
            np.testing.assert_allclose(ln.get_ydata(), [v, v])
        assert ax.get_xlabel() == 'game length $T$'
        assert 'K^' in ax.get_ylabel() and 'L^' in ax.get_ylabel()
        assert name in ax.get_title()
        assert ax.get_legend() is not None
    # the paper's limiting FNE (Section 4)
    np.testing.assert_allclose([ln.get_ydata()[0] for ln in lines(fig.axes[0], 'limit')],
                               [-0.527, 0.217, 0.075, 1.235], atol=6e-4)
    assert fig.get_suptitle()


def test_gains_figure_multi_input_player():
    game = load_game(THREE)  # p1 has two inputs, p3 a time-varying reference
    fig = plots.plot_gains(game, range(1, 6))
    assert len(fig.axes) == 3
    p1 = fig.axes[0]
    assert len(lines(p1, 'K')) == 2 * game.n and len(lines(p1, 'L')) == 2
    assert '[2,4]' in lines(p1, 'K')[-1].get_label()


def test_costs_figure_lines_equal_sweep_costs(paper):
    hs = range(2, 31)
    sw = sweep(paper, hs)
    fig = plots.plot_costs(paper, hs)
    assert len(fig.axes) == 2
    for i, ax in enumerate(fig.axes):
        (cost,) = lines(ax, 'cost')
        np.testing.assert_allclose(cost.get_ydata(), sw.cost[:, i])
        np.testing.assert_array_equal(cost.get_xdata(), np.arange(2, 31))
        (limit,) = lines(ax, 'limit')
        np.testing.assert_allclose(limit.get_ydata(), [sw.limit_cost[i]] * 2)
        assert r'\tilde J^' in ax.get_ylabel()
    np.testing.assert_allclose(sw.limit_cost, [38.784, 17.050], atol=5e-3)  # the paper's J^1, J^2


def test_costs_gap_panel_zero_reference_bound_holds():
    game = load_game(ZERO)
    hs = range(2, 31)
    fig = plots.plot_costs(game, hs, gap=True)
    assert len(fig.axes) == 3
    gap_ax = fig.axes[2]
    assert gap_ax.get_yscale() == 'log'
    assert 'Theorem 1' in gap_ax.get_title() and 'non-zero' not in gap_ax.get_title()
    gaps, bounds = lines(gap_ax, 'gap'), lines(gap_ax, 'bound')
    assert len(gaps) == len(bounds) == 2
    sw = sweep(game, hs)
    for i in range(2):
        g, b = np.asarray(gaps[i].get_ydata()), np.asarray(bounds[i].get_ydata())
        np.testing.assert_allclose(g, np.abs(sw.cost[:, i] - sw.limit_cost[i]))
        ok = np.isfinite(b)
        assert ok.sum() > 20  # the condition lambda + b eps < 1 holds from small T on
        assert np.all(g[ok] <= b[ok])  # Theorem 1


def test_costs_gap_panel_nonzero_reference_is_labelled(paper):
    fig = plots.plot_costs(paper, range(2, 12), gap=True)
    title = fig.axes[2].get_title()
    assert 'non-zero' in title and 'does not cover' in title
    assert all('zero-reference' in ln.get_label() for ln in lines(fig.axes[2], 'bound'))


def test_horizons_figure(paper):
    fig = plots.plot_horizons(paper, 'p2', range(1, 9), others=4)
    assert len(fig.axes) == 2
    for T in (1, 5, 8):
        want = closed_loop_costs(paper, FiniteHorizonStrategy(paper, {'p1': 4, 'p2': T}))
        for j, ax in enumerate(fig.axes):
            (cost,) = lines(ax, 'cost')
            np.testing.assert_allclose(cost.get_ydata()[T - 1], want[j])
    (best,) = lines(fig.axes[1], 'best')
    ys = lines(fig.axes[1], 'cost')[0].get_ydata()
    assert best.get_ydata()[0] == pytest.approx(np.min(ys))
    assert lines(fig.axes[0], 'best') == []
    assert len(lines(fig.axes[0], 'equal')) == 1  # T = 4 is in the range
    assert 'varies its own horizon' in fig.axes[1].get_title()
    assert 'fixed at 4' in fig.axes[0].get_title()
    with pytest.raises(GameError, match='--player'):
        plots.plot_horizons(paper, 'nobody', range(1, 3))


def test_save_png_svg_and_bad_suffix(paper, tmp_path):
    fig = plots.plot_gains(paper, range(1, 4))
    assert plots.save(fig, tmp_path / 'g.png') == str(tmp_path / 'g.png')
    check_png(tmp_path / 'g.png')
    plots.save(fig, tmp_path / 'g.SVG')
    check_svg(tmp_path / 'g.SVG')
    with pytest.raises(GameError, match='png, .svg or .pdf'):
        plots.save(fig, tmp_path / 'g.jpg')
    assert not (tmp_path / 'g.jpg').exists()


def test_no_pyplot_and_no_backend_switch(tmp_path):
    code = textwrap.dedent(f"""
        import sys, matplotlib
        before = dict.__getitem__(matplotlib.rcParams, 'backend')
        from lqgame_ros.gamefile import load_game
        from lqgame_ros.plots import plot_gains, save
        save(plot_gains(load_game({str(PAPER)!r}), range(1, 3)), {str(tmp_path / 'g.png')!r})
        assert 'matplotlib.pyplot' not in sys.modules
        assert dict.__getitem__(matplotlib.rcParams, 'backend') == before
    """)
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)
    check_png(tmp_path / 'g.png')


def test_plot_without_matplotlib_is_one_line_and_exit_1(tmp_path):
    """
    A machine without matplotlib.

    ``lqgame plot`` names the missing package, no traceback, exit 1.
    """
    code = textwrap.dedent(f"""
        import sys
        sys.modules['matplotlib'] = None  # import matplotlib... raises ImportError
        from lqgame_ros.cli import main
        sys.exit(main(['plot', 'gains', {str(PAPER)!r}, '--horizons', '1:3',
                       '-o', {str(tmp_path / 'g.png')!r}]))
    """)
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.splitlines() == [
        'lqgame plot: plotting needs matplotlib: pip install matplotlib'], proc.stderr
    assert not (tmp_path / 'g.png').exists()


# --------------------------------------------------------------------------- recorded run

STAGES = 12


def write_recording(path, game, x, u, y, horizons, events=(), beliefs=None):
    """Write a recording of the states ``x``, controls ``u`` and outputs ``y``, without ROS."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from lqgame_ros.bag import BagWriter

    def js(t, frame, names, values):
        msg = JointState()
        msg.header.stamp.sec = t
        msg.header.frame_id = frame
        msg.name = names
        msg.position = [float(v) for v in values]
        return serialize_message(msg)

    def string(data):
        return serialize_message(String(data=data))

    S = len(u)
    clock = iter(range(1_000, 10**12, 1_000))
    with BagWriter(path) as w:
        if beliefs:   # as the recorder keeps them
            w.add_metadata('lqgame_beliefs', {n: dumps_game(m) for n, m in beliefs.items()})
        w.add_topic('/lqgame/game', 'std_msgs/msg/String',
                    {'durability': 'transient_local', 'depth': 1})
        for topic in ('/lqgame/state', '/lqgame/output', '/lqgame/control/p1',
                      '/lqgame/control/p2'):
            w.add_topic(topic, 'sensor_msgs/msg/JointState')
        w.write('/lqgame/game', string(dumps_game(game)), next(clock))
        w.add_topic('/lqgame/hello', 'std_msgs/msg/String',
                    {'durability': 'transient_local', 'depth': 64})
        w.add_topic('/lqgame/status', 'std_msgs/msg/String',
                    {'durability': 'transient_local', 'depth': 64})
        for event in events:
            w.write('/lqgame/status', string(json.dumps(dict(event, run_id='rtest'))),
                    next(clock))
        for name, T in horizons.items():
            hello = json.dumps({'player': name, 'run_id': 'rtest', 'horizon': T})
            w.write('/lqgame/hello', string(hello), next(clock))
        for t in range(1, S + 1):
            w.write('/lqgame/state', js(t, 'plant@rtest', ['x1', 'x2', 'x3'], x[t - 1]),
                    next(clock))
            if t == 3:  # wrong size: the plant rejects it, so the run ignores it
                w.write('/lqgame/control/p1', js(t, 'p1@rtest', ['p1.u1', 'p1.u2'], [9.0, 9.0]),
                        next(clock))
            for i, name in enumerate(game.names):
                w.write(f'/lqgame/control/{name}',
                        js(t, f'{name}@rtest', [f'{name}.u1'], u[t - 1, i:i + 1]), next(clock))
            w.write('/lqgame/output', js(t, 'plant@rtest', ['y1', 'y2'], y[t - 1]), next(clock))
        w.write('/lqgame/state', js(S + 1, 'plant@rtest', ['x1', 'x2', 'x3'], x[S]),
                next(clock))


@pytest.fixture(scope='module')
def bag(tmp_path_factory, paper):
    """Return a recording of the paper game (horizons 3 and 8), written without a ROS graph."""
    pytest.importorskip('rclpy')
    strategy = FiniteHorizonStrategy(paper, {'p1': 3, 'p2': 8})
    tr = simulate(paper, strategy, STAGES)
    path = tmp_path_factory.mktemp('rec') / 'demo'
    write_recording(path, paper, tr.x, tr.u, tr.y, {'p1': 3, 'p2': 8})
    return path, tr


NOISE = 0.05


@pytest.fixture(scope='module')
def noisy_bag(tmp_path_factory, paper):
    """Return a recording of the paper game with process noise (horizons 4 and 2)."""
    pytest.importorskip('rclpy')
    from lqgame_ros.core.noise import Disturbance, simulate_noisy
    horizons = {'p1': 4, 'p2': 2}
    w = Disturbance(paper, NOISE, seed=5).samples(STAGES)
    tr = simulate_noisy(paper, FiniteHorizonStrategy(paper, horizons), w)
    start = {'event': 'start', 'stages': STAGES, 'seed': 5,
             'noise_covariance': (NOISE ** 2 * np.eye(paper.n)).tolist(),
             'x0': paper.x0.tolist(), 'horizons': horizons}
    path = tmp_path_factory.mktemp('rec') / 'noisy'
    write_recording(path, paper, tr.x, tr.u, tr.y, horizons, events=[start])
    return path, tr


def test_run_figure(bag):
    path, tr = bag
    fig = plots.plot_run(path)
    assert len(fig.axes) == 5  # states, controls, costs, y_1, y_2
    ax_x, ax_u, ax_c, ax_y1, ax_y2 = fig.axes
    states = lines(ax_x, 'state')
    assert len(states) == 3
    np.testing.assert_array_equal(states[0].get_xdata(), np.arange(1, STAGES + 2))
    np.testing.assert_allclose(np.column_stack([ln.get_ydata() for ln in states]), tr.x)
    for k, ax in enumerate((ax_y1, ax_y2)):
        (y,) = lines(ax, 'output')
        np.testing.assert_allclose(y.get_ydata(), tr.y[:, k])
        refs = lines(ax, 'reference')
        assert len(refs) == 2
        np.testing.assert_allclose(refs[0].get_ydata(), 1.0)   # l^p1 = [1, 1]
        np.testing.assert_allclose(refs[1].get_ydata(), -1.0)  # l^p2 = [-1, -1]
        assert ax.get_ylabel() == f'$y_{{{k + 1}}}$, $l^i_{{{k + 1}}}$'
    controls = lines(ax_u, 'control')
    # hello ignored
    np.testing.assert_array_equal(controls[0].get_xdata(), np.arange(1, STAGES + 1))
    np.testing.assert_allclose(np.column_stack([ln.get_ydata() for ln in controls]), tr.u)
    costs = lines(ax_c, 'cost')
    np.testing.assert_allclose([ln.get_ydata()[-1] for ln in costs], tr.cost)
    assert all(ax.get_xlabel() == 'stage $t$' for ax in fig.axes)


def test_run_costs_equal_lqgame_evaluate(bag):
    evaluate = pytest.importorskip('lqgame_ros.protocol.evaluate')
    path, tr = bag
    ev = evaluate.evaluate(path, analytic=False)
    fig = plots.plot_run(path)
    assert ev.stages == STAGES
    np.testing.assert_allclose([ln.get_ydata()[-1] for ln in lines(fig.axes[2], 'cost')],
                               [ev.costs[n] for n in ('p1', 'p2')], rtol=1e-12)


def test_cli_run_json(bag, tmp_path, capsys):
    path, tr = bag
    out = tmp_path / 'run.svg'
    assert main(['plot', 'run', str(path), '-o', str(out), '--json']) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload['output'] == str(out) and payload['stages'] == STAGES
    np.testing.assert_allclose([payload['players'][n]['cost'] for n in ('p1', 'p2')], tr.cost)
    check_svg(out)


def _noise_free(game, horizons, x1, stages, models=None):
    """
    Return the noise-free states, controls and outputs, stage by stage from the strategies.

    Player i plays the finite-horizon strategy of its model (``models``, else the game).
    """
    own = [FiniteHorizonStrategy((models or {}).get(n, game), horizons).player(i)
           for i, n in enumerate(game.names)]
    x = np.asarray(x1, dtype=float)
    X, U, Y = [x], [], []
    for t in range(1, stages + 1):
        u = np.concatenate([own[i].control(x, t) for i in range(game.N)])
        U.append(u)
        Y.append(game.C @ x + game.D @ u)
        x = game.A @ x + game.B @ u
        X.append(x)
    return np.array(X), np.array(U), np.array(Y)


def _noise_free_lines(fig):
    ax_x, ax_u, ax_c, *ax_y = fig.axes
    stack = [np.column_stack([ln.get_ydata() for ln in lines(ax, 'noise_free')])
             for ax in (ax_x, ax_u, ax_c)]
    ys = np.column_stack([ln.get_ydata() for ax in ax_y for ln in lines(ax, 'noise_free')])
    return stack[0], stack[1], stack[2], ys


def test_run_reference_is_the_noise_free_run_of_the_profile(noisy_bag, paper):
    path, tr = noisy_bag
    fig, summary = plots.run_figure(path, reference=True)
    x, u, cost, y = _noise_free_lines(fig)
    X, U, Y = _noise_free(paper, {'p1': 4, 'p2': 2}, tr.x[0], STAGES)
    np.testing.assert_allclose(x, X, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(u, U, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(y, Y, rtol=1e-10, atol=1e-12)
    assert np.abs(x - tr.x).max() > NOISE   # the noise moved the recorded run away
    truth = simulate(paper, FiniteHorizonStrategy(paper, {'p1': 4, 'p2': 2}), STAGES,
                     x0=tr.x[0]).cost
    np.testing.assert_allclose(cost[-1], truth, rtol=1e-10)
    np.testing.assert_allclose([summary['reference']['players'][n]['cost'] for n in paper.names],
                               truth, rtol=1e-10)
    assert summary['reference']['horizons'] == {'p1': '4', 'p2': '2'}
    assert not np.allclose([summary['players'][n]['cost'] for n in paper.names], truth)
    for ax in fig.axes:
        assert 'noise-free run, same profile' in ax.get_legend_handles_labels()[1]
    assert summary['title'].endswith('; dotted: the noise-free run, same profile')


def test_run_reference_plays_the_declared_models(tmp_path, paper):
    """With p2 planning on its own model (A scaled by 1.2), the reference is that profile's run."""
    from lqgame_ros.core.belief import MixedProfile, models_of, scaled_model
    from lqgame_ros.core.noise import Disturbance, simulate_noisy
    horizons, beliefs = {'p1': 4, 'p2': 5}, {'p2': scaled_model(paper, 'A', 1.2)}
    w = Disturbance(paper, NOISE, seed=1).samples(STAGES)
    tr = simulate_noisy(paper, MixedProfile(paper, models_of(paper, beliefs), horizons), w)
    write_recording(tmp_path / 'b', paper, tr.x, tr.u, tr.y, horizons, beliefs=beliefs)
    fig, _summary = plots.run_figure(tmp_path / 'b', reference=True)
    x, u, _cost, y = _noise_free_lines(fig)
    X, U, Y = _noise_free(paper, horizons, paper.x0, STAGES, beliefs)
    np.testing.assert_allclose(x, X, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(u, U, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(y, Y, rtol=1e-10, atol=1e-12)
    _X, U_matched, _Y = _noise_free(paper, horizons, paper.x0, STAGES)
    assert np.abs(u - U_matched).max() > 1e-3   # the belief changes the controls


def test_run_reference_of_a_noise_free_run_is_the_run(bag):
    path, tr = bag
    fig, _summary = plots.run_figure(path, reference=True)
    x, u, cost, y = _noise_free_lines(fig)
    np.testing.assert_allclose(x, tr.x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(u, tr.u, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(y, tr.y, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(cost[-1], tr.cost, rtol=1e-10)
    plain, _ = plots.run_figure(path)
    assert not [ln for ax in plain.axes for ln in lines(ax, 'noise_free')]


def test_cli_run_reference_as_pdf(noisy_bag, tmp_path, capsys):
    path, tr = noisy_bag
    out = tmp_path / 'run.pdf'
    assert main(['plot', 'run', str(path), '--reference', '-o', str(out)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0] == f'wrote {out}' and all('(noise-free run: ' in line for line in text[1:])
    assert len(text) == 3 and out.read_bytes()[:5] == b'%PDF-'


# --------------------------------------------------------------------------- CLI

def test_cli_gains_default_output_and_parent_json(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(['plot', '--json', 'gains', str(PAPER), '--horizons', '1:6']) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload['output'] == 'paper_example_gains.png'
    check_png(tmp_path / 'paper_example_gains.png')
    assert payload['horizons'] == [1, 2, 3, 4, 5, 6]
    assert payload['players']['p1']['K_error'] > 0


def test_cli_costs_and_horizons(tmp_path, capsys):
    out = tmp_path / 'c.png'
    assert main(['plot', 'costs', str(ZERO), '--horizons', '2:15', '--gap', '-o', str(out),
                 '--json']) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload['output'] == str(out) and payload['zero_reference'] is True
    assert payload['bound_holds_from'] is not None
    assert payload['players']['p1']['bound_last'] >= payload['players']['p1']['gap_last']
    check_png(out)
    out = tmp_path / 'h.svg'
    assert main(['plot', 'horizons', str(PAPER), '--player', 'p1', '--range', '1:6', '--others',
                 'inf',
                 '-o', str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f'wrote {out}') and 'lowest own cost' in text
    check_svg(out)


@pytest.mark.parametrize('argv, field', [
    (['gains', str(PAPER), '-o', 'x.jpg'], '--output'),
    (['gains', str(PAPER), '-o', 'noext'], '--output'),
    (['costs', str(PAPER), '-o', 'missing_dir/x.png'], '--output'),
    (['gains', str(PAPER), '--horizons', '5:1'], '--horizons'),
    (['costs', str(PAPER), '--horizons', '0:3'], '--horizons'),
    (['horizons', str(PAPER), '--range', 'a:b'], '--range'),
    (['horizons', str(PAPER), '--player', 'p9'], '--player'),
    (['horizons', str(PAPER), '--others', '-3'], '--others'),
    (['run', 'no_such_recording'], 'no_such_recording'),
])
def test_cli_errors_exit_2_one_line(argv, field, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(['plot'] + argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('lqgame plot: error:') and field in err[0]
    assert captured.out == ''
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- errors suggest the
# fix

def _writer(path):
    pytest.importorskip('rclpy')
    from lqgame_ros.bag import BagWriter
    return BagWriter(path)


@pytest.fixture
def bag_without_game(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    path = tmp_path / 'chatter'
    with _writer(path) as w:
        w.add_topic('/chatter', 'std_msgs/msg/String')
        w.write('/chatter', serialize_message(String(data='hello')), 1000)
    return path


@pytest.fixture
def bag_without_stages(tmp_path, paper):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    path = tmp_path / 'empty_run'
    with _writer(path) as w:
        w.add_topic('/lqgame/game', 'std_msgs/msg/String',
                    {'durability': 'transient_local', 'depth': 1})
        w.write('/lqgame/game', serialize_message(String(data=dumps_game(paper))), 1000)
    return path


def _one_error_line(capsys):
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    assert len(err) == 1 and err[0].startswith('lqgame plot: error: '), captured.err
    assert 'Traceback' not in captured.err and captured.out == ''
    return err[0][len('lqgame plot: error: '):]


@pytest.mark.parametrize('argv, message', [
    (['gains', str(PAPER), '--horizons', '0:3'],
     "--horizons: horizons must be positive integers, got '0:3'; horizons start at 1, "
     'e.g. --horizons 1:20, 1:50:5 or 1,2,10'),
    (['costs', str(PAPER), '--horizons', '1,x'],
     "--horizons: expected FIRST:LAST[:STEP] or a comma list of integers, got '1,x'; "
     'e.g. --horizons 1:20, 1:50:5 or 1,2,10'),
    (['gains', str(PAPER), '-o', 'missing_dir/x.png'],
     "--output: directory 'missing_dir' does not exist; create it first (mkdir -p missing_dir)"),
    (['gains', str(PAPER), '-o', 'figure.jpg'],
     "--output: 'figure.jpg': unsupported file type .jpg; end the name in .png, .svg or .pdf, "
     "e.g. --output figure.png"),
    (['horizons', str(PAPER), '--player', 'P1'],
     "--player: unknown player 'P1'; did you mean 'p1'? (the game has p1, p2)"),
])
def test_cli_errors_suggest_the_fix(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(['plot'] + argv) == 2
    assert _one_error_line(capsys) == message
    assert list(tmp_path.iterdir()) == []


def test_cli_unwritable_output_says_what_to_do(tmp_path, capsys):
    target = tmp_path / 'taken.png'
    target.mkdir()  # a directory where the file should go: savefig cannot open it
    assert main(['plot', 'gains', str(PAPER), '--horizons', '1:3', '-o', str(target)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"--output: cannot write '{target}': ")
    assert line.endswith('; check that its directory is writable, or choose another --output')


def test_cli_run_without_game_asks_if_it_is_an_lqgame_recording(bag_without_game, tmp_path,
                                                                capsys):
    assert main(['plot', 'run', str(bag_without_game), '-o', str(tmp_path / 'r.png')]) == 2
    assert _one_error_line(capsys) == (
        f'{bag_without_game}: no game in the recording (neither lqgame metadata nor a '
        '/lqgame/game message); '
        'is it an lqgame recording? `lqgame run GAME --stages S --record DIR` makes one')
    assert not (tmp_path / 'r.png').exists()


def test_cli_run_without_stages_points_to_evaluate(bag_without_stages, tmp_path, capsys):
    assert main(['plot', 'run', str(bag_without_stages), '-o', str(tmp_path / 'r.png')]) == 2
    assert _one_error_line(capsys).endswith(
        'holds no complete stage (output and every control); the run may have ended before stage '
        '1; '
        f'`lqgame evaluate {bag_without_stages}` shows what it holds')


def test_cli_hint_names_real_run_flags():
    """The 'holds no game' hint must be a command line that `lqgame run` accepts."""
    from lqgame_ros.cli import build_parser
    args = build_parser().parse_args(['run', 'GAME', '--stages', '5', '--record', 'DIR'])
    assert (args.stages, args.record) == (5, 'DIR')


@pytest.mark.parametrize('call, match', [
    (lambda g: plots.plot_gains(g, [0, 1, 2]),
     r"^horizons: must be positive integers \(stage counts\), got "
     r"\[0, 1, 2\]; e\.g\. range\(1, 21\) or \[1, 2, 10\]$"),
    (lambda g: plots.plot_costs(g, range(0, 4)), r'got range\(0, 4\); e\.g\. range\(1, 21\)'),
    (lambda g: plots.plot_costs(g, []),
     r'^horizons: is empty; give at least one horizon, e\.g\. range'),
    (lambda g: plots.plot_horizons(g, 'p1', [1.5, 2]), r'^horizons: .*got \[1\.5, 2\]'),
    (lambda g: plots.plot_gains(g, '1:20'), r"got '1:20'; e\.g\. range\(1, 21\)"),
    (lambda g: plots.plot_horizons(g, 'p3', range(1, 3)),
     r"^--player: unknown player 'p3'; the game has p1, p2$"),
])
def test_api_errors_suggest_the_fix(paper, call, match):
    with pytest.raises(GameError, match=match):
        call(paper)


def test_api_horizons_accept_whole_numbers(paper):
    fig = plots.plot_gains(paper, [3.0, '2', np.int64(1), 2])
    (k,) = lines(fig.axes[0], 'K')[:1]
    np.testing.assert_array_equal(k.get_xdata(), [1, 2, 3])


def test_save_bad_suffix_names_the_path_not_a_flag(paper, tmp_path):
    fig = plots.plot_gains(paper, range(1, 3))
    with pytest.raises(GameError,
                       match=r"^path: '.*g\.jpg': unsupported file type \.jpg; end the name in "
                             r'\.png, \.svg or \.pdf, e\.g\. gains\.png$'):
        plots.save(fig, tmp_path / 'g.jpg')


def _simulated_run(info, stages=20):
    from lqgame_ros.core import FiniteHorizonStrategy, simulate
    game = load_game(PAPER).with_horizons({'p1': 3, 'p2': 8})
    traj = simulate(game, FiniteHorizonStrategy(game), stages)
    y = traj.x[:stages] @ game.C.T + traj.u @ game.D.T
    return plots.Run(game, traj.x, y, traj.u, info=info)


def test_run_figure_says_the_outcome_horizons_noise_and_faults():
    faults = [{'player': 'p2', 'stage': t, 'reason': 'late', 'policy': 'hold', 'applied': [0.1]}
              for t in range(5, 21)]
    info = {'outcome': 'completed_with_faults', 'requested': 20, 'horizons': {'p1': 3, 'p2': 8},
            'noise_covariance': (0.01 * np.eye(3)).tolist(), 'seed': 3, 'authenticated': True,
            'faults': faults}
    fig, summary = plots.run_figure(_simulated_run(info))
    head, sub = summary['title'].split('\n')
    assert head == 'paper_example: recorded run, 20 of 20 stages, completed with faults'
    assert sub == ('$T^{\\mathrm{p1}}$ = 3, $T^{\\mathrm{p2}}$ = 8; noise $\\sigma$ = 0.1, seed '
                   '3; '
                   'authenticated')
    spans = [p for ax in fig.axes for p in ax.patches if p.get_gid() == 'fault']
    assert len(spans) == len(fig.axes)   # the one range, on every panel
    x0 = spans[0].get_x() if hasattr(spans[0], 'get_x') else spans[0].get_xy()[0][0]
    width = spans[0].get_width() if hasattr(spans[0], 'get_width') else None
    assert x0 == 4.5 and width in (16.0, None)
    labels = fig.axes[2].get_legend_handles_labels()[1]
    assert 'p2 missed (hold)' in labels
    interrupted = dict(info, outcome='', faults=[], noise_covariance=None, authenticated=False,
                       requested=200)
    _fig, summary = plots.run_figure(_simulated_run(interrupted, 43))
    assert summary['title'] == ('paper_example: recorded run, 43 of 200 stages, interrupted at 43 '
                                'of 200\n$T^{\\mathrm{p1}}$ = 3, $T^{\\mathrm{p2}}$ = 8; no noise')


def test_figures_save_as_pdf(tmp_path):
    fig, _ = plots.run_figure(_simulated_run({'requested': 20}))
    path = plots.save(fig, tmp_path / 'run.pdf')
    assert open(path, 'rb').read(5) == b'%PDF-'
