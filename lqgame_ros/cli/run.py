"""
``lqgame run | node | evaluate | replay | domain | key``: the commands over the ROS runtime.

rclpy is imported inside the command functions only, so every other
``lqgame`` command stays fast and ROS-free. The options of ``lqgame run``
are the fields of :class:`lqgame_ros.launcher.RunConfig`.
"""

import argparse
import contextlib
import math
import sys

from .util import EXIT_BAD_INPUT, CliError, emit, fmt_cost, progress_bar, warn
from .errors import UsageError
from ..core.text import horizon_text

__all__ = ['add_commands']


def _cost_table(names, horizons, columns):
    """Rows ``player T col1 col2 ...``; ``columns`` is a list of (title, {player: value})."""
    head = f'  {"player":<10} {"T":>5}' + ''.join(f'  {title:>20}' for title, _ in columns)
    rows = [head]
    for name in names:
        cells = ''
        for _title, values in columns:
            v = values.get(name)
            cells += f'  {"-" if v is None else fmt_cost(v):>20}'
        rows.append(f'  {name:<10} {horizon_text(horizons[name]):>5}{cells}')
    return rows


def fault_hint(r, external=(), log=None, exit_code=None):
    """
    Say what may help after a fault range of ``lqgame run`` (``None`` if nothing specific).

    Parameters
    ----------
    r : FaultRange or dict
        A range of :func:`lqgame_ros.protocol.faults.summarise_faults` (or one fault).
    external : tuple of str
        The run's external players.
    log : str, optional
        The player's log file, when it is kept: under hold or zero the hint
        says where to read why the player stopped.
    exit_code : int, optional
        The player's exit code (not 0: it stopped, rather than was late).

    Returns
    -------
    str or None
        The hint.

    """
    get = r.get if isinstance(r, dict) else lambda key, default=None: getattr(r, key, default)
    logs = '--log-dir DIR keeps the node logs'
    if get('reason') == 'startup' and get('node'):
        return f'its log, or the terminal where it runs, has the rest ({logs})'
    if get('reason') == 'startup':
        missing = get('missing') or []
        if any(f'hello from {name}' in missing for name in external):
            return ('start the external players with the same --domain-id (and --network when '
                    f'they run on another host), or raise --startup-timeout; {logs}')
        return ('a node may have failed at start-up or be slow; raise --startup-timeout, or read '
                f'the logs ({logs})')
    if get('reason') not in ('timeout', 'late'):
        return None
    if get('policy') in ('hold', 'zero'):
        player = get('player')
        late = get('reason') == 'late' and exit_code in (None, 0)
        why = f'why {player} ' + ('was late' if late else 'stopped')
        if player in external:
            return f'{player} runs elsewhere: its own terminal or log says {why}'
        return f'{why}: its log {log}' if log else f'{why}: its log ({logs})'
    return ('a slow or stopped player: raise --timeout, or use --on-timeout hold|zero to keep '
            f'playing without it ({logs})')


def _startup_text(fault):
    """Return a start-up fault's line: the node that cannot start and why, else what is missing."""
    if fault.get('node'):
        return (f'{str(fault["node"])[:60]} cannot start ({str(fault.get("cause"))[:40]}): '
                f'{str(fault.get("detail"))[:300]}')
    return 'start-up handshake incomplete: missing ' + ', '.join(fault.get('missing') or ['?'])


def _range_text(r, exit_code=None):
    """
    One range's line (:func:`~lqgame_ros.protocol.faults.fault_range_text`).

    With its exit code.
    """
    from ..protocol.faults import fault_range_text
    cause = f'its process exited with {exit_code}' if exit_code not in (None, 0) else None
    return fault_range_text(r, cause, hint=False)


