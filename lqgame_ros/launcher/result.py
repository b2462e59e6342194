"""
The outcome of a run: :class:`RunResult`, assembled from what the nodes leave behind.

The launcher reads the plant's result file (JSON, written atomically before
it exits), the exit codes, and with a recording evaluates the bag
(:func:`lqgame_ros.protocol.evaluate.evaluate`); the exact costs it is
compared with come from :func:`lqgame_ros.core.analytic.analytic_costs`.
"""

import json
import os
import shutil
from dataclasses import dataclass, field

from ..core.text import horizon_value, read_horizon
from ..protocol import wire
from ..protocol.faults import fault_ranges

__all__ = ['RunResult', 'assemble_result', 'read_summary', 'EXIT_INTERRUPTED']

EXIT_INTERRUPTED = wire.EXIT_INTERRUPTED


@dataclass(frozen=True)
class RunResult:
    """
    The outcome of :func:`~lqgame_ros.launcher.run`.

    ``costs`` is the discounted cost realised over the ``stages`` stages
    played (from the recording when there is one, else the plant's own sum);
    ``analytic_costs`` the closed-loop infinite-horizon cost of the
    finite-horizon strategy at these horizons; ``limit_costs`` that of the
    limiting FNE. ``interrupted``: SIGINT/SIGTERM ended the run (then
    ``outcome`` is ``'interrupted'`` and ``returncode`` 130).
    """

    stages: int
    requested_stages: int
    outcome: str
    record: str
    stages_per_second: float
    nodes: dict
    costs: dict
    analytic_costs: dict
    limit_costs: dict
    horizons: dict
    faults: list
    rejected: dict
    exit_codes: dict
    returncode: int
    ok: bool
    run_id: str
    domain_id: int
    x0: list
    final_state: list
    cost_source: str
    errors: list = field(default_factory=list)
    # what went wrong that does not change the run's results
    notes: list = field(default_factory=list)
    logs: str = None
    evaluation: dict = None
    plant_costs: dict = None     # the plant's own running sum (equals ``costs`` when all is well)
    interrupted: bool = False
    warnings: list = field(default_factory=list)  # ill-posed (core.analytic.profile_warnings)
    interrupted_at: int = None   # the last stage the launcher had seen when a signal ended the run

    def payload(self):
        """Return the ``lqgame run --json`` object."""
        evaluated = (self.evaluation or {}).get('players') or {}
        return {
            'stages': self.stages, 'record': self.record,
            'stages_per_second': self.stages_per_second,
            'nodes': {name: {'pid': pid, 'exit_code': self.exit_codes.get(name)} for name,
                      pid in self.nodes.items()},
            'players': {name: {'cost': self.costs.get(name),
                               'analytic_cost': self.analytic_costs.get(name),
                               'limit_cost': self.limit_costs.get(name),
                               'horizon': horizon_value(self.horizons[name]),
                               'rejected': self.rejected.get(name, {}),
                               'expected_cost': (evaluated.get(name) or {}).get('expected_cost')}
                        for name in self.horizons},
            'faults': self.faults,
            'fault_ranges': [r.payload() for r in fault_ranges(self.faults)],
            'ok': self.ok, 'outcome': self.outcome, 'requested_stages': self.requested_stages,
            'returncode': self.returncode, 'cost_source': self.cost_source, 'run_id': self.run_id,
            'domain_id': self.domain_id, 'x0': self.x0, 'final_state': self.final_state,
            'errors': self.errors, 'notes': self.notes, 'logs': self.logs,
            'interrupted': self.interrupted,
            'warnings': self.warnings, 'interrupted_at': self.interrupted_at,
        }

    def summary(self):
        """
        One line a person reads after the run.

        Stages, outcome, where the recording and the logs are.
        """
        text = f'{self.stages} of {self.requested_stages} stages, {self.outcome}'
        if self.record and os.path.isfile(os.path.join(self.record, 'metadata.yaml')):
            text += f'; recording kept in {self.record} (next: lqgame evaluate {self.record})'
        elif self.record:
            text += f'; nothing recorded in {self.record}'
        if self.logs:
            text += f'; node logs in {self.logs}'
        return text


def read_summary(path):
    """
    Return the plant's result file as a dict, or ``None`` if it wrote none.

    Crashed, killed, not started.
    """
    try:
        with open(path, encoding='utf-8') as fh:
            summary = json.load(fh)
    except (OSError, ValueError, TypeError):
        return None
    return summary if isinstance(summary, dict) else None


def _evaluate_recording(record, stages, summary, errors, key_file=None):
    from ..bag import BagError
    from ..protocol.auth import read_key_file
    from ..protocol.evaluate import evaluate
    try:
        ev = evaluate(record, analytic=False, key=read_key_file(key_file) if key_file else None)
    except BagError as err:
        errors.append(f'cannot evaluate the recording: {err}')
        return None
    if summary and ev.stages != stages:
        errors.append(
            f'the recording holds {ev.stages} complete stages, the plant played {stages}')
    if ev.truncated:
        errors.append(f'the recording {record} is truncated')
    return ev


