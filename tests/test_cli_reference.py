"""``lqgame COMMAND --help`` and docs/cli.md are one text: each option table is the parser's."""

from runtime_helpers import ROOT

from lqgame_ros.cli import build_parser
from lqgame_ros.cli.reference import commands, help_rows, rewrite

CLI_MD = ROOT / 'docs' / 'cli.md'


def test_every_option_table_is_the_help_text():
    """docs/cli.md is what ``python -m lqgame_ros.cli.reference docs/cli.md`` writes."""
    text = CLI_MD.read_text(encoding='utf-8')
    assert rewrite(text, build_parser()) == text, (
        'docs/cli.md differs from --help: run python -m lqgame_ros.cli.reference docs/cli.md')


def test_the_rows_are_what_help_prints(capsys):
    """Each row's names and words are in ``lqgame COMMAND --help``'s own output."""
    import pytest

    from lqgame_ros import cli
    for name, sub in commands(build_parser()):
        with pytest.raises(SystemExit):
            cli.main(name.split() + ['--help'])
        shown = ' '.join(capsys.readouterr().out.split())
        for names, text in help_rows(sub):
            assert names.split(',')[0].split()[0] in shown, (name, names)
            words = ' '.join(text.replace(' (required)', '').split())
            assert words[:40] in shown, (name, words)