def run_fault_lines(faults, exit_codes=None, external=(), logs=None):
    """
    Say a run's faults, one line per range of consecutive stages of one player.

    Parameters
    ----------
    faults : list of dict
        The run's fault events.
    exit_codes : dict, optional
        Node name -> exit code (said for a player whose process failed).
    external : tuple of str
        The run's external players.
    logs : str, optional
        The node log directory, when it is kept.

    Returns
    -------
    list of str
        One line per range, with its hint.

    """
    import os

    from ..protocol import wire
    from ..protocol.faults import summarise_faults
    lines = []
    for f in faults:
        if f.get('reason') == 'startup':
            hint = fault_hint(f, external)
            lines.append(_startup_text(f) + (f'; {hint}' if hint else ''))
    for r in summarise_faults(faults):
        node = wire.player_node(r.player)
        code = (exit_codes or {}).get(node)
        log = os.path.join(logs, f'{node}.log') if logs else None
        hint = fault_hint(r, external, log if log and os.path.exists(log) else None, code)
        lines.append(_range_text(r, code) + (f'; {hint}' if hint else ''))
    return lines


# --------------------------------------------------------------------------- run

def _announce(args):
    """
    Say what ``lqgame run`` says once it has leased its domain.

    The id, and how to start external players.
    """
    def announce(launch):
        external = launch.config.external_players
        if not external:
            return
        print(f'lqgame run: ROS_DOMAIN_ID {launch.domain_id}; waiting for the external '
              f'{"player" if len(external) == 1 else "players"} {", ".join(external)} '
              f'(start-up timeout {launch.config.startup_timeout_s:g} s); start '
              + ('it' if len(external) == 1 else 'each') + ' with:', file=sys.stderr)
        for name in external:
            print(f'  {launch.external_player_command(name)}', file=sys.stderr)
        sys.stderr.flush()
    return announce


def external_horizon_lines(res, config):
    """
    Say which horizon each external player announced, and which was asked for.

    Parameters
    ----------
    res : RunResult
        Its ``horizons`` are the ones the players announced in their hellos.
    config : RunConfig
        Its ``horizons`` are the ones asked for (``--horizon``).

    Returns
    -------
    list of str
        One line per external player that said hello.

    """
    lines = []
    asked = {name: config.horizon_of(name) for name in (config.horizons or {})}
    for name in config.external_players:
        if name not in res.horizons or not res.stages:
            continue
        got = horizon_text(res.horizons[name])
        if name not in asked:
            lines.append(f'{name} (external) announced horizon {got}; none was asked for '
                         f'(--horizon {name}=T asks for one)')
        elif res.horizons[name] != asked[name]:
            want = horizon_text(asked[name])
            lines.append(f'{name} (external) announced horizon {got}, not the {want} asked for '
                         f'(--horizon {name}={want})')
        else:
            lines.append(f'{name} (external) announced horizon {got}, as asked')
    return lines


def _report(args, res, external=(), config=None):
    """
    Return the run's report: the result on stdout, faults.

    Errors and where things are on stderr.
    """
    def text():
        lines = [f'{args.game_file}: {res.stages} of {res.requested_stages} stages, '
                 f'{res.outcome}, '
                 f'{res.stages_per_second:.0f} stages/s (ROS_DOMAIN_ID {res.domain_id})'
                 + (f', recorded in {res.record}' if res.record else '')]
        lines.append('  ' + ', '.join(f'{name} pid {pid} exit {res.exit_codes.get(name)}'
                                      for name, pid in res.nodes.items()))
        columns = [(f'cost ({res.stages} stages)', res.costs)]
        expected = {n: p['expected_cost'] for n, p in res.payload()['players'].items()
                    if p['expected_cost'] is not None}
        if expected:
            columns.append((f'expected ({res.stages} stages)', expected))
        columns += [('closed loop (inf)', res.analytic_costs), ('limiting FNE', res.limit_costs)]
        lines += _cost_table(list(res.horizons), res.horizons, columns)
        lines.append(f'  cost from the {res.cost_source}' + (
            '' if res.cost_source != 'recording' else f' (lqgame evaluate {res.record})'))
        return '\n'.join(lines)
    if args.json or res.stages or res.ok:
        emit(args, res.payload(), text)
    warn('run', res.warnings)
    for line in external_horizon_lines(res, config) if config is not None else ():
        print(f'lqgame run: note: {line}', file=sys.stderr)
    before, after = res.faults, []
    if res.interrupted and res.interrupted_at is not None:  # the same Ctrl-C may stop a player
        before = [f for f in res.faults if (f.get('stage') or 0) <= res.interrupted_at]
        after = [f for f in res.faults if (f.get('stage') or 0) > res.interrupted_at]
    for line in run_fault_lines(before, res.exit_codes, external, res.logs):
        print(f'lqgame run: fault: {line}', file=sys.stderr)
    if after:
        from ..protocol.faults import summarise_faults
        print(f'lqgame run: note: after the interruption (stage {res.interrupted_at}), as its '
              'nodes '
              'stopped: ' + '; '.join(_range_text(r) for r in summarise_faults(after)),
              file=sys.stderr)
    for err in res.errors:
        print(f'lqgame run: error: {err}', file=sys.stderr)
    for note in res.notes:
        print(f'lqgame run: note: {note}', file=sys.stderr)
    if res.interrupted:
        print(f'lqgame run: interrupted: {res.summary()}', file=sys.stderr)
    elif not res.ok and res.logs:
        print(f'lqgame run: node logs in {res.logs}', file=sys.stderr)


