#!/usr/bin/env python3
"""`make demo` (or `make demo DATA=...`) as a measurement: runs `ipin-loc demo`, then writes its
table of every stage's error into benchmarks/RESULTS.md (section `demo` for the simulated
walks, `demo_real` for --data) with the command, date, machine and wall time.

    .venv/bin/python benchmarks/eval_demo.py [--data ../shared/data/ipin2023] [--seed 0]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results_file import provenance, write_section


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', help='folder of real logs (default: the simulated walks)')
    parser.add_argument('--seed', type=int, default=0, help='simulator and training seed')
    parser.add_argument('--out', default='demo_out', help="the demo's work folder")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='eval-demo-') as tmp:
        table = Path(tmp) / 'demo.md'
        argv = ['demo', '--seed', str(args.seed), '--out', args.out, '--markdown', str(table)]
        argv += ['--data', args.data] if args.data else []
        started = time.perf_counter()
        rc = subprocess.call([sys.executable, '-m', 'ipin_loc_nodes.cli', *argv])
        minutes = (time.perf_counter() - started) / 60
        if rc != 0:
            print(f'eval_demo: ipin-loc demo failed (exit {rc}); RESULTS.md unchanged',
                  file=sys.stderr)
            return rc
        body = table.read_text()
    if args.data:
        name, config = 'demo_real', (
            'IPIN 2023 validation split: trained on repetitions 01-02 and trials 51, 52 '
            '(26 logs), each repetition03 log (12) streamed through the graph at --max; '
            f'seed {args.seed}; pooled IPIN metric (distance + 15 m per wrong floor) at every '
            'landmark but the first')
        command = f'make demo DATA={args.data}'
    else:
        name, config = 'demo', (
            'simulated building, 16 training walks (4 routes x 4 walkers) and 3 test walks '
            f'repeating those routes, seed {args.seed}, streamed through the graph at --max; '
            'pooled IPIN metric at every landmark but the first')
        command = 'make demo'
    write_section(name, f'{provenance(command, config, minutes)}\n\n{body}',
                  'benchmarks/eval_demo.py')
    print(f'eval_demo: wrote section {name} of benchmarks/RESULTS.md')
    return 0


if __name__ == '__main__':
    sys.exit(main())
