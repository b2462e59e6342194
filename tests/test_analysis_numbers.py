"""
The numbers README.md and docs/analysis.md quote for the analysis questions, from the program.

Each is computed here by the command line (``--json``) and must appear in the
documents as printed there, so a change of the program that moves a number
fails until the documents say the new one.
"""

import json

from runtime_helpers import ROOT

from lqgame_ros.cli import main

PAPER = 'config/paper_example.yaml'
BELIEF = 'config/paper_example_p2_belief.yaml'
ANALYSIS = (ROOT / 'docs' / 'analysis.md').read_text(encoding='utf-8')
README = (ROOT / 'README.md').read_text(encoding='utf-8')


def run_json(capsys, *argv):
    code = main([*argv, '--json'])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


def quoted(value, *docs):
    text = f'{value:.6f}'
    for doc in docs:
        assert text in doc, f'{text} not in the document'
    return text


def test_price_of_a_ten_percent_error_in_p2s_model_of_A(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    at_38 = run_json(capsys, 'gap', PAPER, '--horizon', 'p1=3', '--horizon', 'p2=8',
                     '--belief', f'p2={BELIEF}')['players']
    at_inf = run_json(capsys, 'gap', PAPER, '--horizon', 'p1=inf', '--horizon', 'p2=inf',
                      '--belief', f'p2={BELIEF}')['players']
    for block in (at_38['p1'], at_38['p2']):
        quoted(block['cost'], ANALYSIS)
        quoted(block['matched_cost'], ANALYSIS)
    quoted(at_38['p2']['mismatch_cost'], ANALYSIS, README)
    quoted(-at_38['p1']['mismatch_cost'], ANALYSIS, README)
    quoted(at_inf['p2']['mismatch_cost'], ANALYSIS, README)
    quoted(-at_inf['p1']['mismatch_cost'], ANALYSIS, README)
    quoted(at_inf['p2']['cost'], ANALYSIS)
    assert f"{at_38['p2']['gap']:.3e}" in ANALYSIS
    assert at_38['p2']['mismatch_cost'] > 0 > at_38['p1']['mismatch_cost']


def test_horizon_selection_game_of_the_paper_example(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    base = ['horizons', PAPER, '--range', '1:30', '--with-inf', '--horizon', 'p1=3',
            '--horizon', 'p2=8']
    free = run_json(capsys, *base)
    eq = [(e['horizons']['p1'], e['horizons']['p2']) for e in free['equilibria']]
    inf = 'inf'                                                # JSON's spelling of inf
    assert eq == [(inf, T) for T in range(22, 31)] + [(inf, inf)]
    assert '(inf, 22), (inf, 23)' in ANALYSIS and 'p2 at 22 or more' in README
    first = free['equilibria'][0]
    quoted(first['costs']['p1'], ANALYSIS)
    quoted(first['costs']['p2'], ANALYSIS)
    social = free['social_optimum']
    assert (social['horizons']['p1'], social['horizons']['p2']) == (7, 4)
    assert '(7, 4)' in README and 'social optimum (7, 4)' in ANALYSIS
    quoted(social['costs']['p1'], ANALYSIS)
    quoted(social['costs']['p2'], ANALYSIS)
    assert all(social['costs'][n] < min(e['costs'][n] for e in free['equilibria'])
               for n in ('p1', 'p2'))                       # (7, 4) is better for both
    assert [(d['p1'], d['p2']) for d in free['dynamics']] == [(3, 8), (inf, 8), (inf, 22)]
    priced = run_json(capsys, *base, '--compute-cost', 'p1=0.01', '--compute-cost', 'p2=0.01')
    assert [(e['horizons']['p1'], e['horizons']['p2']) for e in priced['equilibria']] == [(5, 3)]
    assert 'only equilibrium is (5, 3)' in README and 'only equilibrium is (5, 3)' in ANALYSIS
    quoted(priced['equilibria'][0]['payoffs']['p1'], ANALYSIS)
    assert [(d['p1'], d['p2']) for d in priced['dynamics']] == [(3, 8), (5, 8), (5, 3)]


def test_the_mismatch_figure_claims(capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(ROOT)
    data = run_json(capsys, 'plot', 'mismatch', PAPER, '--player', 'p2', '--scale',
                    'A=0.8:1.2:21', '--horizon', 'p1=3', '--horizon', 'p2=8',
                    '-o', str(tmp_path / 'm.png'))
    p1, p2 = (data['players'][n]['cost'] for n in ('p1', 'p2'))
    assert all(b < a for a, b in zip(p1, p1[1:]))            # p1's cost falls steadily
    best = data['factors'][min(range(21), key=p2.__getitem__)]
    assert abs(best - 1.05) <= 0.011 and 'near a scale of 1.05' in ANALYSIS   # grid step 0.02
