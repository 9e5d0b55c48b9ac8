"""Summarise a GetSensorData logfile: duration, sensors and rates, scans, landmarks, skipped
lines."""

from __future__ import annotations

import argparse
import sys

from ipin_loc_nodes.commands.errors import failure
from ipin_loc_nodes.data.getsensordata import LogfileError, LogSummary, summarize_logfile


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('logs', nargs='+', metavar='LOG', help='GetSensorData logfile(s)')


def format_info(log) -> str:
    """The report of a LogSummary (or of a parsed SensorLog)."""
    log = log if isinstance(log, LogSummary) else LogSummary.of(log)
    lines = [
        f'file:        {log.path}',
        f'phone:       {log.manufacturer} {log.phone_model} (Android {log.android_version}), '
        f'app {log.app_version}',
        f'created:     {log.created}',
        f'duration:    {log.duration:.1f} s ({log.t_start:.2f} .. {log.t_end:.2f})',
        'sensors:',
    ]
    for tag, n in log.samples.items():
        if n > 1:
            first, last = log.first_t[tag], log.last_t[tag]
            rate = (n - 1) / (last - first) if last > first else 0.0
            lines.append(f'  {tag}  {n:7d} samples  {rate:6.1f} Hz')
        else:
            lines.append(f'  {tag}  {n:7d} samples  (missing)')
    if log.scans:
        period = ((log.last_scan_t - log.first_scan_t) / (log.scans - 1) if log.scans > 1
                  else 0.0)
        lines.append(f'  WIFI  {log.scans:7d} scans    every {period:4.1f} s, '
                     f'{len(log.bssids)} access points, {log.scan_aps / log.scans:.1f} per scan')
    else:
        lines.append('  WIFI        0 scans    (missing)')
    other = ', '.join(f'{tag} {log.counts[tag]}' for tag in log.other_tags)
    lines.append(f'  other: {other or "none"}')
    floors = sorted({int(f) for f in log.posi[:, 4]}) if len(log.posi) else []
    lines.append(f'landmarks:   {len(log.posi)} POSI, floors {floors}')
    if len(log.posi) > 1:
        lines.append(f'             first at {log.posi[0, 0]:.2f} s, '
                     f'last at {log.posi[-1, 0]:.2f} s')
    if log.skipped:
        lines.append('skipped lines:')
        for reason, n in sorted(log.skipped.items()):
            line_no, text = log.first_skipped[reason]
            lines.append(f'  {reason}: {n} (first at line {line_no}: {text[:60]!r})')
    else:
        lines.append('skipped lines: none')
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    status = 0
    for i, path in enumerate(args.logs):
        try:
            log = summarize_logfile(path)  # flat memory, whatever the log's length
        except LogfileError as exc:  # one line per unreadable log; the others still print
            print(f'ipin-loc info: {failure(exc)}', file=sys.stderr)
            status = 1
            continue
        if i:
            print()
        print(format_info(log))
    return status
