r"""
Every shell command printed in README.md and docs/*.md runs as printed and exits 0.

What counts as a command:

* a ```sh or ```bash block is one script: its lines run in order in one bash with ``set -e``, so a
  block with ``cmd &`` ... ``wait`` is what one terminal does;
* in a ```console block, each line after a ``$ `` prompt (continued by a trailing ``\``) is a
  command; the lines after it are its printed output and are not run.

Blocks of one document run in order in one working directory of their own (a temporary directory
holding links to the checkout's ``config/`` and ``examples/``), so a command that uses what an
earlier one wrote (``lqgame plot run runs/paper`` after ``lqgame run ... --record runs/paper``)
finds it, and nothing is written into the checkout. The whole document runs on one ROS domain
leased by :func:`lqgame_ros.launcher.isolated_domain` (LOCALHOST discovery). In the shell:

* ``lqgame`` is ``<this interpreter> -m lqgame_ros.cli``, ``python``/``python3`` this interpreter,
  with this checkout first on ``PYTHONPATH``;
* ``make demo`` runs the checkout's Makefile recipe (``make -f ROOT/Makefile``) with this
  interpreter as ``PY`` and the venv bootstrap left out (``STAMP=``); any other target (``make
  test``) is a dry run (``make -n``): the suite cannot run itself;
* ``source .venv/bin/activate`` reads a stand-in that puts those commands first on ``PATH``.

docs/workspace.md's blocks are run by tests/test_workspace.py, in a colcon workspace;
:func:`test_workspace_commands_are_the_ones_test_workspace_runs` checks that it runs each of them.
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time

import pytest

from runtime_helpers import assert_gone, ROOT, stop_processes

pytestmark = pytest.mark.ros

DOCS = ['README.md'] + sorted(str(p.relative_to(ROOT)) for p in (ROOT / 'docs').glob('*.md'))
# documents whose blocks another test runs, as they need an environment of their own
ELSEWHERE = {'docs/workspace.md': ROOT / 'tests' / 'test_workspace.py'}
SLOW_DOCS = {'README.md'}
FENCE = re.compile(r'^```(\w*)[^\n]*\n(.*?)^```', re.M | re.S)
RUNNABLE = ('sh', 'bash', 'console')
BLOCK_TIMEOUT = 300
# what a document's commands leave in its working directory: proof that they did their work
LEAVES = {
    'README.md': ['runs/demo-*/metadata.yaml', 'figure1.png', 'figure2.png', 'figure2_gap.png',
                  'my_game.yaml',
                  'runs/my_game/metadata.yaml', 'sweep.json', 'gap.png', 'horizons.png',
                  'runs/paper/metadata.yaml',
                  'runs/noisy/metadata.yaml', 'logs/noisy/key.hex', 'runs/nodes/metadata.yaml',
                  'run.png'],
}
# after a document's commands, in its working directory: JSON whose keys docs/cli.md must name
JSON_AFTER = {
    'README.md': {'evaluate': 'lqgame evaluate runs/noisy --key-file logs/noisy/key.hex --json',
                  'run': 'lqgame run config/paper_example.yaml --stages 5 --noise 0.1 --record '
                         'runs/json --json'},
}


def blocks(doc):
    """``[(line number, language, text)]`` of every fenced block of ``doc``."""
    text = (ROOT / doc).read_text(encoding='utf-8')
    return [(text.count('\n', 0, m.start()) + 1, m.group(1), m.group(2))
            for m in FENCE.finditer(text)]


def console_commands(text):
    r"""Return the commands of a ```console block: each ``$ `` line and its ``\`` continuations."""
    commands, current = [], None
    for line in text.splitlines():
        if current is not None:
            current.append(line)
        elif line.startswith('$ '):
            current = [line[2:]]
        else:
            continue
        if not line.endswith('\\'):
            commands.append('\n'.join(current))
            current = None
    assert current is None, f'unterminated continuation: {current}'
    return commands


def scripts(doc):
    """``[(line number, script)]``: what the shell runs for ``doc``, in order."""
    out = []
    for line, lang, text in blocks(doc):
        if lang in ('sh', 'bash'):
            out.append((line, text))
        elif lang == 'console':
            out.extend((line, command) for command in console_commands(text))
    return out


def command_lines(doc):
    """Every non-empty line of the runnable blocks of ``doc`` (comments after ``#`` dropped)."""
    lines = []
    for _line, script in scripts(doc):
        for raw in script.splitlines():
            code = raw.split(' #', 1)[0].strip()
            if code and not code.startswith('#'):
                lines.append(code)
    return lines


def _write(path, text, mode=0o755):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    path.chmod(mode)


def shell_env(work):
    """
    Return the working directory's stand-ins.

    See the module docstring; and the environment to run in.
    """
    bindir = work / '.venv' / 'bin'
    py = sys.executable
    _write(bindir / 'lqgame', f'#!/bin/sh\nexec "{py}" -m lqgame_ros.cli "$@"\n')
    for name in ('python', 'python3'):
        _write(bindir / name, f'#!/bin/sh\nexec "{py}" "$@"\n')
    _write(bindir / 'dask', f'#!/bin/sh\nexec "{py}" -m dask "$@"\n')   # docs/experiments.md
    real_path = os.environ.get('PATH', '/usr/bin:/bin')
    make = shutil.which('make', path=real_path)
    assert make, 'no make on PATH'
    _write(bindir / 'make', f'''#!/bin/sh
for target in "$@"; do
  case "$target" in demo) ;; *) exec "{make}" -n -f "{ROOT}/Makefile" PY="{py}" STAMP= "$@";; esac
done
exec "{make}" -f "{ROOT}/Makefile" PY="{py}" STAMP= "$@"
''')
    _write(bindir / 'activate', f'PATH="{bindir}:$PATH"; export PATH\n', mode=0o644)
    for name in ('config', 'examples'):
        (work / name).symlink_to(ROOT / name)
    env = dict(os.environ)
    env.update(PATH=f'{bindir}{os.pathsep}{real_path}', OPENBLAS_NUM_THREADS='1',
               OMP_NUM_THREADS='1',
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get('PYTHONPATH')])),
               ROS_LOG_DIR=str(work / 'ros_logs'), PYTHONUNBUFFERED='1')
    env.pop('MAKEFLAGS', None)
    env.pop('MAKELEVEL', None)
    return env


