"""
Serve a recording to Foxglove clients (``lqgame replay DIR --foxglove [HOST:]PORT``). ROS-free.

The recorded messages are served on the channels a watcher serves (their
recorded CDR bytes, ``ros2msg`` schemas), stamped with their recorded log
times and spaced like them divided by ``rate`` (0: as fast as possible), with
the derived channels computed from the recording by the same
:class:`~lqgame_ros.live.view.RunView`. Before the first message it waits
until a client subscribes to the state (at most ``wait_timeout`` seconds;
0: no limit), as ``lqgame replay`` waits for ROS subscribers.
"""

import time

from ..bag import open_bag
from ..protocol import wire
from .address import check_address
from .server import LiveServer
from .view import RunView

__all__ = ['serve_recording', 'LINGER_S']

LINGER_S = 0.5  # after the last message: serve this long, for the clients to take it


def _wait_for_client(server, wait_timeout, say):
    began = time.monotonic()
    said = False
    while not server.client_settled(wire.STATE_TOPIC):
        waited = time.monotonic() - began
        if wait_timeout > 0 and waited > wait_timeout:
            say(f'warning: no Foxglove client after {wait_timeout:g} s; serving anyway')
            return
        if not said and waited > 0.5:
            said = True
            limit = f'up to {wait_timeout:g} s' if wait_timeout > 0 else 'with no time limit'
            say(
                f'waiting for a Foxglove client on ws://{server.host}:{server.port} ({limit}); '
                'connect '
                'the app now, or --wait-for-subscribers 0 serves without waiting'
            )
        time.sleep(0.02)


def serve_recording(
    path, host, port, rate=1.0, key=None, wait_for_client=True, wait_timeout=10.0, log=None
):
    """
    Serve a recording; return ``{topic: messages served}``.

    Parameters
    ----------
    path : str or os.PathLike
        Recording directory or ``.mcap`` file.
    host, port : str, int
        Where to listen.
    rate : float, optional
        Speed factor on the recorded spacing; 0 serves as fast as possible.
    key : bytes, optional
        The run's key: only messages with a valid MAC are served.
    wait_for_client : bool, optional
        Wait for a client subscribed to the state before the first message.
    wait_timeout : float, optional
        Longest wait for it (0: no limit).
    log : callable, optional
        Called with progress and warning lines.

    Raises
    ------
    BagError
        Not a recording.
    InputError
        The address cannot be served, or the SDK is missing.

    """
    say = log or (lambda line: None)
    bag = open_bag(path)
    check_address(host, port)
    server = LiveServer(host, port, name=f'lqgame replay {bag.path.name}')
    counts = {}

    class Counting:
        """The server, counting what is served."""

        def __getattr__(self, name):
            return getattr(server, name)

        def log(self, topic, data, log_time_ns=None):
            counts[topic] = counts.get(topic, 0) + 1
            server.log(topic, data, log_time_ns)

    try:
        for topic, msgtype in bag.topics.items():
            server.ros_channel(topic, msgtype)
        view = RunView(
            Counting(), key=key, stage_times=False, warn=lambda line: say(f'warning: {line}')
        )
        server.start()
        say(f'serving {bag.path} on ws://{host}:{server.port} (Foxglove)')
        if wait_for_client:
            _wait_for_client(server, wait_timeout, say)
        t0_log = t0_wall = None
        for msg in bag.messages():
            if rate > 0:
                if t0_log is None:
                    t0_log, t0_wall = msg.log_time_ns, time.monotonic()
                delay = t0_wall + (msg.log_time_ns - t0_log) / 1e9 / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            view.take(msg.topic, bytes(msg.data), msg.log_time_ns)
            view.flush()
        time.sleep(LINGER_S)
        say(
            f'served {sum(counts.values())} recorded messages on {len(counts)} topics'
            + (f'; not served: {view.rejections.text()}' if view.rejections.total else '')
        )
        return counts
    finally:
        server.stop()
