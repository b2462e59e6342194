"""
The numbers docs/ states about results, computed from the program.

README.md and docs/analysis.md have theirs in tests/test_analysis_numbers.py;
docs/benchmarks.md holds measured timings, which are no claims about
results. Each number here is computed by the program (the core, the
command line, the protocol's rules) and must appear in its document as the
program prints it, so a change that moves one fails until the document says
the new one. Documents wrap lines: they are compared with their whitespace
runs made single spaces.
"""

import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from runtime_helpers import cli_json, cli_main, ROOT

from lqgame_ros.cli import main
from lqgame_ros.core import FiniteHorizonStrategy, limit_fne, make_game, simulate, solve_fne
from lqgame_ros.core import theorem1_bound
from lqgame_ros.gamefile import load_game, loads_game
from lqgame_ros.protocol.lockstep import Lockstep, Sink

PAPER = load_game(ROOT / 'config' / 'paper_example.yaml')


def doc(name):
    """
    Return a document of docs/ with every run of whitespace one space.

    Parameters
    ----------
    name : str
        The file name in docs/.

    Returns
    -------
    str

    """
    return ' '.join((ROOT / 'docs' / name).read_text(encoding='utf-8').split())


class Log(Sink):
    """A plant's sink that keeps its log lines."""

    def __init__(self):
        self.lines = []

    def log(self, level, text):
        self.lines.append(text)


def faults_of_a_player_lost_at(stage, stages):
    """
    Play the paper example in the plant's loop with p2 silent from ``stage`` on (hold).

    Parameters
    ----------
    stage : int
        The first stage p2 does not answer.
    stages : int
        The run's stages.

    Returns
    -------
    tuple of (list of dict, list of str)
        The plant's fault events and its log lines.

    """
    now = [0.0]
    sink = Log()
    plant = Lockstep(PAPER, stages, sink, timeout_s=1.0, on_timeout='hold',
                     clock=lambda: now[0])
    strategy = FiniteHorizonStrategy(PAPER, [pl.horizon for pl in PAPER.players])
    plant.start()
    while plant.running:
        t, x = plant.t, plant.x
        for i in (0, 1) if t < stage else (0,):
            pl = strategy.player(i)
            plant.accept(i, t, pl.K @ x + pl.offset(t))
        if t >= stage:
            now[0] += 2.0
            plant.supervise()
    return plant.faults, sink.lines


def test_the_fault_line_of_a_player_lost_at_stage_24(tmp_path):
    """protocol.md and cli.md: p2 missed stages 24-100 under hold, its last control applied."""
    faults, lines = faults_of_a_player_lost_at(24, 100)
    (line,) = [text for text in lines if text.startswith('p2 missed stages')]
    head = '; '.join(line.split('; ')[:2])
    assert head == 'p2 missed stages 24-100 (77 stages, timeout); hold applied [-1.08]'
    assert f'`{head}; ...`' in doc('protocol.md')          # the plant's log line
    from lqgame_ros.cli.run import run_fault_lines
    log = tmp_path / 'lqgame_player_p2.log'
    log.write_text('')
    (said,) = run_fault_lines(faults, {'lqgame_player_p2': -9}, (), str(tmp_path))
    assert said.endswith(str(log))
    assert f'`lqgame run: fault: {said[:-len(str(log))]}...`' in doc('cli.md')


def test_an_experiment_rows_fault_range():
    """experiments.md: a player killed at stage 20 of 60 under hold is one range."""
    from lqgame_ros.experiment.cell import fault_texts
    faults, _ = faults_of_a_player_lost_at(21, 60)
    (text,) = fault_texts(faults)
    assert re.sub(r'\[[^]]*\]$', '[...]', text) == \
        'p2 missed stages 21-60 (40 stages, timeout); hold applied [...]'
    assert f'(`{text[:-len("[-1.08]")]}[...]`)' in doc('experiments.md')


