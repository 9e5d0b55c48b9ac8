#!/usr/bin/env python3
"""Soak: replay determinism under load. Every shared *_repetition03 log streamed twice with
`ipin-loc run --max` while a busy loop holds one core; every run must succeed and write an
EST.csv byte-identical to `ipin-loc run --batch` of the same log.

    python benchmarks/soak.py --model MODEL [--data DIR] [--repeats 2] [--pattern repetition03]

Prints one line per run and a summary; exit status 1 when any run failed or differed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'


def busy_core() -> subprocess.Popen:
    """A process that keeps one core busy (CPU contention beside the graph)."""
    return subprocess.Popen([sys.executable, '-c', 'while True: pass'])


def run(argv: list[str]) -> tuple[int, str, float]:
    t = time.monotonic()
    res = subprocess.run([sys.executable, '-m', 'ipin_loc_nodes.cli', *argv],
                         capture_output=True, text=True)
    return res.returncode, res.stdout + res.stderr, time.monotonic() - t


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', required=True, type=Path)
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA)
    parser.add_argument('--pattern', default='repetition03')
    parser.add_argument('--repeats', type=int, default=2)
    parser.add_argument('--single-process', action='store_true')
    args = parser.parse_args()
    logs = sorted(args.data.glob(f'*{args.pattern}*.txt'))
    if not logs:
        print(f'soak: no *{args.pattern}*.txt in {args.data}', file=sys.stderr)
        return 2
    tmp = Path(tempfile.mkdtemp(prefix='ipin-soak-'))
    batch = {}
    for log in logs:
        out = tmp / f'{log.stem}.batch.csv'
        rc, text, _ = run(['run', '--model', str(args.model), '--log', str(log), '--out',
                           str(out), '--batch'])
        if rc:
            print(f'soak: batch failed on {log.name}:\n{text}', file=sys.stderr)
            return 1
        batch[log] = out.read_bytes()
    busy = busy_core()
    failures = []
    try:
        for rep in range(args.repeats):
            for log in logs:
                out = tmp / f'{log.stem}.{rep}.csv'
                extra = ['--single-process'] if args.single_process else []
                rc, text, wall = run(['run', '--model', str(args.model), '--log', str(log),
                                      '--out', str(out), '--max', '--quiet', '--no-progress',
                                      *extra])
                same = rc == 0 and out.read_bytes() == batch[log]
                summary = text.strip().splitlines()[-1] if text.strip() else ''
                print(f'[soak] {rep + 1}/{args.repeats} {log.name}: '
                      f'{"identical to batch" if same else "FAILED"} ({wall:.1f} s) {summary}',
                      flush=True)
                if not same:
                    failures.append((log.name, rep, text[-2000:]))
    finally:
        busy.kill()
    n = args.repeats * len(logs)
    print(f'soak: {n - len(failures)} of {n} runs byte-identical to batch '
          f'({len(logs)} logs x {args.repeats}, one core kept busy)')
    for name, rep, text in failures:
        print(f'--- {name} run {rep + 1}:\n{text}', file=sys.stderr)
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
