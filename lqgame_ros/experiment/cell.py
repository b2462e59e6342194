"""
One cell of an experiment: a recorded run through the launcher, and its row (:func:`run_cell`).

The run's options come from the spec and the cell (:func:`.spec.run_options`);
the cell's fault is injected while it runs (:mod:`.faults`); the row holds
the run's outcome and recorded costs beside the exact ones (the closed-loop
cost of the profile, the Nash gap).
"""

import contextlib
import os
import threading
import time

from ..core.errors import InputError
from ..jsonutil import jsonable
from .faults import inject
from .spec import run_options

__all__ = ['run_cell', 'ActiveRuns', 'own_domains', 'fault_texts']


@contextlib.contextmanager
def own_domains():
    """
    Give every run of this process a domain leased for it, not one inherited from a parent.

    Inside ``lqgame domain --`` (or a worker started there) every run would
    otherwise take the parent's one domain, and runs at once would share it.
    """
    from ..launcher import LEASE_ENV
    inherited = os.environ.pop(LEASE_ENV, None)
    try:
        yield
    finally:
        if inherited is not None:
            os.environ[LEASE_ENV] = inherited


class ActiveRuns:
    """The launches in progress (so that an interrupt stops every one)."""

    def __init__(self):
        self._lock = threading.Lock()
        self.launches = set()
        self.stopping = False

    def add(self, launch):
        """Register a launch; False once stopping (the run must not start)."""
        with self._lock:
            if self.stopping:
                return False
            self.launches.add(launch)
            return True

    def discard(self, launch):
        """Forget a launch that has ended."""
        with self._lock:
            self.launches.discard(launch)

    def stop_all(self):
        """Stop every launch in progress, and every one to come."""
        with self._lock:
            self.stopping = True
            launches = list(self.launches)
        for launch in launches:
            launch.stop()


def _launch(cfg, cell, active, players):
    """Run a config (injecting the cell's fault); ``(result or None, stage injected, errors)``."""
    from ..core.errors import SolverError
    from ..launcher import Launch
    launch = Launch(config=cfg)
    injected, errors = None, []
    stop_event = threading.Event()
    if active is not None and not active.add(launch):
        raise KeyboardInterrupt
    try:
        launch.start()
        if cell.fault is not None:
            injected = inject(launch, cell.fault, stop_event, players)
            if injected is None:
                errors.append(f'fault not injected: the run was not at stage {cell.fault.stage} '
                              'while it ran (the launcher reports the stage every 0.2 s; pace '
                              'the run with rate_hz, e.g. rate_hz: 20)')
        res = launch.wait()
    except SolverError as err:
        res = None
        errors.append(f'{err}')
    finally:
        stop_event.set()
        launch.stop()
        if active is not None:
            active.discard(launch)
    return launch, res, injected, errors


def _result_fields(launch, res, errors):
    if res is None:
        return dict(outcome='failed', ok=False, stages=0, faults=[], costs={}, analytic_costs={},
                    expected_costs={}, returncode=1, run_id=launch.run_id,
                    domain_id=launch.domain_id, errors=errors)
    ev = res.evaluation or {}
    expected = {n: p.get('expected_cost') for n, p in (ev.get('players') or {}).items()
                if p.get('expected_cost') is not None}
    return dict(outcome=res.outcome, ok=res.ok, stages=res.stages, faults=res.faults,
                costs=res.costs, analytic_costs=res.analytic_costs, expected_costs=expected,
                returncode=res.returncode, run_id=res.run_id, domain_id=res.domain_id,
                errors=errors + list(res.errors))


def _gap(game, errors):
    from ..core import nash_gap
    from ..core.errors import SolverError
    try:
        ng = nash_gap(game)
    except (SolverError, InputError) as err:
        errors.append(f'no gap: {err}')
        return {}, None
    return {pg.name: pg.gap for pg in ng.players}, ng.epsilon


def fault_texts(faults):
    """Return a run's faults as lines, consecutive stages of one player as one range."""
    from ..protocol.faults import fault_range_text, summarise_faults
    return [fault_range_text(r, hint=False) for r in summarise_faults(faults or [])]


def run_cell(spec, cell, record, active=None, pool=None):
    """
    Run one cell through the launcher (recorded to ``record``) and return its row.

    Parameters
    ----------
    spec : Spec
        The experiment.
    cell : Cell
        The cell.
    record : str
        The recording directory (must not exist).
    active : ActiveRuns, optional
        The registry of launches an interrupt stops.
    pool : lqgame_ros.launcher.pool.PlayerPool, optional
        A worker's players kept up between runs (see ``reuse_players``).

    Returns
    -------
    dict
        The row (see docs/experiments.md, "Outputs").

    """
    from ..launcher import RunConfig
    t0 = time.monotonic()
    cfg = RunConfig.build(spec.game, spec.stages, **run_options(spec, cell, record))
    players = None
    if pool is not None:
        cfg, players = pool.bind(cfg)
        kept = list(pool.kept)
        with pool.lent():
            launch, res, injected, errors = _launch(cfg, cell, active, players)
        if cell.fault is not None:
            pool.retire([cell.fault.player])
        elif res is None or not res.ok:
            pool.retire(list(pool.players))
    else:
        launch, res, injected, errors = _launch(cfg, cell, active, None)
    wall = time.monotonic() - t0
    row = {'cell': cell.slug(), **cell.describe(), **_result_fields(launch, res, errors)}
    gap, epsilon = _gap(cfg.game, row['errors'])
    row.update(gap=gap, epsilon=epsilon, fault_injected_at=injected, wall_s=wall,
               fault_ranges=fault_texts(row['faults']),
               record=record if os.path.isdir(record) else None,
               logs=None if res is None else res.logs)
    if pool is not None:
        row['players_kept'] = kept
    return jsonable(row)
