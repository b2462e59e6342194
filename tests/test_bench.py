"""
Smoke tests of the benchmarks (``python -m lqgame_ros.benchmarks``).

Every section runs at tiny sizes and returns rows of the documented shape. Never a timing
assertion: figures are for the report.
"""

import json
import math
import sys

import pytest

from lqgame_ros import benchmarks as bench

pytestmark = pytest.mark.usefixtures('compiled_kernels')  # their subprocesses load the cache

KEYS = {'section', 'case', 'ours_us', 'reference_us', 'ratio', 'note'}


def _check(rows, section_prefix, count=None):
    assert rows, 'no rows'
    if count is not None:
        assert len(rows) == count
    for r in rows:
        assert KEYS <= set(r), r
        assert r['section'].startswith(section_prefix)
        assert isinstance(r['case'], str) and isinstance(r['note'], str)
        for k in ('ours_us', 'reference_us', 'ratio'):
            assert isinstance(r[k], float) or isinstance(r[k], int)


def test_main_writes_markdown_and_json(tmp_path):
    assert bench.main(['--only', 'sweep', '--out', str(tmp_path)]) == 0
    data = json.loads((tmp_path / 'results.json').read_text())
    assert {'date', 'cpu', 'numpy'} <= set(data['meta'])
    from lqgame_ros.core import _jit
    # numpy, and compiled with numba
    _check(data['rows'], '3 sweep', 2 if _jit.available() else 1)
    md = (tmp_path / 'results.md').read_text()
    assert md.startswith('Benchmarks, ') and '| section | case |' in md and '3 sweep' in md


def test_unknown_section_is_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(['--only', 'nope'])
    assert exc.value.code == 2


def test_core_sections_run_small():
    rows = []
    bench.bench_scaling(rows, ns=(3,), Ns=(2,), ms=(1,))
    from lqgame_ros.core import _jit
    _check(rows, '2 scaling', 2 if _jit.available() else 1)   # numpy, and compiled with numba
    rows = []
    bench.bench_nnash(rows)  # one 'skipped' row without quantecon
    _check(rows, '4 limit')
    if rows[0]['case'] != 'skipped':
        assert all('max |K - (-F)|' in r['note'] for r in rows)


def test_latency_compute_path_without_ros():
    rows = []
    bench.bench_latency(rows, horizons=(2, 5), count=20, node=False)
    _check(rows, '5 player step', 4)
    assert all(math.isfinite(r['reference_us']) and r['reference_us'] > 0 for r in rows)
    assert {r['case'] for r in rows} == {'T=2 constant reference', 'T=5 constant reference',
                                         'T=2 time-varying reference',
                                         'T=5 time-varying reference'}


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_ros_sections_run_small():
    pytest.importorskip('rclpy')
    rows = []
    bench.bench_latency(rows, horizons=(3,), count=20)
    _check(rows, '5 player step', 2)
    assert all(math.isfinite(r['ours_us']) for r in rows), [r['note'] for r in rows]
    rows = []
    bench.bench_lockstep(rows, stages=30, roundtrips=100, repeat=1, players=(2, 4),
                         executors=('single',))
    # the raw round trip, then N=2 and N=4, each without and with a recording
    _check(rows, '6 lockstep', 5)
    assert rows[0]['per_second'] > 0
    assert all(r['per_second'] > 0 for r in rows[1:]), [r['note'] for r in rows]
    rows = []
    bench.bench_recorder(rows, stages=200, burst_stages=200, executors=('events', 'single'))
    _check(rows, '7 recorder', 3)  # flat out with each executor, then paced with the first
    assert [r['r_executor'] for r in rows] == ['events', 'single', 'events']
    assert rows[2]['r_sent'] == 800 and rows[2]['r_recorded'] > 0


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_live_section_runs_small():
    """The live view's row: the ratio, and the CPU a stage of each part beside its bound."""
    pytest.importorskip('rclpy')
    pytest.importorskip('foxglove')
    from lqgame_ros.benchmarks import live

    rows = []
    # enough stages that the plant reports several between S/5 and 4S/5 (its CPU window)
    live.bench_live(rows, stages=5000, repeat=1, nices=(0,))
    _check(rows, '14 live view', 1)
    row = rows[0]
    if 'not measured' in row['note']:
        pytest.skip(row['note'])
    assert row['per_second'] > 0 and row['reference_per_second'] > 0
    assert set(row['cpu_us_per_stage']) == {'run alone', 'run beside the watcher', 'watcher',
                                            'client'}
    assert all(v > 0 for v in row['cpu_us_per_stage'].values()), row['cpu_us_per_stage']
    assert 0 < row['cpu_bound'] <= 1 and f'at most {row["cpu_bound"]:.2f}' in row['note']


