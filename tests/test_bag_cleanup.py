"""A recording that never started leaves nothing behind that would block writing it again."""

import os
import subprocess
import textwrap

import pytest

from runtime_helpers import PY, ROOT

from lqgame_ros.bag import BagError, BagWriter, open_bag


def test_a_writer_closed_with_nothing_in_it_removes_what_it_created(tmp_path):
    out = tmp_path / 'runs' / 'deep' / 'rec'
    with BagWriter(out) as writer:
        assert (out / 'metadata.yaml').is_file() and writer.mcap_path.is_file()
    assert not (tmp_path / 'runs').exists()          # the directories it made, too
    with BagWriter(out) as writer:                   # the same directory again: not blocked
        writer.add_topic('/lqgame/status', 'std_msgs/msg/String')
    assert open_bag(out).message_counts == {'/lqgame/status': 0}


def test_an_existing_empty_directory_stays(tmp_path):
    out = tmp_path / 'mine'
    out.mkdir()
    BagWriter(out).close()
    assert out.is_dir() and list(out.iterdir()) == []


def test_discard_after_topics_removes_the_files_and_nothing_else(tmp_path):
    parent = tmp_path / 'runs'
    parent.mkdir()
    (parent / 'other.txt').write_text('keep me')
    writer = BagWriter(parent / 'rec')
    writer.add_topic('/lqgame/state', 'sensor_msgs/msg/JointState')
    writer.discard()
    writer.discard()                                 # idempotent
    writer.close()                                   # and final
    assert sorted(p.name for p in parent.iterdir()) == ['other.txt']
    with pytest.raises(BagError, match='closed'):
        writer.add_topic('/lqgame/status', 'std_msgs/msg/String')


def test_a_writer_that_fails_to_start_leaves_nothing(tmp_path, monkeypatch):
    from lqgame_ros import bag

    def broken(self, info):
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(bag.BagWriter, '_write_info', broken)
    with pytest.raises(OSError, match='No space left'):
        BagWriter(tmp_path / 'new' / 'rec')
    assert not (tmp_path / 'new').exists()


def test_a_used_directory_is_still_refused(tmp_path):
    with BagWriter(tmp_path / 'rec') as writer:
        writer.add_topic('/lqgame/status', 'std_msgs/msg/String')
    with pytest.raises(BagError, match='already exists and is not an empty directory'):
        BagWriter(tmp_path / 'rec')
    assert open_bag(tmp_path / 'rec').topics == {'/lqgame/status': 'std_msgs/msg/String'}


# The recorder node as `lqgame-recorder` starts it, with sensor_msgs' definitions made unfindable:
# its start-up fails after the writer has created the recording and added the std_msgs topics.
FAILING_RECORDER = textwrap.dedent('''
    import sys
    from lqgame_ros import resources
    found = resources.share_dirs
    resources.share_dirs = lambda package='lqgame_ros': (
        [] if package == 'sensor_msgs' else found(package))
    from lqgame_ros.runtime.recorder import main
    sys.exit(main(['lqgame-recorder', '--ros-args', '-p', 'output:=' + sys.argv[1]]))
''')


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_a_recorder_that_fails_at_start_leaves_nothing_that_blocks_a_rerun(tmp_path):
    from lqgame_ros.launcher import allocate_domain, child_env
    out = tmp_path / 'runs' / 'rec'
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path / 'logs')
        env['PYTHONPATH'] = os.pathsep.join([str(ROOT), env.get('PYTHONPATH', '')])
        proc = subprocess.run([PY, '-c', FAILING_RECORDER, str(out)], capture_output=True,
                              text=True, env=env,
                              timeout=50, start_new_session=True)
    assert proc.returncode == 2, proc.stderr
    assert 'sensor_msgs/msg/JointState: no .msg file' in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr, proc.stderr
    assert not (tmp_path / 'runs').exists()
    with BagWriter(out) as writer:                   # what a rerun does first: not blocked
        writer.add_topic('/lqgame/status', 'std_msgs/msg/String')