def run_script(script, work, env, where):
    proc = subprocess.Popen(['bash', '-e', '-o', 'pipefail', '-c', script], cwd=work, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=BLOCK_TIMEOUT)
    except subprocess.TimeoutExpired:
        stop_processes([proc])
        out, err = proc.communicate()
        pytest.fail(
            f'{where}: still running after {BLOCK_TIMEOUT} '
            f's:\n{script}\n{out[-2000:]}\n{err[-2000:]}')
    finally:
        stop_processes([proc])   # what the script left in its process group
    # a killed `dask worker`'s nanny may take a moment to reap its worker process
    assert_gone([proc.pid], within=30)
    assert proc.returncode == 0, (f'{where}: exit {proc.returncode}\n$ {script}\n--- '
                                  f'stdout\n{out[-3000:]}'
                                  f'\n--- stderr\n{err[-3000:]}')
    return out


@pytest.mark.parametrize('doc', [pytest.param(d, marks=[pytest.mark.slow] if d in SLOW_DOCS
                                              else [])
                                 for d in DOCS if d not in ELSEWHERE])
@pytest.mark.timeout(900)
def test_every_printed_command_runs(doc, tmp_path, record_property):
    from lqgame_ros.launcher import isolated_domain

    todo = scripts(doc)
    if not todo:
        pytest.skip(f'{doc} prints no shell command')
    work = tmp_path / 'work'
    work.mkdir()
    env = shell_env(work)
    started = time.monotonic()
    with isolated_domain() as domain:
        env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                   LQGAME_LEASED_DOMAIN_ID=os.environ['LQGAME_LEASED_DOMAIN_ID'])
        env.pop('ROS_LOCALHOST_ONLY', None)
        for line, script in todo:
            run_script(script, work, env, f'{doc}:{line}')
        printed = {command: run_script(line, work, env, f'{doc}, after: {line}')
                   for command, line in JSON_AFTER.get(doc, {}).items()}
    seconds = time.monotonic() - started
    for pattern in LEAVES.get(doc, []):
        assert list(work.glob(pattern)), f'{doc}: its commands wrote no {pattern}'
    for command, out in printed.items():
        missing = undocumented(actual_keys(json.loads(out), {'p1', 'p2'}),
                               documented_keys(command))
        assert not missing, f'docs/cli.md, lqgame {command}: undocumented JSON keys {missing}'
    record_property('seconds', round(seconds, 1))
    print(f'{doc}: {len(todo)} blocks or commands in {seconds:.1f} s')


def test_readme_figures_and_plots_are_runnable_commands():
    """
    Every ``lqgame plot`` line of the README is in a block the test above runs.

    Figure 2 is the paper's example.
    """
    shown = [line for _n, lang, text in blocks('README.md') for line in text.splitlines()
             if 'lqgame plot ' in line]
    runnable = command_lines('README.md')
    assert shown, 'README.md shows no lqgame plot command'
    for line in shown:
        code = line.removeprefix('$ ').split(' #', 1)[0].strip()
        assert code in runnable, f'README.md shows {code!r} outside a runnable block'
    assert any(line.startswith('lqgame plot costs config/paper_example.yaml') for line in runnable)
    assert any(line.startswith('lqgame plot gains config/paper_example.yaml') for line in runnable)
    assert 'make demo' in ' '.join(runnable) and 'make test' in ' '.join(runnable)