def cmd_run(args):
    from ..launcher import RunConfig, RunInterrupted, run
    # every check, before anything starts
    config = RunConfig.from_args(args, progress=not args.json)
    try:
        res = run(config=config, announce=_announce(args))
    except RunInterrupted as stop:
        _report(args, stop.result, config.external_players, config)
        return stop.result.returncode
    _report(args, res, config.external_players, config)
    return res.returncode


# --------------------------------------------------------------------------- node

def cmd_node(args):
    import importlib

    from ..protocol.wire import NODE_MODULES
    module = importlib.import_module(NODE_MODULES[args.node])
    return module.main([f'lqgame-{args.node}', *args.ros_args])


# --------------------------------------------------------------------------- evaluate

def _fault_summary(faults):
    """Return the ``faults:`` lines of ``lqgame evaluate``: ``none``, or one range per line."""
    from ..protocol.faults import summarise_faults
    texts = [_startup_text(f) for f in faults if f.get('reason') == 'startup']
    texts += [_range_text(r) for r in summarise_faults(faults)]
    if not texts:
        return ['  faults: none']
    if len(texts) == 1:
        return [f'  faults: {texts[0]}']
    return [f'  faults ({len(faults)}):'] + [f'    {t}' for t in texts]


def cmd_evaluate(args):
    from ..bag import BagError
    from ..protocol.auth import read_key_file
    from ..protocol.evaluate import evaluate
    key = read_key_file(args.key_file, '--key-file') if args.key_file else None
    if args.max_horizon < 1:
        raise UsageError('--max-horizon', f'must be at least 1, got {args.max_horizon}',
                         'e.g. 200')
    try:
        ev = evaluate(args.bag, key=key, infer=args.infer_horizons, max_horizon=args.max_horizon)
    except BagError as err:
        raise CliError(str(err), EXIT_BAD_INPUT) from None

    def text():
        head = (f'{args.bag}: {ev.game.name}, {ev.stages} stages recorded'
                + (f' of {ev.requested_stages} requested' if ev.requested_stages else '')
                + (f', {ev.outcome}' if ev.outcome else '')
                + (f', run {ev.run_id}' if ev.run_id else ''))
        lines = [head]
        if ev.truncated:
            lines.append('  the recording is TRUNCATED (not finalised): evaluated what it holds')
        columns = [(f'cost ({ev.stages} stages)', ev.costs)]
        if ev.expected_costs:
            columns.append((f'expected ({ev.stages} stages)', ev.expected_costs))
        columns += [('closed loop (inf)', ev.analytic_costs)]
        if ev.beliefs:
            columns += [('matched (inf)', ev.matched_costs)]
        columns += [('limiting FNE', ev.limit_costs)]
        lines += _cost_table(ev.game.names, ev.horizons, columns)
        if ev.beliefs:
            lines.append('  planned with declared private models: ' + ', '.join(ev.beliefs)
                         + '; "closed loop" is the profile played, "matched" every player on the '
                         'game (lqgame gap --belief prices it)')
        if ev.expected_costs:
            lines.append('  with process noise: the cost is one draw; "expected" is its mean over '
                         'the noise '
                         '(closed form)')
        off = [n for n in ev.game.names if ev.deviates(n)]
        known = {n: d for n, d in ev.strategy_deviation.items() if d is not None}
        if off:
            lines.append('  strategy: ' + '; '.join(
                f'{n} did NOT play its declared T = {horizon_text(ev.horizons[n])} strategy '
                '(largest deviation '
                f'{ev.strategy_deviation[n]:.3g})' for n in off))
        elif known:
            lines.append('  strategy: every player played its declared strategy (largest '
                         'deviation '
                         f'{max(known.values()):.1e})')
        if ev.verified:
            lines.append('  authenticated: every message taken has a valid MAC' + (
                ' (refused: ' + '; '.join(f'{t} '
                                          + ', '.join(f'{r} {n}' for r, n in sorted(by.items()))
                                          for t, by in sorted(ev.refused.items())) + ')'
                if ev.refused else ''))
        lines += _fault_summary(ev.faults)
        rej = {p: c for p, c in ev.rejected.items() if c}
        lines.append('  rejected controls: '
                     + (', '.join(f'{p} {c}' for p, c in rej.items()) if rej else 'none'))
        lines.append(f'  consistency: max |y - (Cx + Du)| = {ev.max_output_residual:.1e}, '
                     f'max |x+ - (Ax + Bu{" + w" if ev.noise else ""})| = '
                     f'{ev.max_state_residual:.1e}')
        lines += _inference_lines(ev)
        lines += [f'  note: {n}' for n in ev.notes]
        return '\n'.join(lines)
    emit(args, ev.payload(), text)
    return 0


