"""Faults said as ranges: consecutive stages of one player are one line (ROS-free)."""

from lqgame_ros.cli.run import run_fault_lines
from lqgame_ros.protocol.faults import fault_range_text, fault_ranges, summarise_faults


def _faults(player, stages, reason='timeout', policy='hold', applied=(-1.08,)):
    return [
        {
            'player': player,
            'stage': t,
            'reason': reason,
            'policy': policy,
            'applied': list(applied),
        }
        for t in stages
    ]


def test_consecutive_stages_of_one_player_are_one_range():
    faults = _faults('p2', range(24, 101))
    (r,) = fault_ranges(faults)
    assert (r.player, r.first, r.last, r.count) == ('p2', 24, 100, 77)
    assert r.payload()['count'] == 77
    assert fault_range_text(r, 'its process exited with -9', hint=False) == (
        'p2 missed stages 24-100 (77 stages, timeout; its process exited with -9); '
        'hold applied [-1.08]')


def test_interleaved_players_and_gaps_make_separate_ranges():
    faults = sorted(_faults('p1', [5, 6, 9]) + _faults('p2', [5, 6, 7]), key=lambda f: f['stage'])
    got = [(r.player, r.first, r.last, r.count) for r in fault_ranges(faults)]
    assert got == [('p1', 5, 6, 2), ('p2', 5, 7, 3), ('p1', 9, 9, 1)]
    assert sum(r.count for r in fault_ranges(faults)) == len(faults)


def test_scattered_ranges_of_one_player_are_one_line():
    stages = [3, 7, 9, 21] + list(range(24, 10001))
    faults = _faults('p2', stages, reason='late')
    (r,) = summarise_faults(faults)
    assert (r.count, r.runs, r.first, r.last, r.longest) == (len(stages), 5, 3, 10000, (24, 10000))
    assert fault_range_text(r, hint=False) == (
        'p2 missed 9981 stages in 5 runs from stage 3 to 10000 (the longest 24-10000, 9977 '
        'stages, '
        'late); hold applied [-1.08]')
    assert r.payload()['runs'] == 5
    assert len(summarise_faults(_faults('p2', [1, 5]))) == 2


def test_run_lines_fit_the_policy_in_force(tmp_path):
    log = tmp_path / 'lqgame_player_p2.log'
    log.write_text('')
    held = run_fault_lines(_faults('p2', range(10, 10001)), {'lqgame_player_p2': -9}, (),
                           str(tmp_path))
    assert held == ['p2 missed stages 10-10000 (9991 stages, timeout; its process exited with '
                    '-9); '
                    f'hold applied [-1.08]; why p2 stopped: its log {log}']
    (aborted,) = run_fault_lines(_faults('p2', [4], policy='abort'))
    assert aborted == ('p2 missed stage 4 (timeout); aborted; a slow or stopped player: raise '
                       '--timeout, or use --on-timeout hold|zero to keep playing without it '
                       '(--log-dir DIR keeps the node logs)')
    (startup,) = run_fault_lines([{'player': None, 'stage': 0, 'reason': 'startup',
                                   'missing': ['recorder ready']}])
    assert startup.startswith('start-up handshake incomplete: missing recorder ready; ')


def test_external_players_horizon_is_said_beside_the_one_asked_for():
    """One line per external player: the announced horizon, and the requested one."""
    from types import SimpleNamespace

    from runtime_helpers import PAPER

    from lqgame_ros.cli.run import external_horizon_lines
    from lqgame_ros.launcher import RunConfig
    played = SimpleNamespace(horizons={'p1': 3, 'p2': 7}, stages=60)
    asked = RunConfig(PAPER, 60, horizons={'p2': 8}, external_players=['p2'])
    assert external_horizon_lines(played, asked) == [
        'p2 (external) announced horizon 7, not the 8 asked for (--horizon p2=8)']
    free = RunConfig(PAPER, 60, external_players=['p2'])
    assert external_horizon_lines(played, free) == [
        'p2 (external) announced horizon 7; none was asked for (--horizon p2=T asks for one)']
    same = SimpleNamespace(horizons={'p1': 3, 'p2': 8}, stages=60)
    assert external_horizon_lines(same, asked) == ['p2 (external) announced horizon 8, as asked']
    assert external_horizon_lines(played, RunConfig(PAPER, 60)) == []


def test_a_node_that_cannot_start_is_named_in_one_line():
    """
    The plant's start-up fault naming a node (its failed message).

    That node's line, no range.
    """
    fault = {'player': None, 'stage': 0, 'reason': 'startup', 'node': 'lqgame_recorder',
             'cause': 'output', 'detail': 'output: runs/x already exists', 'missing': []}
    (line,) = run_fault_lines([fault])
    assert line.startswith(
        'lqgame_recorder cannot start (output): output: runs/x already exists; ')
    horizon = dict(fault, player='p2', node='lqgame_player_p2', cause='horizon',
                   detail='hello with horizon 7, the run asked for 8')
    assert fault_ranges([horizon]) == []
    (line,) = run_fault_lines([horizon])
    assert line.startswith('lqgame_player_p2 cannot start (horizon): hello with horizon 7')