def test_workspace_commands_are_the_ones_test_workspace_runs():
    """
    Each command of docs/workspace.md's shell blocks is one that tests/test_workspace.py runs.

    Named in a ``doc_has`` call, or a line of the node block it starts line by line.
    """
    source = ELSEWHERE['docs/workspace.md'].read_text()
    named = set(re.findall(r"doc_has\('([^']*)'\)", source))
    for line in command_lines('docs/workspace.md'):
        node_block = line.startswith(('lqgame-', 'export PARAMS=', 'lqgame domain -- bash -c'))
        assert (
            line in named or node_block
        ), f'docs/workspace.md: {line!r} is not run by test_workspace.py'


def _options(parser, prefix):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _options(sub, f'{prefix} {name}')
        elif action.option_strings and not isinstance(action, argparse._HelpAction):
            for option in action.option_strings:
                yield prefix, option


def test_every_cli_option_is_in_the_reference():
    """docs/cli.md has a section for every command and names each of its options."""
    from lqgame_ros.cli import build_parser

    text = (ROOT / 'docs' / 'cli.md').read_text(encoding='utf-8')
    sections = {m.group(1): m.start() for m in re.finditer(r'^#+ `(lqgame[^`]*)`', text, re.M)}
    ends = sorted(sections.values()) + [len(text)]
    body = {name: text[start:ends[ends.index(start) + 1]] for name, start in sections.items()}
    parser = build_parser()
    missing = []
    for command, option in _options(parser, 'lqgame'):
        if command == 'lqgame':
            continue   # --version, --log-level: named in the introduction
        section = body.get(command)
        if section is None:
            missing.append(f'section {command}')
        elif not re.search(rf'(`|, ){re.escape(option)}[ ,`]', section):
            missing.append(f'{command} {option}')
    assert not missing, f'docs/cli.md lacks: {missing}'


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    """The README's ```python blocks run as printed (in a temporary directory with the configs)."""
    code = [text for _n, lang, text in blocks('README.md') if lang == 'python']
    assert code, 'README.md shows no Python'
    (tmp_path / 'config').symlink_to(ROOT / 'config')
    monkeypatch.chdir(tmp_path)
    for text in code:
        exec(compile(text, 'README.md', 'exec'), {})
    assert (tmp_path / 'two_tanks.yaml').is_file()


# JSON objects whose keys are data (reasons, topics, event kinds, stages), documented as one entry
FREE_FORM = ('rejected', 'refused', 'events', 'message_counts', 'duplicates', 'gap_failures',
             'notes')


def documented_keys(command):
    """
    Return the key paths of the JSON tables in docs/cli.md's section of ``lqgame COMMAND``.

    In a row's first cell, ```a.b.c```, ```.d``` names ``a.b.c`` and its sibling ``a.b.d``.
    """
    text = (ROOT / 'docs' / 'cli.md').read_text(encoding='utf-8')
    start = text.index(f'### `lqgame {command}`')
    end = text.find('\n### ', start + 1)
    keys = set()
    for row in re.findall(r'^\| (.+?) \| .* \|$', text[start:end if end > 0 else None], re.M):
        last = None
        for item in re.findall(r'`([^`]+)`', row):
            if item.startswith('.') and last:
                item = last.rsplit('.', 1)[0] + item
            if re.fullmatch(r'[\w<>]+(\.[\w<>]+)*', item):
                keys.add(item)
                last = item
    return keys


def actual_keys(obj, names, prefix=''):
    """Key paths of a JSON object, with player and node names as ``<name>`` and ``<node>``."""
    out = set()
    if isinstance(obj, dict):
        for key, value in obj.items():
            key = '<name>' if key in names else '<node>' if key.startswith('lqgame_') else key
            path = f'{prefix}.{key}' if prefix else key
            out.add(path)
            if key not in FREE_FORM:
                out |= actual_keys(value, names, path)
    return out


def undocumented(actual, documented):
    parents = {d.rsplit('.', k)[0] for d in documented for k in range(1, d.count('.') + 1)}
    return sorted(k for k in actual if k not in documented and k not in parents)


JSON_COMMANDS = {
    'solve': ['config/paper_example.yaml', '--horizon', '20'],
    'limit': ['config/paper_example.yaml'],
    'sweep': ['config/paper_example.yaml', '--horizons', '1:5'],
    'gap': ['config/three_players.yaml'],
    'horizons': ['config/paper_example.yaml', '--range', '1:3', '--with-inf'],
    'bound': ['config/paper_example_zero_reference.yaml', '--horizon', 'p1=10', '--horizon',
              'p2=10'],
}


@pytest.mark.parametrize('command', sorted(JSON_COMMANDS))
def test_every_json_key_is_in_the_reference(command):
    """Each key ``lqgame COMMAND --json`` prints is in docs/cli.md's table for that command."""
    out = subprocess.run([sys.executable, '-m', 'lqgame_ros.cli', command, *JSON_COMMANDS[command],
                          '--json'],
                         cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert out.returncode == 0, out.stderr
    names = {'p1', 'p2', 'p3'}
    missing = undocumented(actual_keys(json.loads(out.stdout), names), documented_keys(command))
    assert not missing, f'docs/cli.md, lqgame {command}: undocumented JSON keys {missing}'