def _node_exits(launch, codes, summary, stopped, errors):
    """
    Return the notes on the nodes' exit codes; add the exits that are errors to ``errors``.

    Parameters
    ----------
    launch : Launch
        The run.
    codes : dict
        Node name -> exit code.
    summary : dict
        The plant's result file (empty if it wrote none).
    stopped : bool
        The launcher ended the others (a signal, a node's failure): their codes say so.
    errors : list of str
        The run's errors, appended to.

    Returns
    -------
    list of str
        What went wrong that does not change the run's results.

    """
    notes = []
    plant_code = codes.get(wire.PLANT_NODE)
    for name, code in codes.items():
        if name == wire.PLANT_NODE or code in (0, None) or (launch.failure and launch.failure[0]
                                                            == name):
            continue
        # the launcher ended it (a slow teardown may end in its watchdog's exit 1): not its failure
        if stopped:
            continue
        if name in launch.stopped and plant_code in (wire.EXIT_OK, wire.EXIT_FAULTS) and summary:
            # the plant has played and reported the run: a node that did not leave by itself
            # afterwards (its teardown hung) was stopped by the launcher; the run's results do not
            # depend on it
            notes.append(
                f'{name} did not exit by itself after the run: stopped by the launcher (code '
                f'{code})')
            continue
        if name == wire.RECORDER_NODE and code == wire.EXIT_FAULTS:
            errors.append(f'{name}: the recording lacks the last stage of a stream (a message '
                          'sent before '
                          f'the end never reached it; its log names the topics)')
            continue
        errors.append(f'{name} exited with code {code}')
    return notes


def _played_horizons(game, players):
    """Return each player's horizon: the one it said in its hello, else the game file's."""
    horizons = dict(zip(game.names, game.horizons))
    for name, p in players.items():  # what each player said in its hello
        if p.get('horizon') is not None and name in horizons:
            horizons[name] = read_horizon(p['horizon'])
    return horizons


def _outcome(launch, summary, plant_code, interrupted):
    """Return the run's outcome: the plant's word, unless a signal or a node's failure ended it."""
    if interrupted:
        return 'interrupted'
    if launch.failure:
        return 'failed'
    return summary.get('outcome') or ('failed' if plant_code else 'unknown')


def _returncode(launch, ok, plant_code, interrupted):
    """Return the run's exit code (0 only for an ``ok`` run)."""
    if ok:
        return 0
    if interrupted:
        return EXIT_INTERRUPTED
    if launch.failure:
        return launch.failure[1]
    return plant_code if plant_code not in (0, None) and plant_code > 0 else 1


def assemble_result(launch, errors, interrupted=False):
    """
    Return the :class:`RunResult` of a finished (or stopped) :class:`~lqgame_ros.launcher.Launch`.

    Parameters
    ----------
    launch : Launch
        Its processes have exited.
    errors : list of str
        What the launcher saw go wrong (more are added here).
    interrupted : bool
        SIGINT/SIGTERM ended the run.

    """
    cfg = launch.config
    game = cfg.game
    codes = {name: p.returncode for name, p in launch.procs.items()}
    summary = read_summary(launch.result_file) if launch.result_file else None
    if summary is None and launch.procs and not launch.failure:
        errors.append('the plant wrote no result (it crashed or was killed); see its log')
    summary = summary or {}
    faults = list(summary.get('faults', []))
    plant_code = codes.get(wire.PLANT_NODE)
    stages = int(summary.get('stages', launch.stage))
    players = summary.get('players', {})
    costs = {name: p.get('cost') for name, p in players.items()}
    plant_costs = dict(costs)
    rejected = {name: p.get('rejected', {}) for name, p in players.items()}
    source = 'plant' if costs else 'none'
    evaluation = None
    if cfg.record and not launch.failure:
        ev = _evaluate_recording(cfg.record, stages, summary, errors, cfg.key_file)
        if ev is not None:
            evaluation = ev.payload()
            costs, source = ev.costs, 'recording'
    notes = _node_exits(launch, codes, summary, interrupted or launch.failure is not None, errors)
    horizons = _played_horizons(game, players)
    analytic = launch.analytic(horizons) if summary else None
    outcome = _outcome(launch, summary, plant_code, interrupted)
    ok = (plant_code == 0 and outcome == 'completed' and not faults and not errors
          and not interrupted)
    logs = launch.log_dir
    if ok and not cfg.log_dir:
        shutil.rmtree(launch.log_dir, ignore_errors=True)
        logs = None
    return RunResult(
        stages=stages, requested_stages=cfg.stages, outcome=outcome, record=cfg.record,
        stages_per_second=float(summary.get('stages_per_second', 0.0)), nodes=launch.nodes,
        costs=costs,
        analytic_costs=analytic.closed_loop if analytic else {}, limit_costs=analytic.limit
        if analytic else {},
        horizons=horizons, faults=faults, rejected=rejected, exit_codes=codes,
        returncode=_returncode(launch, ok, plant_code, interrupted), ok=ok,
        run_id=launch.run_id, domain_id=launch.domain_id, x0=[float(v) for v in game.x0],
        final_state=summary.get('final_state'), cost_source=source, errors=errors, notes=notes,
        logs=logs,
        evaluation=evaluation, plant_costs=plant_costs, interrupted=interrupted,
        warnings=list(analytic.warnings) if analytic else [],
        interrupted_at=launch.interrupted_at if interrupted else None)
