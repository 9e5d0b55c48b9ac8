#!/usr/bin/env python3
"""`ipin-loc ablate` as a measurement: the ablation table of the validation split written into
benchmarks/RESULTS.md (section `ablation`) with the command, date, machine and wall time.

    .venv/bin/python benchmarks/eval_ablation.py [--data ../shared/data/ipin2023/logfiles]
        [--seed 0]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from results_file import REPO, provenance, write_section

DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA, help='folder of real logs')
    parser.add_argument('--seed', type=int, default=0, help='training seed')
    parser.add_argument('--out', type=Path, default=REPO / 'out' / 'ablation',
                        help="the ablation's work folder")
    args = parser.parse_args(argv)
    command = ['ablate', '--data', str(args.data), '--seed', str(args.seed), '--out',
               str(args.out)]
    started = time.perf_counter()
    rc = subprocess.call([sys.executable, '-m', 'ipin_loc_nodes.cli', *command])
    minutes = (time.perf_counter() - started) / 60
    if rc != 0:
        print(f'eval_ablation: ipin-loc ablate failed (exit {rc}); RESULTS.md unchanged',
              file=sys.stderr)
        return rc
    table = '\n'.join(line for line in (args.out / 'ablation.md').read_text().splitlines()
                      if line.startswith('|'))
    config = (f'train on repetitions 01-02 and trials 51, 52 (26 logs), validate on the 12 '
              f'repetition03 logs, each from its first landmark; seed {args.seed}; pooled IPIN '
              'metric (distance + 15 m per wrong floor), batch pipeline')
    write_section('ablation', f'{provenance("ipin-loc ablate", config, minutes)}\n\n{table}\n',
                  'benchmarks/eval_ablation.py')
    print('eval_ablation: wrote section ablation of benchmarks/RESULTS.md')
    return 0


if __name__ == '__main__':
    sys.exit(main())
