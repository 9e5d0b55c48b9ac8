#!/usr/bin/env python3
"""Copy the sections of benchmarks/RESULTS.md into the README's results blocks.

A README block `<!-- results:NAME -->` ... `<!-- /results -->` holds a copy of the RESULTS.md
section NAME (its command, date, machine, configuration and table), so every number in the
README comes from the one results file. Run it after any command that rewrote a section:

    .venv/bin/python benchmarks/update_readme.py           # rewrite README.md
    .venv/bin/python benchmarks/update_readme.py --check   # exit 1 when a block is stale
"""

from __future__ import annotations

import argparse
import re
import sys

from results_file import REPO, RESULTS, sections

README = REPO / 'README.md'
# A block: its opening marker, a body without another marker (maybe empty), its closing one.
BLOCK = re.compile(r'(?P<open><!-- results:(?P<name>[\w-]+) -->\n)'
                   r'(?P<body>(?:(?!<!-- /?results).)*?)(?P<close>\n?<!-- /results -->)', re.S)


def readme_blocks(text: str) -> dict[str, str]:
    return {m['name']: m['body'].rstrip('\n') for m in BLOCK.finditer(text)}


def updated(readme: str, results: str) -> str:
    """The README with every results block replaced by its RESULTS.md section; KeyError names
    a block whose section does not exist."""
    found = sections(results)
    missing = sorted(set(readme_blocks(readme)) - set(found))
    if missing:
        raise KeyError(f'README results blocks without a section in {RESULTS.name}: {missing}')
    return BLOCK.sub(lambda m: f"{m['open']}{found[m['name']]}\n<!-- /results -->", readme)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--check', action='store_true', help='write nothing; exit 1 if stale')
    args = parser.parse_args(argv)
    readme = README.read_text()
    try:
        new = updated(readme, RESULTS.read_text())
    except KeyError as exc:
        print(f'update_readme: {exc.args[0]}', file=sys.stderr)
        return 1
    if new == readme:
        print('README.md results blocks are up to date')
        return 0
    if args.check:
        print('README.md results blocks differ from benchmarks/RESULTS.md: run '
              '`.venv/bin/python benchmarks/update_readme.py`', file=sys.stderr)
        return 1
    README.write_text(new)
    print(f'updated {sum(1 for _ in BLOCK.finditer(new))} results blocks in README.md')
    return 0


if __name__ == '__main__':
    sys.exit(main())
