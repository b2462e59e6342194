"""
Docs are reference: measured figures live in docs/benchmarks.md, and its figures are the bench's.

A date-stamped measurement belongs to docs/benchmarks.md (with its machine)
or to bench/results.md, never to another reference page or the Makefile;
the throughput figures docs/benchmarks.md quotes are those of
bench/results.json.
"""

import json
from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / 'docs').glob('*.md'))
DATED = re.compile(r'\b20\d\d-\d\d\b|development machine|development container')


@pytest.mark.parametrize('page', [p for p in DOCS if p.name != 'benchmarks.md']
                         + [ROOT / 'Makefile'],
                         ids=lambda p: p.name)
def test_no_dated_measurement_outside_the_benchmarks_page(page):
    found = [line.strip() for line in page.read_text(encoding='utf-8').splitlines()
             if DATED.search(line)]
    assert not found, f'{page.name}: move these to docs/benchmarks.md: {found}'


def test_the_dated_check_finds_a_date():
    assert DATED.search('measured 2026-12-16 on one host')
    assert not DATED.search('lqgame run --stages 2026')


def _results():
    return json.loads((ROOT / 'bench' / 'results.json').read_text(encoding='utf-8'))['rows']


def test_the_throughput_figures_are_those_of_results_json():
    section = [r for r in _results() if r['section'] == '8 experiment throughput']
    rows = [r for r in section if r['case'].startswith('N=2 60 stages recorded, jobs=')]
    fresh = {r['jobs']: r['runs_per_minute'] for r in rows if r['case'].endswith('fresh players')}
    composed = [r['runs_per_minute'] for r in rows if r['case'].endswith('composed')]
    assert sorted(fresh) == [1, 2, 3], rows
    page = (ROOT / 'docs' / 'benchmarks.md').read_text(encoding='utf-8')
    shown = ' / '.join(f'{fresh[j]:.1f}' for j in sorted(fresh))
    assert f'| {shown} a minute ({" / ".join(str(j) for j in sorted(fresh))} at once) |' in page
    assert len(composed) == 1 and f'| {composed[0]:.1f} a minute |' in page
    for compose in (False, True):   # local runner / scheduler + 1 worker / + 2 workers
        dask = [r for r in section if 'workers' in r and r['compose'] == compose
                and 'plain interpreters' not in r['case']]
        shown = ' / '.join(f'{r["runs_per_minute"]:.1f}'
                           for r in sorted(dask, key=lambda r: r['workers'] or 0))
        assert len(dask) == 3 and f'| {shown} a minute |' in page, shown
