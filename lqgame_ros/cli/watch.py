"""
``lqgame watch``: serve the runs of a ROS domain to the Foxglove app while they play.

The watcher node (:mod:`lqgame_ros.live.watcher`) runs in this process;
rclpy and the SDK are imported only when the command runs. ``--print-layout``
prints the path of the shipped Foxglove layout. docs/live.md is the guide.
"""

import sys

from .errors import UsageError

__all__ = ['add_commands', 'LAYOUT']

LAYOUT = 'lqgame_live.foxglove.json'


def layout_path():
    """Return the path of the shipped Foxglove layout (``None`` if it is not installed)."""
    from ..resources import config_path

    return config_path(LAYOUT)


def _node_args(args, host, port):
    from ..launcher.config import ros_param_text

    params = {
        'host': host,
        'port': port,
        'follow': args.follow,
        'client_wait_s': float(args.client_wait),
    }
    if args.run_id:
        params['run_id'] = args.run_id
    if args.key_file:
        params['key_file'] = args.key_file
    out = ['lqgame-watch', '--ros-args']
    for name, value in params.items():
        out += ['-p', f'{name}:={ros_param_text(value)}']
    return out


def cmd_watch(args):
    import os

    if args.print_layout:
        path = layout_path()
        if path is None:
            print(
                'lqgame watch: error: the Foxglove layout is not installed; reinstall the package',
                file=sys.stderr,
            )
            return 1
        print(path)
        return 0
    from ..live.address import (
        check_address,
        exposure_warning,
        is_loopback,
        parse_address,
        require_sdk,
    )

    host, port = parse_address(args.foxglove)
    require_sdk()
    check_address(host, port)
    if args.key_file:
        from ..protocol.auth import read_key_file

        read_key_file(args.key_file, '--key-file')
    if args.run_id:
        from ..protocol.codec import RUN_ID_RE

        if not RUN_ID_RE.fullmatch(args.run_id):
            raise UsageError(
                '--run-id',
                f'{args.run_id[:40]!r} is not a run id',
                'it is printed by lqgame run and in every event, e.g. --run-id r1042e23d8bf',
            )
    if args.client_wait < 0:
        raise UsageError(
            '--client-wait',
            f'must be >= 0, got {args.client_wait}',
            'seconds to wait for a Foxglove client, e.g. --client-wait 10 (0: none)',
        )
    if not is_loopback(host):
        print(f'lqgame watch: {exposure_warning(host, port)}', file=sys.stderr, flush=True)
    if args.domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    if not args.network:
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    shown = f'[{host}]' if ':' in host else host
    print(
        f'lqgame watch: serving the runs of ROS_DOMAIN_ID {os.environ.get("ROS_DOMAIN_ID", "0")} '
        'on '
        f'ws://{shown}:{port} once a run announces itself'
        + ('; until Ctrl-C (--follow)' if args.follow else '; until it ends'),
        file=sys.stderr,
        flush=True,
    )
    from ..live.watcher import WatchNode
    from ..runtime.common import leave, run_node

    return leave(run_node(WatchNode, _node_args(args, host, port), 'lqgame_watch'))


def add_commands(sub, command, game_arg):
    p = command(
        'watch',
        cmd_watch,
        'serve the runs of a ROS domain to the Foxglove app while they play',
        'lqgame watch --foxglove 127.0.0.1:8765',
    )
    p.add_argument(
        '--foxglove',
        default='127.0.0.1:8765',
        metavar='[HOST:]PORT',
        help='the address to serve on (default 127.0.0.1:8765, the app\'s default; another '
        'host only when given, with a warning: the protocol has no authentication)',
    )
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: the environment\'s)')
    p.add_argument(
        '--network', action='store_true', help='discover over the subnet (default: this host only)'
    )
    p.add_argument(
        '--run-id', help='serve this run only (default: the first that announces itself)'
    )
    p.add_argument(
        '--follow', action='store_true', help='after a run ends, serve the next ones too'
    )
    p.add_argument(
        '--key-file',
        metavar='KEY',
        help="the run's key (authenticated runs): serve only messages whose MAC checks",
    )
    p.add_argument(
        '--client-wait',
        type=float,
        default=10.0,
        metavar='S',
        help='before reading the run\'s streams, wait this long at most for a client '
        '(default 10; a plant that waits for the watcher waits with it; 0: none)',
    )
    p.add_argument(
        '--print-layout',
        action='store_true',
        help='print the path of the shipped Foxglove layout and exit',
    )
