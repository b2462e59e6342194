"""Progress bars appear for a person at a terminal and step aside otherwise."""

import io
import types

from lqgame_ros.cli import util as cliutil


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_bar_only_at_a_terminal_and_not_under_json(monkeypatch):
    args = types.SimpleNamespace(json=False)
    with cliutil.progress_bar(args, 1000, 'step', 'x') as bar:  # pytest captures: not a terminal
        assert bar._bar is None
        bar.update(10)
    monkeypatch.setattr(cliutil.sys, 'stdout', _Tty())
    err = _Tty()
    monkeypatch.setattr(cliutil.sys, 'stderr', err)
    with cliutil.progress_bar(types.SimpleNamespace(json=True), 1000, 'step', 'x') as bar:
        assert bar._bar is None
    with cliutil.progress_bar(args, 1000, 'step', 'sweep') as bar:
        assert bar._bar is not None
        bar.update(400)
        bar.update(400)  # absolute counts: no double counting
        assert bar._bar.n == 400
    assert 'sweep' in err.getvalue()