def _inference_lines(ev):
    """``--infer-horizons``: per player the inferred horizon, its deviation, the next best."""
    lines = []
    for name, fit in ev.inference.items():
        said = ev.horizons[name]
        verdict = ('as announced' if fit.inferred == said
                   else f'announced {horizon_text(said)}')
        nxt = ('' if fit.next_horizon is None else
               f'; next best T = {horizon_text(fit.next_horizon)} ({fit.next_deviation:.3g})')
        lines.append(f'  inferred horizon: {name} plays T = {horizon_text(fit.inferred)} '
                     f'(deviation {fit.inferred_deviation:.3g}, {verdict}){nxt}')
    return lines


# --------------------------------------------------------------------------- key

def cmd_key(args):
    import os
    from ..protocol.auth import write_key_file
    if os.path.exists(args.path):
        raise CliError(
            f'{args.path}: already exists; a key file is never overwritten: choose a new path',
            EXIT_BAD_INPUT)
    try:
        write_key_file(args.path)
    except OSError as err:
        raise CliError(f'{args.path}: cannot create it ({err.strerror}); choose a path in a '
                       'directory you may write '
                       'in', EXIT_BAD_INPUT) from None
    emit(args, {'key_file': args.path, 'mode': '0600'},
         f'wrote a new key to {args.path} (mode 0600): give it to every node of the run '
         f'(lqgame run --key-file {args.path}, -p key_file:={args.path})')
    return 0


# --------------------------------------------------------------------------- replay

def cmd_replay(args):
    import os
    from ..bag import BagError
    from ..runtime.replay import replay
    if args.rate < 0 or not math.isfinite(args.rate):
        raise UsageError('--rate', f'must be >= 0, got {args.rate}',
                         '0 replays as fast as possible, 1 at the recorded speed')
    if args.window < 0:
        raise UsageError('--window', f'must be >= 0, got {args.window}',
                         'it counts messages between waits for acknowledgements, '
                         'e.g. --window 100 (0: no flow control)')
    if args.foxglove is not None:
        return _replay_foxglove(args)
    if args.domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    if not args.network:
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    def log(line):
        print(f'lqgame replay: {line}', file=sys.stderr)
    bar = None
    with contextlib.ExitStack() as stack:
        # a bar at a terminal (not under --json), from the first message
        def progress(done, total):
            nonlocal bar
            if bar is None:
                bar = stack.enter_context(progress_bar(args, total, 'msg', 'replay'))
            bar.update(done)
        try:
            counts = replay(args.bag, rate=args.rate, topics=args.topics,
                            wait_for_subscribers=args.wait_for_subscribers,
                            wait_timeout=args.wait_timeout,
                            log=log, window=args.window, progress=progress)
        except BagError as err:
            raise CliError(str(err), EXIT_BAD_INPUT) from None
    emit(args, {'record': args.bag, 'topics': counts, 'messages': sum(counts.values())},
         lambda: '\n'.join(f'{n:8d}  {t}' for t, n in counts.items()))
    return 0


