"""
Which node's exit ends a run, decided by the launcher without starting any process.

ROS-free.
"""

import pytest

from runtime_helpers import PAPER

from lqgame_ros.launcher import Launch
from lqgame_ros.protocol import wire


class _Proc:
    """A stand-in for a node's Popen: ``None`` while it runs, else its exit code."""

    def __init__(self, code=None):
        self.returncode = code

    def poll(self):
        return self.returncode


@pytest.mark.parametrize('name, code, started, done, fails', [
    # the recorder closed the recording after 'done' with a stream short of its last stage (exit 3)
    (wire.RECORDER_NODE, wire.EXIT_FAULTS, True, True, False),
    # before the plant's end: a failure
    (wire.RECORDER_NODE, wire.EXIT_FAULTS, True, False, True),
    (wire.RECORDER_NODE, 1, True, True, True),                   # a crash loses the recording
    (wire.RECORDER_NODE, 0, True, True, False),
    ('lqgame_player_p1', 0, True, True, False),                  # players leave on 'done'
    # mid-run: the plant's on_timeout decides
    ('lqgame_player_p1', -9, True, False, False),
    # during the handshake: it blocks the start
    ('lqgame_player_p1', -9, False, False, True),
])
def test_which_exit_ends_a_run(tmp_path, name, code, started, done, fails):
    launch = Launch(PAPER, 10)
    launch.result_file = str(tmp_path / 'result.json')
    launch.procs = {wire.PLANT_NODE: _Proc(), name: _Proc(code)}
    launch.started, launch.plant_done = started, done
    assert (launch._failed_node() == (name, code)) == fails
    assert fails or launch._failed_node() is None