@pytest.mark.parametrize('wall,cpu,cores,bound', [
    (300.0, 400.0, 2, 1.0),     # the CPU fits in what the run leaves idle
    (300.0, 800.0, 2, 0.75),    # a stage needs 400 us of 2 cores
    (300.0, 600.0, 1, 0.5),
])
def test_live_cpu_bound(wall, cpu, cores, bound):
    from lqgame_ros.benchmarks.live import cpu_bound

    assert cpu_bound(wall, cpu, cores) == pytest.approx(bound, rel=1e-12)


def test_benchmarks_find_the_shipped_games_as_installed_packages_do(monkeypatch, tmp_path):
    """Shipped configs come from lqgame_ros.resources, not from paths relative to the checkout."""
    from lqgame_ros import resources
    from lqgame_ros.benchmarks import games
    assert games.shipped('paper_example.yaml') == str(resources.config_path('paper_example.yaml'))
    monkeypatch.setattr(games, 'config_path', lambda name: None)
    with pytest.raises(FileNotFoundError, match='paper_example.yaml: not found'):
        games.shipped('paper_example.yaml')


def test_python_m_benchmarks_runs(tmp_path):
    import subprocess
    import sys
    res = subprocess.run([sys.executable, '-m', 'lqgame_ros.benchmarks', '--only', 'sweep',
                          '--out', str(tmp_path)],
                         capture_output=True, text=True, timeout=200)
    assert res.returncode == 0, res.stderr
    assert '3 sweep' in (tmp_path / 'results.md').read_text()


def test_analysis_rows_run_small():
    rows = []
    from lqgame_ros.benchmarks import analysis
    analysis.bench_horizons(rows, cases=(('paper_example.yaml', 3, 2.0),), repeat=1)
    _check(rows, '12 horizon-selection game', 1)
    rows = []
    analysis.bench_gap_sweep(rows, T=5, repeat=1)
    _check(rows, '13 gap sweep', 1)


def test_compare_table_puts_both_sides_and_every_run_side_by_side():
    from lqgame_ros.benchmarks import compare
    figures = {'lqgame --help': {'unit': 'ms', 'better': 'lower', 'base': [300.0, 340.0, 320.0],
                                 'now': [150.0, 170.0, 160.0]}}
    block = compare.markdown(figures, [1.0, 2.5], 'abc1234', 'def5678')
    assert 'commit abc1234 (before) and def5678 (now)' in block and 'load average 1.0-2.5' in block
    row = next(line for line in block.splitlines() if line.startswith('| lqgame --help'))
    assert row == ('| lqgame --help (ms, lower is better) | 320.0 | 160.0 | 0.50 '
                   '| 300.0, 340.0, 320.0 | 150.0, 170.0, 160.0 |')


def test_compare_exports_a_commit_without_touching_the_repository(tmp_path):
    import subprocess
    from lqgame_ros.benchmarks import compare
    if subprocess.run(['git', '-C', str(compare.ROOT), 'rev-parse', 'HEAD'],
                      capture_output=True).returncode != 0:
        pytest.skip('not a git checkout')
    status = subprocess.run(['git', '-C', str(compare.ROOT), 'status', '--porcelain'],
                            capture_output=True, text=True).stdout
    short = compare.export('HEAD', tmp_path)
    assert short and (tmp_path / 'lqgame_ros' / 'benchmarks' / '__init__.py').is_file()
    assert subprocess.run(['git', '-C', str(compare.ROOT), 'status', '--porcelain'],
                          capture_output=True, text=True).stdout == status


@pytest.mark.ros
@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='/proc')
def test_startup_phases_cover_the_run_and_the_floor_from_start_to_exit():
    from lqgame_ros.benchmarks import startup
    from lqgame_ros.benchmarks.floor import FLOOR_PHASES
    from lqgame_ros.benchmarks.phases import PHASES
    r = startup.run_start(repeat=1, spawns=('fork',))
    run, floor = r['fork_phases'], r['floor_phases']
    assert tuple(run) == PHASES and tuple(floor) == FLOOR_PHASES
    # every phase ends after it starts (process start times have the kernel's 10 ms ticks)
    assert all(v >= -0.011 for v in run.values()) and all(v >= 0 for v in floor.values()), r
    assert math.isclose(sum(run.values()), r['fork']['run_s'], rel_tol=1e-6)
    assert math.isclose(sum(floor.values()), r['floor_s'], rel_tol=1e-6)
    rows = [startup._breakdown_row(r, 1, 0.0)]
    _check(rows, 'start-up', 1)
    assert all(f'{name} ' in rows[0]['note'] for name in PHASES + FLOOR_PHASES)
