#!/usr/bin/env python3
"""Memory benchmark: peak RSS of `info`, `convert` and the streaming parse on a long log.

`python benchmarks/bench_parse_memory.py [--size-mb 100] [--data DIR]` writes a GetSensorData
log of about SIZE MB (a real IPIN 2023 log, or a simulated one, repeated with its stamps
shifted, so every line is a valid one), then runs each reader in a fresh process and reports
its peak resident memory (VmHWM) beside that of the bare imports, for this log and one a
quarter of its size: flat in log length means the two agree. The batch path
(`parse_logfile`, which holds the log's arrays) is shown for comparison. Prints one Markdown
table row, `parse memory`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023'

# What each measured process does; the imports of all of them come first, so the baseline
# ('imports') is the same process without the work.
TASKS = {
    'imports': '',
    'info': 'from ipin_loc_nodes.cli import main; main(["info", LOG])',
    'convert': 'from ipin_loc_nodes.cli import main; '
               'assert main(["convert", LOG, OUT, "--log-frame"]) == 0',
    'summarize': 'from ipin_loc_nodes.data.getsensordata import summarize_logfile; '
                 'summarize_logfile(LOG)',
    'parse_logfile': 'from ipin_loc_nodes.data.getsensordata import parse_logfile; '
                     'parse_logfile(LOG)',
}
PRELUDE = ('import json, sys, time; import ipin_loc_nodes.cli, '
           'ipin_loc_nodes.bag.converter, ipin_loc_nodes.commands.info, '
           'ipin_loc_nodes.commands.convert; LOG, OUT = sys.argv[1], sys.argv[2]; '
           't0 = time.perf_counter()\n')
# VmHWM, the peak RSS of this process's own memory: ru_maxrss would keep the peak of the
# process that started it (Linux carries it across fork and exec), 881 MB under make bench.
REPORT = ('\nhwm = next(int(line.split()[1]) for line in open("/proc/self/status") '
          'if line.startswith("VmHWM:"))'
          '\nprint(json.dumps({"rss_mb": hwm / 1024, "s": time.perf_counter() - t0}))')


def source_log(data: Path | None, tmp: Path) -> Path:
    folder = Path(data or os.environ.get('IPIN_DATA', DEFAULT_DATA)) / 'logfiles'
    logs = sorted(folder.glob('*.txt'), key=lambda p: p.stat().st_size)
    if logs:
        return logs[-1]
    from ipin_loc_nodes.sim import simulate

    return simulate(tmp / 'sim', seed=1, n_train=1, n_test=0, duration_s=300.0)[0]


def long_log(source: Path, size_mb: float, out: Path) -> Path:
    """`source` repeated until `out` has size_mb MB; copy k is shifted by k times its span."""
    lines = source.read_text(encoding='utf-8', errors='replace').split('\n')
    header = [line for line in lines if line.startswith('%')]
    data = [line.split(';') for line in lines if line and not line.startswith('%')]
    stamps = [float(f[1]) for f in data if len(f) > 1 and _number(f[1])]
    span = max(stamps) - min(stamps) + 1.0
    with open(out, 'w', encoding='utf-8') as f:
        f.write('\n'.join(header) + '\n')
        k = 0
        while f.tell() < size_mb * 1e6:
            shift = k * span
            for fields in data:
                if len(fields) > 1 and _number(fields[1]):
                    fields = [fields[0], f'{float(fields[1]) + shift:.4f}', *fields[2:]]
                f.write(';'.join(fields) + '\n')
            k += 1
    return out


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def measure(task: str, log: Path, out: Path) -> dict:
    code = PRELUDE + TASKS[task] + REPORT
    proc = subprocess.run([sys.executable, '-c', code, str(log), str(out)],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


FLAT = ('info', 'convert', 'summarize')  # the commands whose memory must not grow with the log


def measure_sizes(source: Path, size_mb: float, tmp: Path) -> tuple[str, str, bool]:
    """(value, how, met) of the 'parse memory' row: every task's peak RSS on a `size_mb` log
    made of `source` repeated, and on a quarter of it; met: the FLAT tasks' peaks on the two
    within 10 % + 10 MB of each other."""
    t0 = time.perf_counter()
    logs = {size: long_log(source, size, tmp / f'log_{size:g}mb.txt')
            for size in (size_mb / 4, size_mb)}
    print(f'[bench] logs written in {time.perf_counter() - t0:.0f} s from {source.name}',
          file=sys.stderr)
    peak: dict[float, dict[str, dict]] = {}
    for size, log in logs.items():
        peak[size] = {task: measure(task, log, tmp / 'out.mcap') for task in TASKS}
        print(f'[bench] {size:g} MB: ' + ', '.join(
            f'{t} {r["rss_mb"]:.0f} MB {r["s"]:.1f} s' for t, r in peak[size].items()),
            file=sys.stderr)
        log.unlink()
    small, big = peak[size_mb / 4], peak[size_mb]
    base = big['imports']['rss_mb']

    def pair(label: str, task: str) -> str:
        return f'{label} {big[task]["rss_mb"]:.0f} MB ({small[task]["rss_mb"]:.0f} MB at ' \
               f'{size_mb / 4:g} MB)'

    value = (f'{pair("info", "info")}, {pair("convert", "convert")}, '
             f'{pair("streaming parse", "summarize")}; imports alone {base:.0f} MB; batch '
             f'{pair("parse_logfile", "parse_logfile")}')
    how = (f'peak RSS (VmHWM) of a fresh process per command on a {size_mb:g} MB '
           f'log ({source.name} repeated) and on a quarter of it: '
           '`benchmarks/bench_parse_memory.py`')
    met = all(big[t]['rss_mb'] <= 1.1 * small[t]['rss_mb'] + 10.0 for t in FLAT)
    return value, how, met


def rows(logs: list[Path], tmp: Path, size_mb: float = 100.0) -> list[tuple]:
    """The `make bench` row (run_benchmarks.py): the largest of `logs` as the source."""
    source = max(logs, key=lambda p: Path(p).stat().st_size)
    folder = Path(tmp) / 'parse_memory'
    folder.mkdir(parents=True, exist_ok=True)
    value, how, met = measure_sizes(Path(source), size_mb, folder)
    return [('parse memory', value, 'info, convert, streaming parse: flat in log length',
             met, how)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--size-mb', type=float, default=100.0)
    parser.add_argument('--data', type=Path)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='bench-parse-memory-') as tmp:
        tmp = Path(tmp)
        value, how, _ = measure_sizes(source_log(args.data, tmp), args.size_mb, tmp)
    print('| metric | value | target | how measured |')
    print('| --- | --- | --- | --- |')
    print(f'| parse memory | {value} | info, convert, streaming parse: flat in log length '
          f'| {how} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
