"""
Experiment specs (ROS-free).

One validator, one line per error (``<key>: <fact>; <fix>``, exit 2), the grid of cells, the
results files and the heatmap from rows.
"""

import csv
import json
import math

import pytest
import yaml

from lqgame_ros import cli
from lqgame_ros.experiment import (CellQueue, Fault, SpecError, cells, finished_rows, load_spec,
                                   write_heatmap, write_results)

from pathlib import Path

PAPER = Path(__file__).resolve().parents[1] / 'config' / 'paper_example.yaml'
BASE = {'game': str(PAPER), 'stages': 60, 'horizons': {'p1': [3, 8], 'p2': [3, 8]},
        'output': 'out'}


def spec_of(tmp_path, **changes):
    data = {**BASE, **changes}
    data = {k: v for k, v in data.items() if v is not None}
    path = tmp_path / 'spec.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize('changes, message', [
    ({'stagse': 60}, "stagse: is no spec key; did you mean 'stages'?"),
    ({'horizons': None}, 'horizons: is required; give player -> list of horizons'),
    ({'stages': 0}, 'stages: must be a positive integer, got 0; e.g. stages: 60'),
    ({'horizons': {'p3': [1]}}, 'horizons.p3: names no player; the game has p1, p2'),
    ({'horizons': {'P1': [1]}},
     "horizons.P1: names no player; did you mean 'p1'? (the game has p1, p2)"),
    ({'horizons': {'p1': [3, 3]}},
     'horizons.p1: repeats a horizon (3, 3); give each horizon once'),
    ({'horizons': {'p1': [0]}}, 'horizons.p1[0]: must be a positive integer or "inf", got 0'),
    ({'horizons': {'p1': []}}, 'horizons.p1: is an empty list; give at least one value'),
    ({'seeds': [1, -2]}, 'seeds[1]: must be an integer >= 0, got -2; e.g. seeds: [1, 2, 3]'),
    ({'noise': [-0.1]}, 'noise[0]: a standard deviation must be >= 0, got -0.1'),
    ({'noise': [[0.1, 0.2]]}, 'noise[0]:'),
    ({'on_timeout': ['hodl']},
     "on_timeout[0]: must be one of abort, hold, zero, got 'hodl'; did you mean 'hold'?"),
    ({'faults': [{'player': 'p2', 'stage': 100}]},
     'faults[0].stage: must be an integer in 1..60 (the stages), got 100'),
    ({'faults': [{'player': 'p9', 'stage': 5}]},
     "faults[0].player: must name a player, got 'p9'; the game has p1, p2"),
    ({'faults': [{'player': 'p2', 'stage': 5, 'acton': 'kill'}]},
     "faults[0].acton: is no fault key; did you mean 'action'?"),
    ({'faults': [{'player': 'p2', 'stage': 5, 'action': 'stop'}]},
     'faults[0].action: must be kill or pause'),
    ({'faults': [{'player': 'p2', 'stage': 5, 'seconds': 2}]},
     'faults[0].seconds: is only for action: pause'),
    ({'timeout_s': -1},
     'timeout_s: must be a positive number of seconds, got -1; seconds to wait for each control, '
     'e.g. timeout_s: 10'),
    ({'executor': 'multi'}, 'executor: must be one of single, events'),
    ({'jobs': 0}, 'jobs: must be a positive integer, got 0'),
    ({'run_timeout_s': 'soon'}, "run_timeout_s: must be a positive number of seconds, got 'soon'"),
    ({'game': 'paper_exampel'}, "game: paper_exampel: no such file"),
])
def test_bad_specs_exit_2_with_one_line(tmp_path, capsys, changes, message):
    path = spec_of(tmp_path, **changes)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert str(info.value).startswith(message), str(info.value)
    assert cli.main(['experiment', str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith('lqgame experiment: error: ' + message) and err.count('\n') == 1, err
    assert 'Traceback' not in err


def test_compose_passes_through_to_the_launcher(tmp_path):
    spec = load_spec(spec_of(tmp_path, compose=True))
    assert spec.run_options['compose'] is True
    with pytest.raises(SpecError, match='^compose: '):
        load_spec(spec_of(tmp_path, compose='yes'))


def test_not_a_mapping_and_bad_yaml(tmp_path):
    path = tmp_path / 'spec.yaml'
    path.write_text('- 1\n- 2\n')
    with pytest.raises(SpecError, match='^spec: must be a mapping'):
        load_spec(path)
    path.write_text('game: [1\n')
    with pytest.raises(SpecError, match='not valid YAML at line'):
        load_spec(path)
    with pytest.raises(SpecError, match='no such file'):
        load_spec(tmp_path / 'missing.yaml')


def test_the_grid_is_every_combination_in_a_fixed_order(tmp_path):
    spec = load_spec(spec_of(tmp_path, seeds=[1, 2], noise=[0.05], on_timeout=['hold'],
                             faults=[None, {'player': 'p2', 'stage': 10, 'action': 'pause',
                                            'seconds': 0.5}],
                             horizons={'p1': [3, 'inf']}))
    grid = cells(spec)
    assert len(grid) == 2 * 1 * 2 * 2  # p1 (3, inf) x p2 (the game file's 20) x seeds x faults
    assert [c.horizon_map for c in grid[::4]] == [{'p1': 3, 'p2': 20}, {'p1': math.inf, 'p2': 20}]
    assert grid[1].fault == Fault('p2', 10, 'pause', 0.5)
    assert len({c.key() for c in grid}) == len(grid) and len({c.slug() for c in grid}) == len(grid)
    assert grid[1].slug() == 'p1-3_p2-20_seed1_noise0.05_hold_pause0.5s-p2-at-10'
    assert spec.output == str(tmp_path / 'out')  # relative to the spec


def _fake_rows(spec):
    rows = []
    for k, c in enumerate(cells(spec)):
        rows.append({'cell': c.slug(), **json.loads(c.key()), 'outcome': 'completed', 'ok': True,
                     'stages': 60,
                     'faults': [], 'costs': {'p1': 30.0 + k, 'p2': 10.0 + 2 * k},
                     'analytic_costs': {'p1': 31.0, 'p2': 11.0}, 'gap': {'p1': 0.1, 'p2': 0.01},
                     'epsilon': 0.1 * (k + 1), 'expected_costs': {}, 'wall_s': 1.0,
                     'record': None})
    return rows


def test_results_files_and_heatmap_from_rows(tmp_path):
    spec = load_spec(spec_of(tmp_path))
    (tmp_path / 'out').mkdir()
    rows = _fake_rows(spec)
    write_results(spec, rows, {'runs_per_minute': 12.0})
    data = json.loads((tmp_path / 'out' / 'results.json').read_text())
    assert [r['costs'] for r in data['runs']] == [r['costs'] for r in rows]
    with open(tmp_path / 'out' / 'results.csv', newline='') as fh:
        table = list(csv.DictReader(fh))
    assert [float(r['cost_p2']) for r in table] == [10.0, 12.0, 14.0, 16.0]
    assert [(r['T_p1'], r['T_p2']) for r in table] == [('3', '3'), ('3', '8'), ('8', '3'),
                                                       ('8', '8')]
    png = write_heatmap(spec, rows)
    assert Path(png).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    one = load_spec(spec_of(tmp_path, horizons={'p1': [3], 'p2': [8]}))
    assert write_heatmap(one, _fake_rows(one)) is None  # one profile: nothing to map


def test_help_lists_the_command():
    parser = cli.build_parser()
    assert 'experiment' in parser.commands.choices


def test_a_worker_takes_the_cell_that_keeps_its_players(tmp_path):
    spec = load_spec(spec_of(tmp_path))
    queue = CellQueue(cells(spec))
    assert queue.take({}).horizon_map == {'p1': 3, 'p2': 3}  # nothing up: grid order
    assert queue.take({'p1': 8, 'p2': 8}).horizon_map == {'p1': 8, 'p2': 8}
    # keeps both, though later
    assert queue.take({'p1': 8, 'p2': 3}).horizon_map == {'p1': 8, 'p2': 3}
    assert queue.take({'p1': 9, 'p2': 9}).horizon_map == {'p1': 3, 'p2': 8}
    queue.close()
    assert queue.take({}) is None


def test_only_rows_whose_recording_evaluates_are_finished(tmp_path):
    spec = load_spec(spec_of(tmp_path))
    out = tmp_path / 'out'
    out.mkdir()
    rows = _fake_rows(spec)
    rows[0]['record'] = str(out / 'runs' / 'missing')
    (out / 'runs').mkdir()
    (out / 'runs' / 'empty').mkdir()
    rows[1]['record'] = str(out / 'runs' / 'empty')
    write_results(spec, rows, {})
    assert finished_rows(str(out)) == {}
    (out / 'results.json').write_text('{not json')
    assert finished_rows(str(out)) == {}


def test_runs_at_once_never_share_an_inherited_domain(monkeypatch):
    """Inside `lqgame domain --` every run leases its own domain (the parent's is one)."""
    from lqgame_ros.experiment.cell import own_domains
    from lqgame_ros.launcher import LEASE_ENV, inherited_domain
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    monkeypatch.setenv(LEASE_ENV, '42')
    assert inherited_domain() == 42
    with own_domains():
        assert inherited_domain() is None
    assert inherited_domain() == 42


def test_a_pool_lends_its_held_domain_to_its_runs():
    """A worker's kept players stay on its leased domain; its runs take that domain as held."""
    from lqgame_ros.launcher.errors import RunConfigError
    from lqgame_ros.launcher import allocate_domain
    from lqgame_ros.launcher.domain import lease_domain, lend_domain
    lease = allocate_domain()
    try:
        with pytest.raises(RunConfigError, match='in use by another lqgame run'):
            lease_domain(lease.domain_id)
        with lend_domain(lease) as domain:
            run_lease = lease_domain(domain)
            assert run_lease.domain_id == lease.domain_id
            run_lease.release()   # the run's end: the pool keeps the lease
        with pytest.raises(RunConfigError):
            lease_domain(lease.domain_id)
    finally:
        lease.release()


def test_faults_are_ranges_in_the_tables(tmp_path):
    """A player dead from stage 21 of 60 is one range in the row and the CSV, not 40 faults."""
    from lqgame_ros.experiment.cell import fault_texts
    faults = [{'player': 'p2', 'stage': t, 'reason': 'timeout', 'policy': 'hold'}
              for t in range(21, 61)] + [{'player': 'p1', 'stage': 5, 'reason': 'timeout',
                                         'policy': 'hold'}]
    lines = fault_texts(faults)
    assert len(lines) == 2 and any(line.startswith('p2 missed stages 21-60 (40 stages')
                                   for line in lines), lines
    spec = load_spec(spec_of(tmp_path))
    (tmp_path / 'out').mkdir()
    rows = _fake_rows(spec)
    rows[0].update(faults=faults, fault_ranges=lines)
    write_results(spec, rows, {})
    with open(tmp_path / 'out' / 'results.csv', newline='') as fh:
        first = next(csv.DictReader(fh))
    assert first['faults'] == '41' and first['fault_ranges'] == '; '.join(lines)
