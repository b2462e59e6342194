"""
Ctrl-C on the documented command lines is an interruption.

"interrupted", exit 130, recording kept.
"""

import os
import re
import signal
import subprocess
import sys
import time

import pytest

from runtime_helpers import ROOT, assert_gone

from lqgame_ros.protocol.evaluate import evaluate

pytestmark = pytest.mark.ros

README = ROOT / 'README.md'


def _readme_external_player_line():
    """Return the README's one-liner that backgrounds ``lqgame run`` beside an external player."""
    lines = [line for line in README.read_text().splitlines()
             if line.startswith("lqgame domain -- bash -c 'lqgame run")
             and '--external-player' in line]
    assert len(lines) == 1, lines
    return lines[0]


def _wait_for(predicate, proc, what):
    """Wait until ``predicate()`` (the command must still run): the condition, not a time."""
    while not predicate():
        assert proc.poll() is None, f'the command ended before {what}: {proc.communicate()}'
        time.sleep(0.1)


@pytest.mark.timeout(300)
def test_ctrl_c_on_the_readme_external_player_line_is_an_interruption(tmp_path):
    """
    The backgrounded run takes Ctrl-C (a shell's ``cmd &`` ignores SIGINT).

    No fault reported.
    """
    line = _readme_external_player_line()
    record, logs = tmp_path / 'rec', tmp_path / 'logs'
    long_run = line.replace('--stages 60', f'--stages 100000 --rate 20 --record {record} '
                                           f'--log-dir {logs}', 1)
    assert long_run != line
    bin_dir = tmp_path / 'bin'
    bin_dir.mkdir()
    (bin_dir / 'lqgame').write_text(f'#!/bin/sh\nexec {sys.executable} -m lqgame_ros.cli "$@"\n')
    (bin_dir / 'lqgame').chmod(0o755)
    env = dict(os.environ, PATH=f'{bin_dir}:{os.environ["PATH"]}',
               PYTHONPATH=f'{ROOT}:{os.environ.get("PYTHONPATH", "")}')
    env.pop('LQGAME_LEASED_DOMAIN_ID', None)
    # its own process group, as a terminal's foreground job: Ctrl-C is SIGINT to all of it
    proc = subprocess.Popen(['bash', '-c', long_run], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        plant_log = logs / 'lqgame_plant.log'
        _wait_for(lambda: plant_log.exists()
                  and ': starting' in plant_log.read_text(errors='replace'),
                  proc, 'the run started')
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=240)   # the run holds the pipes until it has ended
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    said = re.search(r'^lqgame run: interrupted: (\d+) of 100000 stages, interrupted', err, re.M)
    assert said, err
    assert 'lqgame run: fault:' not in err, err  # a player the Ctrl-C stopped is no fault
    ev = evaluate(record)   # finalised, and holding the stages the run says it played
    # finalised; it holds the stages played, but the last one's messages may not all have reached
    # the recorder before its SIGTERM (seen under load: 1 played, 0 complete in the recording)
    assert not ev.truncated and int(said.group(1)) - 1 <= ev.stages <= int(said.group(1))
    # the plant's own word: 'aborted' when the stopped p2 missed a stage before its SIGTERM came
    assert ev.outcome in ('interrupted', 'aborted')
    pids = [int(p) for p in re.findall(r'pid (\d+)', out)]
    assert_gone(pids)