def test_the_stated_theorem1_bound_fails_where_the_proofs_holds():
    """numerics.md, errata 2: the scalar game whose gap exceeds the stated bound."""
    game = make_game([[0.7]], [[0.5]], [
        dict(name='p1', B=[[1.0]], D=[[0.0]], Q=[[1.0]], R={'p1': 1.0, 'p2': 0.1},
             discount=0.7),
        dict(name='p2', B=[[0.1]], D=[[0.0]], Q=[[4.0]], R={'p1': 0.1, 'p2': 4.0},
             discount=0.9)], x0=[1.0])
    tb = theorem1_bound(game, [3, 3])
    assert tb.applicable and tb.zero_reference and tb.lam + tb.b * tb.epsilon < 1

    def cost(k):      # closed form of a stationary scalar feedback u = k x, x_1 = 1
        f = 0.7 + 1.0 * k[0] + 0.1 * k[1]
        return [0.5 * (q * 0.25 + r1 * k[0] ** 2 + r2 * k[1] ** 2) / (1 - d * f * f)
                for q, r1, r2, d in ((1.0, 1.0, 0.1, 0.7), (4.0, 0.1, 4.0, 0.9))]
    k3 = FiniteHorizonStrategy(game, [3, 3]).K[:, 0]
    gap = abs(cost(k3)[1] - cost(limit_fne(game).K[:, 0])[1])
    assert tb.gap[1] == pytest.approx(gap, rel=1e-9)
    assert tb.bound[1] < gap <= tb.bound_proof[1]
    text = doc('numerics.md')
    assert (f"p2's gap `|J~^2 - J^2|` is {gap:.3e}, above the stated bound {tb.bound[1]:.3e}; "
            f"the proof's bound is {tb.bound_proof[1]:.3e}.") in text
    assert 'at `T^1 = T^2 = 3`' in text
    readme = ' '.join((ROOT / 'README.md').read_text(encoding='utf-8').split())
    assert 'its bound can fall short: [docs/numerics.md, errata]' in readme
    assert tb.stated_falls_short == (1,)


def test_lqgame_bound_says_when_the_stated_bound_falls_short(tmp_path, capsys):
    """The scalar game of errata 2: a warning with the proof's bound; the paper's example: none."""
    from lqgame_ros.gamefile import dumps_game
    game = make_game([[0.7]], [[0.5]], [
        dict(name='p1', B=[[1.0]], D=[[0.0]], Q=[[1.0]], R={'p1': 1.0, 'p2': 0.1},
             discount=0.7),
        dict(name='p2', B=[[0.1]], D=[[0.0]], Q=[[4.0]], R={'p1': 0.1, 'p2': 4.0},
             discount=0.9)], x0=[1.0], name='short')
    path = tmp_path / 'short.yaml'
    path.write_text(dumps_game(game))
    out = cli_json(capsys, 'bound', path, '--horizon', 'p1=3', '--horizon', 'p2=3')
    assert [p['stated_bound_holds'] for p in out['players'].values()] == [True, False]
    (line,) = out['warnings']
    assert line.startswith('p2: the gap 7.020e-03 exceeds Theorem 1\'s stated bound 5.447e-03; '
                           'the bound of its proof, 9.444e-03, holds'), line
    code, text, err = cli_main(capsys, 'bound', path, '--horizon', 'p1=3', '--horizon', 'p2=3')
    assert code == 0 and "(above the stated bound; the proof's bound is 0.009444)" in text
    assert err == f'lqgame bound: warning: {line}\n'
    paper = cli_json(capsys, 'bound', ROOT / 'config' / 'paper_example_zero_reference.yaml',
                     '--horizon', 'p1=10', '--horizon', 'p2=10')
    assert paper['warnings'] == [] and all(
        p['stated_bound_holds'] for p in paper['players'].values())


def test_a_slowly_contracting_limit_matches_the_dare():
    """numerics.md: P* equals scipy's DARE to 1e-12 where a step shrinks the error by 0.97."""
    d = 0.99
    game = make_game([[0.99, 0.0], [0.0, 0.99]], np.eye(2), [
        dict(name='p', B=[[0.01], [0.02]], D=[[0.0], [0.0]], Q=np.eye(2), R={'p': 1.0},
             discount=d)])
    X = solve_discrete_are(math.sqrt(d) * game.A, math.sqrt(d) * game.B, np.eye(2), np.eye(1))
    far, nearer = (np.linalg.norm(solve_fne(game, T).P[0] - X) for T in (200, 201))
    rate = nearer / far                        # the recursion's step from T = 200 to 201
    assert f'{rate:.2f}' == '0.97'
    lim = limit_fne(game)
    assert lim.converged
    assert np.linalg.norm(lim.P[0] - X) <= 1e-12 * np.linalg.norm(X)
    assert 'DARE to 1e-12 relative where each step shrinks the distance to P* by a factor ' \
        f'of only {rate:.2f}' in doc('numerics.md')


