"""``lqgame COMMAND --help`` and docs/cli.md are one text: each option table is the parser's."""

import argparse
import re

from conftest import ROOT

from lqgame_ros.cli import build_parser

CLI_MD = (ROOT / 'docs' / 'cli.md').read_text(encoding='utf-8')


def _commands(parser, prefix=''):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                nested = any(isinstance(a, argparse._SubParsersAction) for a in sub._actions)
                if nested:
                    yield from _commands(sub, f'{prefix}{name} ')
                else:
                    yield f'{prefix}{name}', sub


def help_rows(sub):
    """The rows of a command's option table, as ``--help`` says them: ``(names, help)``."""
    rows = []
    for action in sub._actions:
        if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
            continue
        if action.option_strings:
            names = ', '.join(action.option_strings)
            if action.nargs != 0:
                metavar = action.metavar or action.dest.upper()
                names += f' {metavar}'
        else:
            names = action.metavar or action.dest
        text = (action.help or '') % {'default': action.default}
        if action.choices and not isinstance(action, argparse._SubParsersAction) and action.option_strings:
            text += f' ({", ".join(map(str, action.choices))})'
        rows.append((names, text.strip()))
    return rows


def doc_rows(command):
    """The option table of ``lqgame COMMAND``'s section of docs/cli.md: ``(names, help)``."""
    head = re.search(rf'^#+ `lqgame {re.escape(command)}`\n', CLI_MD, re.M)
    if not head:
        return None
    body = CLI_MD[head.end():]
    table = re.search(r'^\| option \| meaning \|\n\|---\|---\|\n((?:\|.*\n)+)', body, re.M)
    if not table:
        return None
    rows = []
    for line in table.group(1).splitlines():
        cells = [c.strip() for c in line.strip('|').split(' | ')]
        rows.append((cells[0].strip('`'), cells[1].replace('\\|', '|') if len(cells) > 1 else ''))
    return rows


def test_every_option_table_is_the_help_text():
    mismatches = []
    for name, sub in _commands(build_parser()):
        want = help_rows(sub)
        got = doc_rows(name)
        if got != want:
            got = got or []
            mismatches.append((name, [r for r in want if r not in got], [r for r in got if r not in want]))
    assert not mismatches, '\n'.join(f'lqgame {n}: help has {a}, docs have {b}' for n, a, b in mismatches)
