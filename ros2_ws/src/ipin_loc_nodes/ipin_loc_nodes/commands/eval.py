"""Score estimated tracks (EST.csv) against the landmarks of their logs with the IPIN metric.

At every landmark but the first (the first is the given initial pose) the error is the distance
from the estimate in force at that time (the latest row at or before it) to the landmark, plus
15 m per floor of floor error. Positions come from the EST lat/lon, converted to a local frame
about the log's landmarks, so estimates made in any frame compare alike. Statistics per log and
pooled over all landmarks: mean, median, 75th (the ranking metric) and 90th percentile.

With folders, each LOGDIR/<stem>.txt is paired with ESTDIR/<stem>.csv; logs without an
estimate are listed as not evaluated, an estimate without a log is an error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ipin_loc_nodes.commands.errors import CommandError, failure
from ipin_loc_nodes.data.estimates import EstimatesError, read_est_csv
from ipin_loc_nodes.data.getsensordata import LogfileError, parse_logfile
from ipin_loc_nodes.offline.evaluation import score_log, summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--log', required=True, metavar='LOG',
                        help='GetSensorData logfile with landmarks, or a folder of them')
    parser.add_argument('--est', required=True, metavar='EST',
                        help='EST.csv, or a folder of <log stem>.csv')
    parser.add_argument('--pattern', default='*.txt', help='logfile glob inside a LOG folder')
    parser.add_argument('--json', metavar='OUT', help='also write the numbers as JSON')
    parser.add_argument('--markdown', metavar='OUT', help='also write the table as Markdown')


def pair_inputs(log_arg: str, est_arg: str, pattern: str) -> tuple[list[tuple[Path, Path]],
                                                                 list[Path]]:
    """(log, est) pairs and the logs without an estimate; raises CommandError on bad paths."""
    log_path, est_path = Path(log_arg), Path(est_arg)
    if not log_path.exists():
        raise CommandError('no such log or folder', log_path)
    if not est_path.exists():
        raise CommandError('no such estimate or folder', est_path)
    if log_path.is_file():
        if est_path.is_dir():
            est_path = est_path / f'{log_path.stem}.csv'
            if not est_path.exists():
                raise CommandError(f'no estimate for {log_path}', est_path)
        return [(log_path, est_path)], []
    if not est_path.is_dir():
        raise CommandError(f'--log {log_path} is a folder, so --est must be one too', est_path)
    logs = {p.stem: p for p in sorted(log_path.glob(pattern)) if p.is_file()}
    ests = {p.stem: p for p in sorted(est_path.glob('*.csv'))}
    orphans = sorted(set(ests) - set(logs))
    if orphans:
        raise CommandError(f'estimates without a log in {log_path} (pattern {pattern!r}): '
                           + ', '.join(orphans), est_path)
    if not ests:
        raise CommandError('no *.csv estimates', est_path)
    pairs = [(logs[s], ests[s]) for s in sorted(ests)]
    return pairs, [logs[s] for s in sorted(set(logs) - set(ests))]


COLUMNS = ('n', 'mean', 'median', 'p75', 'p90', 'floor_errors')


def format_table(result: dict, markdown: bool = False) -> str:
    rows = result['logs'] + [result['pooled']]
    cells = [[r['name'], str(r['n'])] + [f'{r[k]:.2f}' for k in COLUMNS[1:5]]
             + [str(r['floor_errors'])] for r in rows]
    head = ['log', 'n', 'mean m', 'median m', 'p75 m', 'p90 m', 'wrong floor']
    if markdown:
        lines = ['| ' + ' | '.join(head) + ' |', '|' + ' --- |' * len(head)]
        lines += ['| ' + ' | '.join(c) + ' |' for c in cells]
        return '\n'.join(lines) + '\n'
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(head)]
    fmt = lambda c: '  '.join(v.ljust(w) if i == 0 else v.rjust(w)  # noqa: E731
                              for i, (v, w) in enumerate(zip(c, widths)))
    return '\n'.join([fmt(head)] + [fmt(c) for c in cells])


def run(args: argparse.Namespace) -> int:
    try:
        pairs, unscored = pair_inputs(args.log, args.est, args.pattern)
        scores = []
        for log_path, est_path in pairs:
            scores.append(score_log(parse_logfile(log_path), read_est_csv(est_path)))
    except (ValueError, LogfileError, EstimatesError) as exc:
        raise failure(exc) from None
    result = summary(scores)
    result['not_evaluated'] = [p.stem for p in unscored]
    print(format_table(result))
    if unscored:
        print(f'not evaluated (no estimate): {len(unscored)} logs')
    for s in scores:
        if s.outside:
            print(f"warning: {s.name}: {s.outside} landmarks outside the estimate's time span",
                  file=sys.stderr)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + '\n')
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(format_table(result, markdown=True))
    return 0
