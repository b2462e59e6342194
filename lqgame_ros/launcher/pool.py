"""
Players kept up between the runs of one worker (:class:`PlayerPool`).

A pool holds a leased ROS domain and the player processes started on it
with ``exit_on_done:=false``: after a run they stay, and re-bind to the
next run the plant announces (their hellos say they stay, so the plant and
the recorder do not wait for them to leave). They start as the run's
``spawn`` says (forks of the launcher's warm server by default, :mod:`.warm`).
A player stays while the next run wants it at the same horizon (a player's
horizon is fixed when it starts). The players'
parameters come from the run's :class:`~.config.RunConfig`
(:meth:`~.config.RunConfig.player_params`), so every option a started player
gets reaches a pooled one too; an authenticated pool signs every run with
one key of its own (the runs share it, their players are the same
processes).

    >>> pool = PlayerPool('/tmp/logs')                       # doctest: +SKIP
    >>> cfg, players = pool.bind(RunConfig.build(...))       # doctest: +SKIP
    >>> with pool.lent():                                    # doctest: +SKIP
    ...     Launch(config=cfg).start().wait()
"""

import os
import signal
import subprocess
import time

from ..protocol import wire
from .domain import allocate_domain, lend_domain
from .processes import node_command, node_env, spawn_node

__all__ = ['PlayerPool', 'stop_processes']


class PlayerPool:
    """
    One worker's domain and the players kept up on it between runs.

    Parameters
    ----------
    log_dir : str
        The players' logs (and an authenticated pool's key) go here.

    """

    def __init__(self, log_dir):
        self.log_dir = log_dir
        os.makedirs(log_dir, exist_ok=True)
        self.lease = allocate_domain()
        self.players = {}     # name -> (T, Popen)
        self.reused = 0
        self.started = 0
        self.kept = []        # players of the last bound run that were up already
        self.key_file = None
        self._logs = []

    @property
    def domain_id(self):
        """Return the pool's ROS_DOMAIN_ID."""
        return self.lease.domain_id

    def horizons(self):
        """Return player name -> horizon of the players up now."""
        return {n: T for n, (T, p) in self.players.items() if p.poll() is None}

    def _key(self, config):
        if config.key_file is not None or not config.authenticate:
            return config.key_file
        if self.key_file is None:
            from ..protocol.auth import write_key_file
            self.key_file = os.path.join(self.log_dir, 'key.hex')
            if os.path.exists(self.key_file):
                os.unlink(self.key_file)
            write_key_file(self.key_file)
        return self.key_file

    def _spawn(self, config, name):
        env = node_env(self.domain_id, config, self.log_dir)
        params = config.player_params(name, None)
        params.pop('run_id', None)   # any run: the pool's players re-bind to the next one
        params['exit_on_done'] = 'false'
        node = wire.player_node(name)
        log = open(os.path.join(self.log_dir, f'{node}.log'), 'ab')
        self._logs.append(log)
        proc = spawn_node(node_command('player', node, params), log, env,
                          fork=config.spawn == 'fork')
        self.players[name] = (config.horizon_of(name), proc)
        self.started += 1
        return proc

    def bind(self, config):
        """
        Get the players of a run up on this pool's domain (kept or started).

        Parameters
        ----------
        config : RunConfig
            The run, as it would be launched on its own.

        Returns
        -------
        (RunConfig, dict)
            The config to launch (on this domain, its players external, the
            pool's key if authenticated) and player name -> ``Popen``.

        """
        if config.compose:
            raise ValueError('a composed run starts its players itself: no pool')
        config = config.replace(key_file=self._key(config))
        out, self.kept = {}, []
        for name in config.started_players:
            T = config.horizon_of(name)
            have = self.players.get(name)
            if have is not None and have[0] == T and have[1].poll() is None:
                out[name] = have[1]
                self.kept.append(name)
                self.reused += 1
                continue
            if have is not None:
                stop_processes([have[1]])
            out[name] = self._spawn(config, name)
        return config.replace(external_players=tuple(out), domain_id=self.domain_id), out

    def lent(self):
        """Lend the pool's domain to a run (its lease stays held): a context manager."""
        return lend_domain(self.lease)

    def retire(self, names):
        """Stop these players (after a fault or a failed run: the next run starts them afresh)."""
        stop_processes([self.players.pop(n)[1] for n in names if n in self.players])

    def close(self):
        """Stop every player and release the domain."""
        self.retire(list(self.players))
        for log in self._logs:
            log.close()
        self._logs = []
        if self.lease is not None:
            self.lease.release()
            self.lease = None


def stop_processes(procs, grace=5.0):
    """SIGTERM each process group, then SIGKILL what is left after ``grace``; wait for all."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                pass
    end = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            p.wait()
