"""Summarise a GetSensorData logfile: duration, sensors and rates, scans, landmarks, skipped
lines."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ipin_loc_nodes.commands.errors import failure
from ipin_loc_nodes.data.getsensordata import LogfileError, parse_logfile


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('logs', nargs='+', metavar='LOG', help='GetSensorData logfile(s)')


def format_info(log) -> str:
    lines = [
        f'file:        {log.path}',
        f'phone:       {log.manufacturer} {log.phone_model} (Android {log.android_version}), '
        f'app {log.app_version}',
        f'created:     {log.created}',
        f'duration:    {log.duration:.1f} s ({log.t_start:.2f} .. {log.t_end:.2f})',
        'sensors:',
    ]
    arrays = {'ACCE': log.acce, 'GYRO': log.gyro, 'MAGN': log.magn, 'AHRS': log.ahrs,
              'PRES': log.pres}
    for tag, arr in arrays.items():
        if len(arr) > 1:
            rate = (len(arr) - 1) / (arr[-1, 0] - arr[0, 0]) if arr[-1, 0] > arr[0, 0] else 0.0
            lines.append(f'  {tag}  {len(arr):7d} samples  {rate:6.1f} Hz')
        else:
            lines.append(f'  {tag}  {len(arr):7d} samples  (missing)')
    scans = log.wifi
    if scans:
        stamps = np.array([s.stamp for s in scans])
        period = float(np.mean(np.diff(stamps))) if len(stamps) > 1 else 0.0
        aps = {ap.bssid for s in scans for ap in s.access_points}
        mean_aps = np.mean([len(s.access_points) for s in scans])
        lines.append(f'  WIFI  {len(scans):7d} scans    every {period:4.1f} s, '
                     f'{len(aps)} access points, {mean_aps:.1f} per scan')
    else:
        lines.append('  WIFI        0 scans    (missing)')
    other = ', '.join(f'{tag} {n}' for tag, n in sorted(log.counts.items())
                      if tag in log.other)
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
            log = parse_logfile(path)
        except LogfileError as exc:  # one line per unreadable log; the others still print
            print(f'ipin-loc info: {failure(exc)}', file=sys.stderr)
            status = 1
            continue
        if i:
            print()
        print(format_info(log))
    return status