def _replay_foxglove(args):
    """Serve the recording to Foxglove: ``lqgame replay DIR --foxglove [HOST:]PORT``."""
    from ..bag import BagError
    from ..live.address import exposure_warning, is_loopback, parse_address, require_sdk
    from ..live.recording import serve_recording
    from ..protocol.auth import read_key_file
    if args.topics:
        raise UsageError('--topics', 'is not taken with --foxglove (every topic is served)',
                         'leave --topics out; a client subscribes to the topics it shows')
    host, port = parse_address(args.foxglove)
    require_sdk()
    key = read_key_file(args.key_file, '--key-file') if args.key_file else None
    if not is_loopback(host):
        print(f'lqgame replay: {exposure_warning(host, port)}', file=sys.stderr, flush=True)

    def log(line):
        print(f'lqgame replay: {line}', file=sys.stderr, flush=True)
    try:
        counts = serve_recording(args.bag, host, port, rate=args.rate, key=key,
                                 wait_for_client=args.wait_for_subscribers > 0,
                                 wait_timeout=args.wait_timeout, log=log)
    except BagError as err:
        raise CliError(str(err), EXIT_BAD_INPUT) from None
    emit(args, {'record': args.bag, 'topics': counts, 'messages': sum(counts.values())},
         lambda: '\n'.join(f'{n:8d}  {t}' for t, n in counts.items()))
    return 0


# --------------------------------------------------------------------------- domain

def cmd_domain(args):
    """
    ``lqgame domain [-- CMD ...]``.

    Lease a free ROS_DOMAIN_ID for CMD, or hold one until Ctrl-C.
    """
    from ..launcher import hold_domain, run_in_domain
    command = args.cmd[1:] if args.cmd[:1] == ['--'] else args.cmd
    if not command:
        def show(change):
            domain = change.set['ROS_DOMAIN_ID']
            emit(args, {'domain_id': int(domain), 'set': change.set, 'unset': list(change.unset)},
                 domain)
            sys.stdout.flush()
            if args.quiet:
                return
            exports = ' '.join(f'{k}={v}' for k, v in change.set.items())
            print(f'lqgame domain: holding ROS_DOMAIN_ID {domain} until Ctrl-C; in other '
                  'terminals: '
                  f'export {exports}; unset {" ".join(change.unset)}', file=sys.stderr, flush=True)
        hold_domain(args.domain_id, args.network, announce=show)
        return 0

    def announce(domain):
        if not args.quiet:
            print(f'lqgame domain: ROS_DOMAIN_ID={domain} ROS_AUTOMATIC_DISCOVERY_RANGE='
                  f'{"SUBNET" if args.network else "LOCALHOST"} (leased while {command[0]} runs)',
                  file=sys.stderr, flush=True)
    try:
        return run_in_domain(command, args.domain_id, args.network, announce=announce)
    except FileNotFoundError:
        raise CliError(f'error: {command[0]}: command not found; check its name and PATH (the '
                       'command goes after '
                       '--, e.g. lqgame domain -- bash examples/players_by_hand.sh runs/x)',
                       127) from None
    except PermissionError:
        raise CliError(f'error: {command[0]}: permission denied; make it executable (chmod +x) or '
                       'run it '
                       'through its interpreter, e.g. lqgame domain -- bash SCRIPT', 126) from None