def test_when_the_compiled_path_is_loaded(monkeypatch):
    """numerics.md: from 10^4 stages of a small game, from 8e9 work of a larger one."""
    from lqgame_ros.core import _jit
    monkeypatch.setenv('LQGAME_ROS_JIT', '1')
    monkeypatch.setattr(_jit, '_kernel', None)          # numba not loaded in this process yet
    monkeypatch.setattr(_jit, 'available', lambda: True)
    small = SimpleNamespace(n=3, M=2, N=2)
    assert not _jit.use_for(small, 9999) and _jit.use_for(small, 10 ** 4)
    large = SimpleNamespace(n=100, M=4, N=4)
    assert _jit.use_for(large, 2000) and not _jit.use_for(large, 1900)
    text = doc('numerics.md')
    assert f'(n+1 and M at most {_jit.MAX_SIZE})' in text
    assert f'for a small game from 10^{round(math.log10(_jit.MIN_STAGES))} stages' in text
    assert f'summed over the stages >= {_jit.MIN_WORK:.0e}'.replace('e+09', 'e9') in text
    assert '2000 stages at n = 100, N = 4' in text


def test_the_firewall_ports_of_four_processes_on_domain_5():
    """reliability.md: the RTPS ports of domain 5 with participants 0..3."""
    from lqgame_ros.launcher.ports import RTPS_DOMAIN_GAIN, RTPS_PORT_BASE, domain_ports
    first = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * 5
    unicast = sorted(first + off + 2 * k for k in range(4) for off in (10, 11))
    assert unicast == list(range(unicast[0], unicast[-1] + 1))
    assert set(unicast) | {first, first + 1} <= set(domain_ports(5))
    assert (f'domain 5 needs UDP {first}, {first + 1} and {unicast[0]} to {unicast[-1]} open'
            in doc('reliability.md'))


