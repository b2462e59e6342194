"""
The horizon's written forms and their one inverse (``core.text.read_horizon``).

Every form a program writes reads back to the same horizon, and nothing
else reads as one.
"""

import json
import math

import pytest
import yaml

from lqgame_ros.core.text import horizon_json, horizon_text, horizon_value, read_horizon


@pytest.mark.parametrize('T', [1, 2, 8, 200, math.inf])
@pytest.mark.parametrize('write', [horizon_text, horizon_value, horizon_json])
def test_every_written_form_reads_back(T, write):
    assert read_horizon(write(T)) == T
    # through the files and messages that carry them
    assert read_horizon(json.loads(json.dumps(write(T)))) == T
    assert read_horizon(yaml.safe_load(yaml.safe_dump({'h': write(T)}))['h']) == T


@pytest.mark.parametrize('value', [0, -3, 2.5, 3.0, True, False, None, '', 'three', '-1',
                                   '+5', float('nan'), -math.inf, 'INF', [3]])
def test_nothing_else_reads_as_a_horizon(value):
    with pytest.raises(ValueError, match='not a horizon'):
        read_horizon(value)