def add_commands(sub, command, game_arg):
    from ..launcher.config import RunConfig
    from ..protocol.wire import NODE_KINDS
    p = command('run', cmd_run, 'run the game as ROS 2 processes (plant, players, recorder)',
                'lqgame run config/paper_example.yaml --stages 60 --horizon p1=3 --horizon p2=8 '
                '--record runs/demo')
    RunConfig.add_arguments(p)

    p = command('node', cmd_node, 'run one node in the foreground (ROS arguments after the name)',
                'lqgame node player --ros-args -p player:=p1 -p horizon:=3')
    p.add_argument('node', choices=sorted(NODE_KINDS), metavar='NODE',
                   help=f'{", ".join(NODE_KINDS[:-1])} or {NODE_KINDS[-1]}')
    p.add_argument('ros_args', nargs=argparse.REMAINDER, metavar='--ros-args ...',
                   help="the node's ROS arguments")

    p = command('evaluate', cmd_evaluate, 'costs of a recorded run, from the recording alone',
                'lqgame evaluate runs/demo')
    p.add_argument('bag', metavar='BAG', help='recording directory or .mcap file')
    p.add_argument('--key-file', metavar='KEY',
                   help="the run's key: check every message's MAC (authenticated runs)")
    p.add_argument('--infer-horizons', action='store_true',
                   help='fit each player\'s horizon (1..--max-horizon, inf) to its controls')
    p.add_argument('--max-horizon', type=int, default=200,
                   help='largest horizon --infer-horizons tries (default 200)')

    p = command('key', cmd_key,
                'write a new run key (for --key-file and -p key_file:=PATH on every node)',
                'lqgame key run.key')
    p.add_argument('path', metavar='PATH',
                   help='the key file to create (mode 0600; must not exist)')

    p = command('replay', cmd_replay, 'republish a recording on its topics',
                'lqgame replay runs/demo --rate 10')
    p.add_argument('bag', metavar='BAG', help='recording directory or .mcap file')
    p.add_argument('--rate', type=float, default=1.0,
                   help='speed factor on the recorded spacing (0: as fast as possible)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics')
    p.add_argument('--wait-for-subscribers', type=int, default=1, metavar='N',
                   help='wait until every replayed topic has N subscribers (default 1; 0: do not '
                        'wait)')
    p.add_argument('--wait-timeout', type=float, default=10.0,
                   help='stop waiting for subscribers after this many seconds (default 10; 0: '
                        'forever)')
    p.add_argument('--window', type=int, default=100, metavar='N',
                   help='flow control: wait for the subscribers to acknowledge every N messages '
                        '(default 100; 0: only at the end)')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: the environment\'s)')
    p.add_argument('--network', action='store_true',
                   help='discover over the subnet (default: this host only)')
    p.add_argument('--foxglove', metavar='[HOST:]PORT',
                   help='serve the recording to the Foxglove app on this address, not on ROS '
                        '(e.g. 8765; docs/live.md); --wait-for-subscribers 1 waits for a client')
    p.add_argument('--key-file', metavar='KEY',
                   help="with --foxglove: the run's key; serve only messages whose MAC checks")

    p = command('domain', cmd_domain,
                'lease a free ROS_DOMAIN_ID and run a command on it (or hold it)',
                'lqgame domain -- bash examples/players_by_hand.sh runs/by_hand')
    p.epilog += ('\n\nWith a command: it runs with ROS_DOMAIN_ID and '
                 'ROS_AUTOMATIC_DISCOVERY_RANGE set (and\n'
                 'ROS_LOCALHOST_ONLY unset); the lease is held until it ends; its exit code is '
                 'passed\n'
                 'through (128+N if signal N ended it; 127: command not found); SIGTERM, SIGHUP '
                 'and\n'
                 'SIGINT reach it. The leased id is printed on stderr.\n'
                 'Without a command: prints the id on stdout and holds the lease until Ctrl-C\n'
                 '(for nodes started by hand in other terminals with export ROS_DOMAIN_ID=<id>);\n'
                 '--json prints {"domain_id", "set", "unset"} there. Scripts in Python:\n'
                 'lqgame_ros.launcher.isolated_domain().')
    p.add_argument('--domain-id', type=int, help='lease this id (default: a free one in 1..101)')
    p.add_argument('--network', action='store_true',
                   help='ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (default LOCALHOST: this host only)')
    p.add_argument('--quiet', '-q', action='store_true',
                   help='do not print the leased id on stderr')
    p.add_argument('cmd', nargs=argparse.REMAINDER, metavar='-- CMD ...',
                   help='the command to run on the leased domain')
