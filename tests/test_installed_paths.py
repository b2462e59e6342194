"""
Shipped files found from any directory.

Games by name, paths in params files, message definitions.
"""

import subprocess
from pathlib import Path

import pytest
import yaml

from runtime_helpers import CONFIG, PAPER, PY, ROOT, THREE

from lqgame_ros import resources
from lqgame_ros.core import GameError
from lqgame_ros.gamefile import game_path, game_to_dict, load_game

SHIPPED = sorted(p.stem for p in CONFIG.glob('*.yaml') if not p.name.endswith('.params.yaml'))


# --------------------------------------------------------------------------- games by name

def test_shipped_games_are_the_config_directory():
    assert resources.shipped_games() == SHIPPED and 'paper_example' in SHIPPED
    assert resources.config_path('paper_example.yaml').read_bytes() == PAPER.read_bytes()
    assert resources.config_path('no_such.yaml') is None


@pytest.mark.parametrize('name', SHIPPED + [n + '.yaml' for n in SHIPPED])
def test_a_shipped_game_loads_by_name_from_any_directory(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    stem = name.removesuffix('.yaml')
    assert game_to_dict(load_game(name)) == game_to_dict(load_game(CONFIG / f'{stem}.yaml'))
    assert Path(game_path(name)).read_bytes() == (CONFIG / f'{stem}.yaml').read_bytes()


def test_a_file_in_the_working_directory_comes_before_a_shipped_game(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / 'paper_example.yaml').write_bytes(THREE.read_bytes())
    assert game_path('paper_example.yaml') == 'paper_example.yaml'
    assert load_game('paper_example.yaml').names == load_game(THREE).names == ('p1', 'p2', 'p3')
    # no file 'paper_example' here: the shipped one
    assert load_game('paper_example').names == ('p1', 'p2')


@pytest.mark.parametrize('given',
                         ['./paper_example', 'sub/paper_example.yaml', 'paper_example.params'])
def test_a_path_with_a_directory_or_another_name_is_never_a_shipped_game(tmp_path, monkeypatch,
                                                                         given):
    monkeypatch.chdir(tmp_path)
    assert game_path(given) == given
    with pytest.raises(GameError, match=f'^{given}: cannot read game file'):
        load_game(given)


def test_a_mistyped_name_gets_did_you_mean_the_shipped_game(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(GameError) as err:
        load_game('paper_exmaple')
    assert str(err.value) == (
        "paper_exmaple: cannot read game file (No such file or directory); did you mean "
        "paper_example? "
        f"(a shipped game; the shipped games are {', '.join(SHIPPED)})")


def test_a_mistyped_path_gets_did_you_mean_a_file_beside_it(tmp_path):
    (tmp_path / 'my_game.yaml').write_text(PAPER.read_text())
    (tmp_path / 'my_game.params.yaml').write_text('{}')
    with pytest.raises(GameError) as err:
        load_game(tmp_path / 'my_gmae.yaml')
    assert str(err.value) == (f"{tmp_path / 'my_gmae.yaml'}: cannot read game file (No such file "
                              "or directory); "
                              f"did you mean {tmp_path / 'my_game.yaml'}?")


def test_cli_names_a_shipped_game_outside_the_checkout(tmp_path):
    by_name = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'limit', 'paper_example', '--json'],
                             cwd=tmp_path,
                             capture_output=True, text=True, timeout=60)
    by_path = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'limit', str(PAPER), '--json'],
                             cwd=tmp_path,
                             capture_output=True, text=True, timeout=60)
    assert by_name.returncode == 0, by_name.stderr
    assert by_name.stdout == by_path.stdout and '"p1"' in by_name.stdout
    typo = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'limit', 'three_player'], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert typo.returncode == 2 and typo.stdout == '' and typo.stderr.count('\n') == 1, typo.stderr
    assert 'did you mean three_players?' in typo.stderr and 'Traceback' not in typo.stderr


# --------------------------------------------------------------------------- params files

