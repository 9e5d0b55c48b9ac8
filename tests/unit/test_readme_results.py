"""Every number of the README's results comes from benchmarks/RESULTS.md: each results block is
a copy of the section of that name (benchmarks/update_readme.py), and each section says its
command, date and machine."""

from __future__ import annotations

import re
import sys

from conftest import REPO

sys.path.insert(0, str(REPO / 'benchmarks'))
from results_file import RESULTS, sections, write_section  # noqa: E402
from update_readme import README, readme_blocks, updated  # noqa: E402


def test_readme_results_blocks_are_the_results_file_sections():
    readme, results = README.read_text(), RESULTS.read_text()
    blocks, found = readme_blocks(readme), sections(results)
    assert blocks, 'the README has no results block'
    assert set(blocks) <= set(found), f'no section for {sorted(set(blocks) - set(found))}'
    stale = sorted(name for name, body in blocks.items() if body != found[name])
    assert not stale, (f'README results blocks {stale} differ from benchmarks/RESULTS.md: run '
                       '`.venv/bin/python benchmarks/update_readme.py`')
    assert updated(readme, results) == readme


def test_every_measured_section_names_its_command_date_and_machine():
    for name, body in sections(RESULTS.read_text()).items():
        if body.startswith('Not measured'):
            assert '`' in body, name  # it names the command that measures it
            continue
        assert re.search(r'Command: `[^`]+`|`[^`]+` \(', body), f'{name}: no command'
        assert re.search(r'20\d\d-\d\d-\d\d', body), f'{name}: no date'
        assert re.search(r'logical CPUs', body), f'{name}: no machine'


def test_no_measured_metres_outside_the_results_blocks():
    """Accuracy figures (metres with two decimals) live in the results blocks only."""
    readme = README.read_text()
    outside = re.sub(r'<!-- results:[\w-]+ -->.*?<!-- /results -->', '', readme, flags=re.S)
    outside = re.sub(r'```.*?```', '', outside, flags=re.S)  # code and its sample output
    assert not re.findall(r'\b\d+\.\d\d m\b', outside)


def test_a_section_is_replaced_in_place_and_copied_into_its_block(tmp_path):
    results = tmp_path / 'RESULTS.md'
    write_section('a', 'first', 'x', results)
    write_section('b', 'second', 'y', results)
    write_section('a', 'Command: `c`. new', 'x', results)
    assert sections(results.read_text()) == {'a': 'Command: `c`. new', 'b': 'second'}
    readme = 'top\n<!-- results:a -->\n<!-- /results -->\nmiddle\n<!-- results:b -->\nold\n' \
             '<!-- /results -->\nend\n'
    assert updated(readme, results.read_text()) == (
        'top\n<!-- results:a -->\nCommand: `c`. new\n<!-- /results -->\nmiddle\n'
        '<!-- results:b -->\nsecond\n<!-- /results -->\nend\n')
