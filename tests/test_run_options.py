"""The run options of authentication and noise (RunConfig), ROS-free: what the nodes get, and refusals."""

import os

import pytest

from runtime_helpers import PAPER

from lqgame_ros.launcher.errors import RunConfigError
from lqgame_ros.core.noise import parse_noise
from lqgame_ros.launcher import RunConfig
from lqgame_ros.protocol.auth import write_key_file


@pytest.mark.parametrize('noise, text', [
    (0.05, '0.05'), ('0.05', '0.05'), ([0.1, 0.2, 0.3], '[0.1,0.2,0.3]'), ('0.1,0.2,0.3', '0.1,0.2,0.3'),
    ([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]], '[1.0,0.0,0.0,0.0,2.0,0.0,0.0,0.0,3.0]'),
])
def test_noise_reaches_the_plant_in_a_form_it_reads(noise, text):
    cfg = RunConfig(PAPER, 10, noise=noise, seed=4)
    params = cfg.plant_params('result.json', 'r1')
    assert params['noise'] == text and params['seed'] == '4'
    import yaml
    value = yaml.safe_load(text)  # how ROS reads -p noise:=<text>
    assert parse_noise(value, 3).cov.shape == (3, 3)


@pytest.mark.parametrize('noise, fragment', [
    (-1.0, 'noise'), ([0.1, 0.2], 'noise'), ('a,b', 'noise'), ([[1.0, 2.0, 0], [0, 1.0, 0], [0, 0, 1.0]], 'noise'),
])
def test_bad_noise_is_refused_before_the_run(noise, fragment):
    with pytest.raises(RunConfigError) as err:
        RunConfig(PAPER, 10, noise=noise)
    assert str(err.value).startswith(f'{fragment}: ') and '\n' not in str(err.value)


def test_key_file_options(tmp_path):
    assert not RunConfig(PAPER, 10).authenticated and RunConfig(PAPER, 10, authenticate=True).authenticated
    key = tmp_path / 'run.key'
    write_key_file(key)
    cfg = RunConfig(PAPER, 10, key_file=key)
    assert cfg.authenticated
    for params in (cfg.plant_params('r.json', 'r1'), cfg.player_params('p1', 'r1'), RunConfig(
            PAPER, 10, key_file=key, record=tmp_path / 'rec').recorder_params('r1')):
        assert params['key_file'] == str(key)
    with pytest.raises(RunConfigError, match='no such file'):
        RunConfig(PAPER, 10, key_file=tmp_path / 'none.key')
    os.chmod(key, 0o644)
    with pytest.raises(RunConfigError, match=f'chmod 600 {key}'):
        RunConfig(PAPER, 10, key_file=key)


def test_lqgame_key_writes_a_private_key_once(tmp_path, capsys):
    import json

    from lqgame_ros import cli
    from lqgame_ros.protocol.auth import read_key_file
    path = tmp_path / 'run.key'
    assert cli.main(['key', str(path), '--json']) == 0
    assert json.loads(capsys.readouterr().out) == {'key_file': str(path), 'mode': '0600'}
    assert oct(os.stat(path).st_mode & 0o777) == '0o600' and len(read_key_file(path)) == 32
    before = path.read_text()
    assert cli.main(['key', str(path)]) == 2  # never overwrites a key
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'already exists' in err[0] and path.read_text() == before
    assert cli.main(['key', str(tmp_path / 'no' / 'dir' / 'k')]) == 2
    assert 'cannot create it' in capsys.readouterr().err
