"""
Write docs/cli.md's option tables from the parser: ``--help`` and the reference are one text.

``python -m lqgame_ros.cli.reference docs/cli.md`` rewrites, in every
``lqgame COMMAND`` section, the table under ``| option | meaning |`` with the
command's options as ``lqgame COMMAND --help`` says them (names, metavar,
help, choices, ``(required)``); the prose around the tables is left alone.
``tests/test_cli_reference.py`` fails when the file is not what this writes.
"""

import argparse
import re
import sys

__all__ = ['help_rows', 'option_table', 'commands', 'rewrite']

TABLE_HEAD = '| option | meaning |\n|---|---|\n'


def commands(parser, prefix=''):
    """
    Yield ``(name, parser)`` of every command, nested ones as ``plot gains``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The ``lqgame`` parser.
    prefix : str, optional
        The enclosing commands' names.

    Yields
    ------
    tuple of (str, argparse.ArgumentParser)
        A command that takes options (no subcommands of its own).

    """
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if any(isinstance(a, argparse._SubParsersAction) for a in sub._actions):
                    yield from commands(sub, f'{prefix}{name} ')
                else:
                    yield f'{prefix}{name}', sub


def help_rows(sub):
    """
    Return a command's options as ``--help`` says them.

    Parameters
    ----------
    sub : argparse.ArgumentParser
        The command's parser.

    Returns
    -------
    list of tuple of (str, str)
        ``(names, help)``: ``--horizon, -T HORIZON`` and its help, with the
        choices and ``(required)`` as the parser has them.

    """
    rows = []
    for action in sub._actions:
        if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
            continue
        shown = action.metavar
        if shown is None and action.choices:   # as argparse shows it: {a,b}
            shown = '{' + ','.join(map(str, action.choices)) + '}'
        if action.option_strings:
            names = ', '.join(action.option_strings)
            if action.nargs != 0:
                names += f' {shown or action.dest.upper()}'
        else:
            names = shown or action.dest
        text = (action.help or '') % {'default': action.default}
        if action.choices and action.metavar and action.option_strings:
            text += f' ({", ".join(map(str, action.choices))})'
        if action.required and action.option_strings:
            text += ' (required)'
        rows.append((names, text.strip()))
    return rows


def option_table(sub):
    """
    Return a command's option table in Markdown.

    Parameters
    ----------
    sub : argparse.ArgumentParser
        The command's parser.

    Returns
    -------
    str
        The table, its head included.

    """
    return TABLE_HEAD + ''.join(f'| `{names}` | {text.replace("|", chr(92) + "|")} |\n'
                                for names, text in help_rows(sub))


def rewrite(text, parser):
    """
    Return docs/cli.md with every command's option table written from ``parser``.

    Parameters
    ----------
    text : str
        The reference as it is.
    parser : argparse.ArgumentParser
        The ``lqgame`` parser.

    Returns
    -------
    str
        The reference with the tables replaced.

    Raises
    ------
    ValueError
        A command has no section or no option table in ``text``.

    """
    for name, sub in commands(parser):
        head = re.search(rf'^#+ `lqgame {re.escape(name)}`\n', text, re.M)
        if head is None:
            raise ValueError(f'docs/cli.md has no section "lqgame {name}"')
        table = re.compile(r'^\| option \| meaning \|\n\|---\|---\|\n(?:\|.*\n)*', re.M)
        found = table.search(text, head.end())
        if found is None:
            raise ValueError(f'docs/cli.md: "lqgame {name}" has no option table')
        text = text[:found.start()] + option_table(sub) + text[found.end():]
    return text


def main(argv=None):
    """Rewrite the file named on the command line (default ``docs/cli.md``)."""
    from . import build_parser
    argv = sys.argv[1:] if argv is None else argv
    path = argv[0] if argv else 'docs/cli.md'
    with open(path, encoding='utf-8') as fh:
        text = fh.read()
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(rewrite(text, build_parser()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
