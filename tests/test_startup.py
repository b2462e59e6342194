"""
The command line starts without the heavy modules.

``lqgame --help``, ``--version``, ``init`` and argument errors must not import
numpy, scipy, matplotlib or rclpy; each case runs in a fresh interpreter and
reads ``sys.modules`` after ``main`` returns. Start-up times are figures in
``python -m lqgame_ros.benchmarks --only startup``, not assertions here.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ('numpy', 'scipy', 'matplotlib', 'rclpy')

PROBE = '''
import json, sys
argv = json.loads(sys.argv[1])
from lqgame_ros.cli import main
try:
    code = main(argv)
except SystemExit as exc:
    code = exc.code
with open(sys.argv[2], 'w') as fh:
    json.dump({'code': code,
               'modules': sorted(m for m in sys.modules if m.split('.')[0] in %r)}, fh)
''' % (HEAVY,)


def _env():
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    return env


def probe(tmp_path, argv):
    """Run ``lqgame ARGV`` in a fresh interpreter: ``(exit code, heavy modules, out, err)``."""
    report = tmp_path / 'report.json'
    proc = subprocess.run([sys.executable, '-c', PROBE, json.dumps(argv), str(report)],
                          capture_output=True,
                          text=True, timeout=120, cwd=tmp_path, env=_env())
    assert report.exists(), proc.stderr
    data = json.loads(report.read_text())
    return data['code'], data['modules'], proc.stdout, proc.stderr


@pytest.mark.parametrize('argv,code', [
    (['--help'], 0),
    (['--version'], 0),
    (['run', '--help'], 0),
    (['plot', 'costs', '--help'], 0),
    (['domain', '--help'], 0),
    (['init', 'fresh_game'], 0),
    (['init', 'fresh_game.yaml'], 0),
    (['init', '9lives'], 2),                                        # bad NAME: a GameError
    (['slove', 'g.yaml'], 2),                                       # unknown command
    (['solve'], 2),                                                 # missing arguments
    (['solve', 'g.yaml', '-T', '3', '--jsn'], 2),                   # misspelt option
    (['run', 'g.yaml', '--stages', 'ten'], 2),                      # bad value
    (['replay', 'bag', '--rate', 'fast'], 2),
    (['plot', 'gains', 'g.yaml', '--horizons', '1:5', '--ouput', 'x.png'], 2),
], ids=lambda v: ' '.join(v) if isinstance(v, list) else str(v))
def test_light_commands_import_no_heavy_module(tmp_path, argv, code):
    got, modules, out, err = probe(tmp_path, argv)
    assert got == code, err
    assert modules == [], f'lqgame {" ".join(argv)} imported {modules}'
    if code == 2:
        assert len(err.splitlines()) == 1 and 'Traceback' not in err, err
    if argv[0] == 'init' and code == 0:
        assert (tmp_path / out.strip()).is_file()


def test_a_command_that_solves_still_loads_its_modules(tmp_path):
    """The probe sees imports: ``lqgame limit`` does load scipy (and stays ROS-free)."""
    got, modules, out, err = probe(tmp_path, ['limit', str(ROOT / 'config' / 'paper_example.yaml'),
                                              '--json'])
    assert got == 0, err
    assert 'numpy' in modules and 'scipy' in modules and 'rclpy' not in modules
    assert json.loads(out)['converged'] is True


@pytest.mark.parametrize('code,absent', [
    ('import lqgame_ros', HEAVY),
    ('import lqgame_ros.core', HEAVY),
    ('from lqgame_ros.core import GameError, parse_horizon', ('scipy', 'matplotlib', 'rclpy')),
    ('from lqgame_ros.core.errors import GameError, did_you_mean', HEAVY),
    ('from lqgame_ros.gamefile import load_game; load_game(%r)'
     % str(ROOT / 'config' / 'paper_example.yaml'),
     ('scipy', 'matplotlib', 'rclpy')),
    (
        'import lqgame_ros.cli.run, lqgame_ros.cli.plot, lqgame_ros.cli.gap, '
        'lqgame_ros.cli.experiment', HEAVY),
    ('import lqgame_ros.launcher', HEAVY),
    # the plant and the recorder solve nothing: no scipy before they are ready (the players need
    # it)
    ('import lqgame_ros.runtime.plant, lqgame_ros.runtime.recorder', ('scipy', 'matplotlib')),
    ('import lqgame_ros.protocol.recording, lqgame_ros.protocol.events',
     ('scipy', 'matplotlib', 'rclpy')),
])
def test_imports_load_only_what_they_use(code, absent):
    check = (f'import sys; {code}; '
             f'print(sorted(m for m in sys.modules if m.split(".")[0] in {absent!r}))')
    proc = subprocess.run([sys.executable, '-c', check], capture_output=True, text=True,
                          timeout=120, env=_env())
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == '[]', f'{code}: {proc.stdout.strip()}'


def test_lazy_core_names_are_the_real_ones():
    """``lqgame_ros.core``'s lazy exports exist and are the defining modules' objects."""
    import lqgame_ros.core as core
    from lqgame_ros.core import errors, riccati, solver_errors
    assert core.solve_fne is riccati.solve_fne
    assert core.SolverError is errors.SolverError is solver_errors.SolverError
    assert all(getattr(core, name) is not None for name in core.__all__)
    assert set(core.__all__) <= set(dir(core))
    with pytest.raises(AttributeError):
        core.no_such_name  # noqa: B018