@pytest.mark.parametrize('params', sorted(CONFIG.glob('*.params.yaml')), ids=lambda p: p.name)
def test_every_game_file_of_a_shipped_params_file_loads_from_any_directory(tmp_path, monkeypatch,
                                                                           params):
    monkeypatch.chdir(tmp_path)
    data = yaml.safe_load(params.read_text())
    files = [block['ros__parameters']['game_file'] for block in data.values()
             if block['ros__parameters'].get('game_file')]
    assert files, 'no game_file in the params file'
    argv = ['lqgame-plant', '--ros-args', '--params-file', str(params)]
    for value in files:
        assert load_game(resources.resolve_param_path(value, argv)).names == ('p1', 'p2')


def test_resolve_param_path_working_directory_then_params_file(tmp_path, monkeypatch):
    here, there = tmp_path / 'here', tmp_path / 'there'
    (here / 'games').mkdir(parents=True)
    (there / 'games').mkdir(parents=True)
    (there / 'games' / 'g.yaml').write_text('x')
    (there / 'only_there.yaml').write_text('x')
    params = there / 'run.params.yaml'
    monkeypatch.chdir(here)
    argv = ['node', '--ros-args', '--params-file', str(params), '-p', 'x:=1']
    assert resources.params_files(argv) == [params]
    assert resources.resolve_param_path('games/g.yaml', argv) == str(there / 'games' / 'g.yaml')
    assert resources.resolve_param_path('only_there.yaml', [f'--params-file={params}']) == \
        str(there / 'only_there.yaml')
    (here / 'games' / 'g.yaml').write_text('x')         # the working directory comes first
    assert resources.resolve_param_path('games/g.yaml', argv) == 'games/g.yaml'
    # unchanged: the error names it
    assert resources.resolve_param_path('missing.yaml', argv) == 'missing.yaml'
    assert resources.resolve_param_path('', argv) == ''
    assert resources.resolve_param_path(str(there / 'x.yaml'), argv) == str(there / 'x.yaml')
    assert resources.resolve_param_path('games/g.yaml', ['node']) == 'games/g.yaml'


# --------------------------------------------------------------------------- prefixes

def test_message_definitions_are_found_where_the_interface_package_is_installed():
    dirs = resources.share_dirs('sensor_msgs')
    assert dirs and (dirs[0] / 'msg' / 'JointState.msg').is_file()
    import sensor_msgs
    # <prefix>/lib/pythonX.Y/site-packages/sensor_msgs
    module = Path(sensor_msgs.__file__).resolve().parent
    assert resources.prefixes('sensor_msgs')[0] == module.parents[3]


def test_message_definitions_need_neither_ament_prefix_path_nor_sys_prefix(monkeypatch, tmp_path):
    """
    A recorder whose Python's sys.prefix holds no ROS share.

    a venv over /opt/ros; nothing sourced.
    """
    from lqgame_ros.bag import message_definition
    want = message_definition('sensor_msgs/msg/JointState')
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    monkeypatch.setattr(resources.sys, 'prefix', str(tmp_path))
    dirs = resources.share_dirs('sensor_msgs')
    assert dirs and not any(tmp_path in d.parents for d in dirs)
    assert message_definition('sensor_msgs/msg/JointState') == want


def test_prefixes_order_and_no_repeats(monkeypatch, tmp_path):
    a, b = tmp_path / 'a', tmp_path / 'b'
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{a}:{b}:{a}')
    got = resources.prefixes()
    assert got[:2] == [a, b] and got.count(a) == 1 and got[-1] == Path(resources.sys.prefix)
    monkeypatch.delenv('AMENT_PREFIX_PATH')
    assert resources.prefixes() == [Path(resources.sys.prefix)]


def test_install_prefix_of_a_module_directory(tmp_path):
    site = (tmp_path / 'install' / 'lqgame_ros' / 'lib' / 'python3.11' / 'site-packages'
            / 'lqgame_ros')
    assert resources._install_prefix(site) == tmp_path / 'install' / 'lqgame_ros'
    assert resources._install_prefix(ROOT / 'lqgame_ros') is None   # a checkout