@pytest.mark.parametrize('spec, key', [
    ('stagse: 60\nhorizons: {p1: [3]}\n', 'stagse'),
    ('stages: 60\nhorizons: {P1: [3]}\n', 'horizons.P1'),
    ('stages: 60\nhorizons: {p1: [3]}\nrate_hz: 30\n'
     'faults: [{player: p2, stage: 100, action: kill}]\n', 'faults[0].stage'),
])
def test_the_bad_spec_lines(capsys, tmp_path, spec, key):
    """experiments.md: each printed refusal is the command's line (cut where it says ...)."""
    path = tmp_path / 'spec.yaml'
    path.write_text('game: paper_example\noutput: out\n' + spec)
    assert main(['experiment', str(path)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f'lqgame experiment: error: {key}: ')
    text = (ROOT / 'docs' / 'experiments.md').read_text(encoding='utf-8')
    (shown,) = [s for s in text.splitlines() if s.startswith(f'lqgame experiment: error: {key}:')]
    cut = ', ...)'
    assert line.startswith(shown[:-len(cut)]) if shown.endswith(cut) else line == shown


def test_the_recording_names_of_cells():
    """experiments.md: the names of a noisy faulted cell and of a belief cell."""
    from lqgame_ros.experiment.spec import cells, parse_spec
    base = {'game': 'paper_example', 'stages': 60, 'horizons': {'p1': [3], 'p2': [8]},
            'output': 'out'}
    noisy = parse_spec(dict(base, seeds=[7], noise=[0.05], on_timeout=['hold'], rate_hz=30,
                            faults=[{'player': 'p2', 'stage': 20, 'action': 'kill'}]),
                       base=str(ROOT))
    belief = parse_spec(dict(base, beliefs={'p2': ['config/paper_example_p2_belief.yaml']}),
                        base=str(ROOT))
    (a,), (b,) = cells(noisy), cells(belief)
    text = doc('experiments.md')
    assert f'(`{a.slug()}`,' in text
    assert f"`{b.slug().replace('paper_example_p2_belief', '<file stem>')}`" in text


def test_the_watch_address_refusal(capsys):
    """live.md: the one line of an address that is not this host's (TEST-NET-1)."""
    assert main(['watch', '--foxglove', '192.0.2.1:8765']) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line in (ROOT / 'docs' / 'live.md').read_text(encoding='utf-8').splitlines()


def test_a_diverging_cost_in_g_style():
    """cli.md: the %g example is 20 stages of A = 3I, B = 0 (tests/test_ill_posed.py)."""
    from test_ill_posed import DIVERGING
    from lqgame_ros.cli.util import fmt_cost
    game = loads_game(DIVERGING)
    cost = simulate(game, FiniteHorizonStrategy(game, [3, 5]), 20).cost[0]
    assert fmt_cost(cost) == '2.886326e+17' and f'(`{fmt_cost(cost)}`) from 1e7 on' in doc(
        'cli.md')
    assert fmt_cost(9.9e6) == '9900000.000000'


def test_the_protocols_counts_are_the_codes():
    """protocol.md: flow-control numbers, the run id and the metadata records."""
    from lqgame_ros.protocol import wire
    from lqgame_ros.protocol.codec import new_run_id
    from lqgame_ros.protocol.lockstep import FAULT_WINDOW, MIN_WINDOW
    text = doc('protocol.md')
    assert f'after every {wire.PROGRESS_EVERY}th output it writes' in text
    assert f'whose history keeps the last {wire.STATUS_DEPTH}' in text
    assert f'more than {FAULT_WINDOW} of the run\'s fault events are not written, and goes ' \
        f'on once at most {FAULT_WINDOW // 2} are' in text
    assert f'W is 0 (no flow control) or at least {MIN_WINDOW}' in text
    run_id = new_run_id()
    assert f'`{run_id[0]}` + {len(run_id) - 1} hex digits' in text
    sources = ''.join(f.read_text() for f in (ROOT / 'lqgame_ros').rglob('*.py'))
    written = set(re.findall(r"add_metadata\('(\w+)'", sources))
    section = text[text.index('## Recordings'):text.index('## Exit codes')]
    tabled = set(re.findall(r'\| `(\w+)` \|', section))
    assert tabled == written and len(written) == 5
    assert 'five MCAP metadata records, each always written' in section


def test_the_pins_the_workspace_page_names():
    """workspace.md: the mcap versions it installs by hand are requirements.txt's."""
    pins = dict(re.findall(r'^(mcap(?:-ros2-support)?)==(\S+)$',
                           (ROOT / 'requirements.txt').read_text(), re.M))
    assert len(pins) == 2
    assert ('pip install ' + ' '.join(f'{k}=={v}' for k, v in pins.items())) in doc(
        'workspace.md')


def test_the_numerics_thresholds_are_the_codes():
    """numerics.md, reliability.md: stated thresholds against the constants that decide them."""
    from lqgame_ros import gamefile
    from lqgame_ros.core import closedloop, riccati
    text = doc('numerics.md')
    assert f'player by player on n x n blocks from n = {riccati._SPLIT_N}' in text
    assert f'(states up to {closedloop._KRON_MAX - 1};' in text
    assert riccati.RCOND_SINGULAR == 1e3 * np.finfo(float).eps and '`1e3 * eps`' in text
    mib = gamefile.MAX_GAME_BYTES / 2 ** 20
    assert mib == int(mib) and f'{int(mib)} MiB at most' in doc('reliability.md')


@pytest.mark.parametrize('kind', ['plant', 'player', 'recorder'])
def test_the_node_parameter_blocks_are_the_nodes_help(capsys, kind):
    """cli.md: each node's parameters block is what ``lqgame-<kind> --help`` prints."""
    import importlib
    from lqgame_ros.protocol import wire
    module = importlib.import_module(wire.NODE_MODULES[kind])
    assert module.main([f'lqgame-{kind}', '--help']) == 0
    printed = capsys.readouterr().out
    text = (ROOT / 'docs' / 'cli.md').read_text(encoding='utf-8')
    assert f'```text\n{printed}```' in text, f'docs/cli.md: paste lqgame node {kind} --help'


def test_the_limits_failures_and_tolerances_are_the_codes():
    """numerics.md, cli.md: the stated limits of the diagnostics, from the code applying them."""
    import inspect
    from lqgame_ros.core import limit, riccati
    from lqgame_ros.launcher import lease
    from lqgame_ros.protocol import evaluate
    text = doc('numerics.md')
    extra = inspect.signature(limit._polish).parameters['extra'].default
    assert f'(at most {extra} more steps)' in text
    grows = make_game([[2.0]], [[1.0]], [dict(name='p', B=[[0.0]], D=[[0.0]], Q=[[1.0]],
                                              R={'p': 1.0}, discount=1.0)])
    failure = limit_fne(grows).failure
    bound = re.search(r'max \|P\| > (\S+) at', failure).group(1)
    assert f'(max \\|P\\| > {bound}: an unstable mode' in text

    def stated(pattern, document):
        return float(re.search(pattern, document).group(1))
    assert stated(r'below `(\S+)` a `LinAlgWarning`', text) == riccati.RCOND_WARN
    assert stated(r'than `(\S+) \* \(1 \+ max \|u\^i_t\|\)`', text) == evaluate.DEVIATION_RTOL
    assert stated(r'rounding level \(relative (\S+)\)', doc('cli.md')) == evaluate.DEVIATION_RTOL
    assert f'a free one in {lease.MIN_DOMAIN_ID}..{lease.MAX_DOMAIN_ID}' in doc('cli.md')


def test_every_test_the_documents_cite_exists():
    """docs/: a cited ``test_x.py::test_y`` (``...``: its start) is a test of that file."""
    cited = set()
    for path in sorted((ROOT / 'docs').glob('*.md')):
        text = path.read_text(encoding='utf-8')
        cited |= {(path.name, f, t) for f, t in
                  re.findall(r'(test_\w+\.py)(?:::(\w+)(?:\.\.\.)?)?', text)}
    assert len(cited) >= 20
    for name, file, test in cited:
        source = ROOT / 'tests' / file
        assert source.exists(), f'docs/{name} cites tests/{file}'
        if test:
            assert re.search(rf'^def {test}', source.read_text(), re.M), \
                f'docs/{name} cites {file}::{test}'


def test_the_experiment_and_live_defaults_are_the_codes():
    """experiments.md, live.md: the defaults and periods they state, from the constants."""
    from lqgame_ros.experiment import spec
    from lqgame_ros.launcher.config import PROGRESS_PERIOD_S
    from lqgame_ros.live.server import BACKLOG
    text = doc('experiments.md')
    assert f'(the plant reports its stage every {PROGRESS_PERIOD_S:g} s)' in text
    assert f"bound on one run's wall time (default {spec.RUN_TIMEOUT_S:g})" in text
    assert f'leased ROS domain (default {spec.DEFAULT_JOBS};' in text
    assert f'SDK keeps up to {BACKLOG} messages for each client' in doc('live.md')


def test_the_plants_defaults_in_protocol_md_are_its_parameters():
    """protocol.md, Timeouts and policies: each default is the plant's declared one."""
    from lqgame_ros.protocol.auth import KEY_BYTES
    from lqgame_ros.protocol.codec import RUN_ID_RE
    from lqgame_ros.runtime.plant import PARAMETERS
    text = (ROOT / 'docs' / 'protocol.md').read_text(encoding='utf-8')
    section = text[text.index('| parameter (plant) | default |'):]
    rows = dict(re.findall(r'^\| `(\w+)` \| `?([^`|]+?)`? \|', section[:section.index('\n\n')],
                           re.M))
    declared = {p.name: p.default for p in PARAMETERS}
    assert len(rows) == 7
    for name, shown in rows.items():
        want = declared[name]
        assert (shown == want if isinstance(want, str) else float(shown) == want), name
    flat = doc('protocol.md')
    assert f'makes a {KEY_BYTES}-byte random key' in flat
    assert f'({2 * KEY_BYTES} hex digits' in flat
    assert RUN_ID_RE.pattern.endswith('{1,64}') and 'A run id is 1-64 characters' in flat
