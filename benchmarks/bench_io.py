#!/usr/bin/env python3
"""I/O benchmark: parse and convert time per log, player real-time factor at --max.

`python benchmarks/bench_io.py [--data DIR] [--limit N]` prints Markdown tables. Uses the real
IPIN 2023 logs when present (IPIN_DATA or ../shared/data/ipin2023), else a simulated log. The
player is timed on the largest log with a counting subscriber in a separate process.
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
sys.path.insert(0, str(REPO / 'benchmarks'))
from results_file import machine  # noqa: E402  (one definition, RESULTS.md's)


def find_logs(data: Path | None, tmp: Path) -> tuple[list[Path], str]:
    folder = Path(data or os.environ.get('IPIN_DATA', DEFAULT_DATA)) / 'logfiles'
    logs = sorted(folder.glob('*.txt'))
    if logs:
        return logs, f'real IPIN 2023 logs in {folder}'
    from ipin_loc_nodes.sim import simulate

    return simulate(tmp / 'sim', seed=1, n_train=1, n_test=0, duration_s=300.0), \
        f'no real logs at {folder}: one simulated 300 s log'


def bench_player(bag: Path) -> dict:
    from ipin_loc_nodes.bag.format import read_summary
    from ipin_loc_nodes.runtime.domain_lease import lease_domain

    lease = lease_domain()  # held until the process ends
    domain = str(lease.id)
    env = {**os.environ, 'ROS_DOMAIN_ID': domain, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    summary = read_summary(bag)
    sub = subprocess.Popen([sys.executable, str(REPO / 'tests' / 'ros_count_subscriber.py'),
                            str(bag), '20'], env=env, stdout=subprocess.PIPE, text=True)
    try:
        if sub.stdout.readline().strip() != 'READY':
            raise RuntimeError('subscriber did not start')
        from ipin_loc_nodes.bag.player import PlayOptions, play

        stats = play(bag, PlayOptions(max_speed=True, wait_for_subscribers=tuple(summary.topics),
                                      wait_timeout=30.0))
        out, _ = sub.communicate(timeout=120)
    finally:
        if sub.poll() is None:
            sub.kill()
    received = json.loads(out.strip().splitlines()[-1])
    return {'stats': stats, 'sent': summary.message_count,
            'received': sum(received['counts'].values()),
            'order_errors': len(received['order_errors'])}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=None, help='IPIN data folder')
    parser.add_argument('--limit', type=int, default=0, help='only the N largest logs (0: all)')
    args = parser.parse_args()

    from ipin_loc_nodes.bag.converter import convert
    from ipin_loc_nodes.data.getsensordata import parse_logfile

    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        logs, source = find_logs(args.data, tmp)
        logs.sort(key=lambda p: p.stat().st_size, reverse=True)
        if args.limit:
            logs = logs[:args.limit]
        print(f'# ipin-loc I/O benchmark\n\nMachine: {machine()}\n\nData: {source}\n')
        print('| log | MB | parse s | convert s | messages | log s |')
        print('| --- | ---: | ---: | ---: | ---: | ---: |')
        parse_times, convert_times = [], []
        for log_path in logs:
            t0 = time.perf_counter()
            parse_logfile(log_path)
            parse_s = time.perf_counter() - t0
            stats = convert(log_path, tmp / f'{log_path.stem}.mcap')
            parse_times.append(parse_s)
            convert_times.append(stats.seconds)
            print(f'| {log_path.stem} | {log_path.stat().st_size / 1e6:.2f} | {parse_s:.3f} | '
                  f'{stats.seconds:.3f} | {stats.total_messages} | {stats.log_duration_s:.1f} |')
        print(f'\nParse: largest log {parse_times[0]:.3f} s (target < 1 s), '
              f'max {max(parse_times):.3f} s. Convert (parse included): largest '
              f'{convert_times[0]:.3f} s, total {sum(convert_times):.1f} s for {len(logs)} logs.')

        bag = tmp / f'{logs[0].stem}.mcap'
        result = bench_player(bag)
        stats = result['stats']
        print('\n| player --max, largest log | value |\n| --- | ---: |')
        print(f'| messages sent / received | {result["sent"]} / {result["received"]} |')
        print(f'| order errors | {result["order_errors"]} |')
        print(f'| log duration s | {stats.log_duration_s:.1f} |')
        print(f'| wall s | {stats.wall_s:.2f} |')
        print(f'| real-time factor | {stats.real_time_factor:.1f} |')
        print(f'| messages/s | {stats.messages / stats.wall_s:.0f} |')
        print(f'| publish retries (queue full) | {stats.publish_retries} |')
    return 0 if result['sent'] == result['received'] else 1


if __name__ == '__main__':
    sys.exit(main())
